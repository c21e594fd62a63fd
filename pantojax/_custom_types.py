"""Shared array aliases for annotations."""

from jaxtyping import Array, ArrayLike, Float

Scalar = Float[Array, ""]
ScalarLike = float | Float[ArrayLike, ""]
State = Float[Array, "4"]

__all__ = ["Array", "ArrayLike", "Float", "Scalar", "ScalarLike", "State"]
