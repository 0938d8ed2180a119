"""Shape-annotated type aliases, in the style of diffrax's ``_custom_types``."""

from jaxtyping import Array, ArrayLike, Bool, Float, Int, Shaped

Scalar = Float[Array, ""]
ScalarLike = Float[ArrayLike, ""]

__all__ = ["Array", "ArrayLike", "Bool", "Float", "Int", "Scalar", "ScalarLike", "Shaped"]
