"""Shape-annotated type aliases, in the style of diffrax's ``_custom_types``."""

from jaxtyping import Array, ArrayLike, Float, Int, Shaped

Scalar = Float[Array, ""]
ScalarLike = Float[ArrayLike, ""]

__all__ = ["Array", "ArrayLike", "Float", "Int", "Scalar", "ScalarLike", "Shaped"]
