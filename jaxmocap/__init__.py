"""jaxmocap: inertial motion capture of the human lower body in pure, differentiable JAX.

The public face only re-exports what a user reaches for (``process``, ``process_cohort``,
trials, skeletons, kinematics); rotations are under :mod:`jaxmocap.rotations`, and each stage
under its own subpackage. Implementations live in private modules. Optional parts
(``jaxmocap.sim`` needs MuJoCo, ``jaxmocap.io.serial`` needs pyserial, ``jaxmocap.mcmc`` needs
emcee) are never imported from here.
"""

from . import calibrate as calibrate  # noqa: F401
from . import conventions as conventions  # noqa: F401
from . import displacement as displacement  # noqa: F401
from . import gait as gait  # noqa: F401
from . import io as io  # noqa: F401
from . import orientation as orientation  # noqa: F401
from . import rotations as rotations  # noqa: F401
from ._cohort import CohortResult as CohortResult
from ._cohort import process_cohort as process_cohort
from ._conventions import PLACEMENTS as PLACEMENTS
from ._kinematics import ANCHOR_POINTS as ANCHOR_POINTS
from ._kinematics import JointCentres as JointCentres
from ._kinematics import cardan_yxz as cardan_yxz
from ._kinematics import check_orientations as check_orientations
from ._kinematics import forward_kinematics as forward_kinematics
from ._kinematics import joint_angle_columns as joint_angle_columns
from ._kinematics import joint_angles as joint_angles
from ._kinematics import joint_rotation_matrices as joint_rotation_matrices
from ._kinematics import joint_rotations as joint_rotations
from ._kinematics import pelvis_from_anchor as pelvis_from_anchor
from ._kinematics import stack_segments as stack_segments
from ._kinematics import unstack_segments as unstack_segments
from ._kinematics import vector_plane_angles as vector_plane_angles
from ._kinematics import vector_plane_angles_signed as vector_plane_angles_signed
from ._skeleton import SegmentLengthsWarning as SegmentLengthsWarning
from ._skeleton import Skeleton as Skeleton
from ._skeleton import anthropometric_ratios as anthropometric_ratios
from ._skeleton import default_skeleton as default_skeleton
from ._skeleton import skeleton_from_dict as skeleton_from_dict
from ._skeleton import skeleton_to_dict as skeleton_to_dict
from ._skeleton import validate_skeleton as validate_skeleton
from ._trial import SensorData as SensorData
from ._trial import Trial as Trial
from ._version import __version__ as __version__
from .displacement import DisplacementConfig as DisplacementConfig
from .gait import StanceConfig as StanceConfig
from .orientation import AlignmentConfig as AlignmentConfig
from .pipeline import ProcessConfig as ProcessConfig
from .pipeline import Result as Result
from .pipeline import process as process

__all__ = [name for name in dir() if not name.startswith("_")]

# The rotation helpers were top-level names in 0.1.0; they live in jaxmocap.rotations now.
# The old names still resolve, with a warning that says where they went.
_MOVED_TO_ROTATIONS = frozenset(rotations.__all__)
# joint_angles_deg and joint_angles_paper are joint_angles(q, degrees=True) and
# joint_angles(q, convention="paper") now; the old names warn when called.
_DEPRECATED = ("joint_angles_deg", "joint_angles_paper")


def __getattr__(name: str):
    if name in _MOVED_TO_ROTATIONS:
        import warnings

        warnings.warn(
            f"jaxmocap.{name} moved to jaxmocap.rotations.{name}; the top-level name will go",
            FutureWarning,
            stacklevel=2,
        )
        return getattr(rotations, name)
    if name in _DEPRECATED:
        from . import _kinematics

        return getattr(_kinematics, name)
    raise AttributeError(f"module 'jaxmocap' has no attribute {name!r}")
