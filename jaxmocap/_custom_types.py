"""Shape-annotated array types (jaxtyping) used in public signatures.

They document shapes in signatures and docstrings; the test-suite checks them at run time.
"""

from __future__ import annotations

from jaxtyping import Array, ArrayLike, Bool, Float, Int

Scalar = Float[Array, ""]
ScalarLike = float | Float[ArrayLike, ""]
Quaternion = Float[Array, "*batch 4"]
Vector3 = Float[Array, "*batch 3"]
Matrix3 = Float[Array, "*batch 3 3"]
Angles3 = Float[Array, "*batch 3"]
TimeSeries3 = Float[Array, "*batch time 3"]
QuaternionSeries = Float[Array, "*batch time 4"]
Mask = Bool[Array, "*batch time"]

__all__ = [
    "Array",
    "ArrayLike",
    "Bool",
    "Float",
    "Int",
    "Scalar",
    "ScalarLike",
    "Quaternion",
    "Vector3",
    "Matrix3",
    "Angles3",
    "TimeSeries3",
    "QuaternionSeries",
    "Mask",
]
