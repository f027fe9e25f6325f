"""Errors of estimates against a reference (NumPy; evaluation, not estimation).

What the benchmarks, ``jaxmocap demo`` and the validations against optical motion capture
report, so that their numbers can be reproduced on one's own data:

- :func:`trajectory_errors`: an estimated horizontal path against a reference path on the
  same samples, both started at the same point, as estimated and after the best rotation
  about the start;
- :func:`path_errors_rigid`: the path error after the best 2-D rigid fit
  (:func:`rigid_2d_fit`), as optical validations report it;
- :func:`angle_errors`: the RMSE of an angle curve with and without its mean offset.

Not imported by ``import jaxmocap``: ``import jaxmocap.evaluate``.
"""

from ._evaluate import angle_errors as angle_errors
from ._evaluate import path_errors_rigid as path_errors_rigid
from ._evaluate import rigid_2d_fit as rigid_2d_fit
from ._evaluate import trajectory_errors as trajectory_errors

__all__ = [name for name in dir() if not name.startswith("_")]
