"""Shape-annotated type aliases, in the style of diffrax's ``_custom_types``."""

from typing import TYPE_CHECKING

from jaxtyping import Array, ArrayLike, Bool, Float, Int, Real, Shaped

Scalar = Float[Array, ""]
ScalarLike = Float[ArrayLike, ""]
if TYPE_CHECKING:  # a real (not complex) scalar, spelt so a type checker can follow it
    import numpy as np

    RealScalarLike = int | float | Array | np.ndarray
else:  # as diffrax's _custom_types has it
    RealScalarLike = Real[ArrayLike, ""]

__all__ = ["Array", "ArrayLike", "Bool", "Float", "Int", "RealScalarLike", "Scalar",
           "ScalarLike", "Shaped"]
