"""Rotations: quaternions (``wxyz``, Hamilton product), rotation matrices and Euler angles.

Every function is pure JAX, batched over leading axes, and differentiable everywhere
(including zero rotation and π), with the conventions of :mod:`jaxmocap.conventions`:
``q_a_b`` rotates vectors from frame ``b`` into frame ``a``, so ``q_a_c = quat_mul(q_a_b,
q_b_c)``; scalar-last ``(x, y, z, w)`` appears only at the edges, through
:func:`quat_to_xyzw` and :func:`quat_from_xyzw`.

    >>> import jaxmocap.rotations as jr
    >>> q = jr.quat_from_axis_angle([0.0, 0.0, 1.0], 1.5707963)  # 90° about z
    >>> jr.quat_rotate(q, [1.0, 0.0, 0.0])  # -> about (0, 1, 0)
"""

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

__all__ = [name for name in dir() if not name.startswith("_")]
