"""jaxmocap: inertial motion capture of the human lower body in pure, differentiable JAX.

The public face only re-exports; implementations live in private modules. Optional parts
(``jaxmocap.sim`` needs MuJoCo, ``jaxmocap.io.serial`` needs pyserial, ``jaxmocap.mcmc`` needs
emcee) are never imported from here.
"""

from . import _conventions as conventions  # noqa: F401  (public: jaxmocap.conventions)
from . import calibrate as calibrate  # noqa: F401
from . import displacement as displacement  # noqa: F401
from . import gait as gait  # noqa: F401
from . import io as io  # noqa: F401
from . import orientation as orientation  # noqa: F401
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
from ._kinematics import joint_angles_deg as joint_angles_deg
from ._kinematics import joint_angles_paper as joint_angles_paper
from ._kinematics import joint_rotation_matrices as joint_rotation_matrices
from ._kinematics import joint_rotations as joint_rotations
from ._kinematics import pelvis_from_anchor as pelvis_from_anchor
from ._kinematics import stack_segments as stack_segments
from ._kinematics import unstack_segments as unstack_segments
from ._kinematics import vector_plane_angles as vector_plane_angles
from ._kinematics import vector_plane_angles_signed as vector_plane_angles_signed
from ._rotations import euler_to_matrix as euler_to_matrix
from ._rotations import matrix_to_euler as matrix_to_euler
from ._rotations import matrix_to_quat as matrix_to_quat
from ._rotations import paper_attitude_matrix as paper_attitude_matrix
from ._rotations import quat_angle as quat_angle
from ._rotations import quat_angle_between as quat_angle_between
from ._rotations import quat_canonical as quat_canonical
from ._rotations import quat_conj as quat_conj
from ._rotations import quat_exp as quat_exp
from ._rotations import quat_from_axis_angle as quat_from_axis_angle
from ._rotations import quat_from_euler as quat_from_euler
from ._rotations import quat_from_two_vectors as quat_from_two_vectors
from ._rotations import quat_from_xyzw as quat_from_xyzw
from ._rotations import quat_identity as quat_identity
from ._rotations import quat_inv as quat_inv
from ._rotations import quat_log as quat_log
from ._rotations import quat_mul as quat_mul
from ._rotations import quat_normalize as quat_normalize
from ._rotations import quat_rotate as quat_rotate
from ._rotations import quat_slerp as quat_slerp
from ._rotations import quat_to_axis_angle as quat_to_axis_angle
from ._rotations import quat_to_euler as quat_to_euler
from ._rotations import quat_to_matrix as quat_to_matrix
from ._rotations import quat_to_xyzw as quat_to_xyzw
from ._rotations import rot_x as rot_x
from ._rotations import rot_y as rot_y
from ._rotations import rot_z as rot_z
from ._rotations import validate_quaternions as validate_quaternions
from ._skeleton import Skeleton as Skeleton
from ._skeleton import anthropometric_ratios as anthropometric_ratios
from ._skeleton import default_skeleton as default_skeleton
from ._skeleton import skeleton_from_dict as skeleton_from_dict
from ._skeleton import skeleton_to_dict as skeleton_to_dict
from ._skeleton import validate_skeleton as validate_skeleton
from ._trial import SensorData as SensorData
from ._trial import Trial as Trial
from ._version import __version__ as __version__
from .pipeline import ProcessConfig as ProcessConfig
from .pipeline import Result as Result
from .pipeline import process as process

__all__ = [name for name in dir() if not name.startswith("_")]
