"""Simulated IMU data: a MuJoCo/MJX model of the lower body, sensor errors, experiments.

Needs MuJoCo (``pip install jaxmocap[sim]``); ``import jaxmocap`` never imports this package.

- :func:`generate_walk`, :class:`GaitParams` and the routes :func:`straight`, :func:`circle`,
  :func:`waypoints`, :func:`free` (the gait generator, re-exported);
- :func:`build_model` / :func:`build_mjcf`: the 7-segment model of a ``Skeleton`` with one IMU
  (accelerometer, gyro, magnetometer, framequat) per segment;
- :func:`simulate_motion`, :func:`simulate_walk`, :func:`simulate_cohort`: prescribed motion
  or generated walks → :class:`jaxmocap.Trial` (plain MuJoCo or MJX, batched under ``vmap``);
- :class:`SensorModel`, :func:`sensor_model`: the switchable MPU6050/HMC5883L error model;
- :func:`dividing_head_trials`: the paper's dividing-head experiment (Gong & Ding §4.2), with
  its fixture's mount (:data:`DIVIDING_HEAD_MOUNT`, :func:`dividing_head_mounts`);
- :func:`simulate_calibration`, :func:`ferraris_motion`, :func:`tumble_motion`: the
  calibration sessions of the units (Ferraris poses and turns, magnetometer tumble), fitted
  into calibration records.
"""

from ._calibration import ferraris_motion as ferraris_motion
from ._calibration import simulate_calibration as simulate_calibration
from ._calibration import tumble_motion as tumble_motion
from ._dividing_head import DIVIDING_HEAD_MOUNT as DIVIDING_HEAD_MOUNT
from ._dividing_head import PAPER_TABLE1 as PAPER_TABLE1
from ._dividing_head import dividing_head_motion as dividing_head_motion
from ._dividing_head import dividing_head_mounts as dividing_head_mounts
from ._dividing_head import dividing_head_trials as dividing_head_trials
from ._gait import Motion as Motion
from ._gait import generate_walk as generate_walk
from ._gait_params import GaitParams as GaitParams
from ._gait_params import sample_gait_params as sample_gait_params
from ._model import DEFAULT_MAGNETIC_FIELD_UT as DEFAULT_MAGNETIC_FIELD_UT
from ._model import ModelLayout as ModelLayout
from ._model import Mounts as Mounts
from ._model import build_mjcf as build_mjcf
from ._model import build_model as build_model
from ._model import default_mounts as default_mounts
from ._model import magnetic_field_enu as magnetic_field_enu
from ._model import model_layout as model_layout
from ._playback import differentiate_qpos as differentiate_qpos
from ._playback import motion_qpos as motion_qpos
from ._playback import playback_mjx as playback_mjx
from ._playback import playback_mujoco as playback_mujoco
from ._playback import put_model as put_model
from ._prescribed import sinusoidal_motion as sinusoidal_motion
from ._prescribed import still_motion as still_motion
from ._routes import Route as Route
from ._routes import circle as circle
from ._routes import free as free
from ._routes import straight as straight
from ._routes import waypoints as waypoints
from ._sensors import EFFECTS as EFFECTS
from ._sensors import SensorModel as SensorModel
from ._sensors import apply_sensor_errors as apply_sensor_errors
from ._sensors import sensor_model as sensor_model
from ._simulate import KinematicMotion as KinematicMotion
from ._simulate import sample_skeletons as sample_skeletons
from ._simulate import simulate_cohort as simulate_cohort
from ._simulate import simulate_motion as simulate_motion
from ._simulate import simulate_walk as simulate_walk

__all__ = [
    "DEFAULT_MAGNETIC_FIELD_UT",
    "EFFECTS",
    "GaitParams",
    "Motion",
    "Route",
    "circle",
    "free",
    "generate_walk",
    "sample_gait_params",
    "straight",
    "waypoints",
    "PAPER_TABLE1",
    "dividing_head_motion",
    "dividing_head_trials",
    "KinematicMotion",
    "ModelLayout",
    "Mounts",
    "SensorModel",
    "apply_sensor_errors",
    "build_mjcf",
    "build_model",
    "default_mounts",
    "differentiate_qpos",
    "magnetic_field_enu",
    "model_layout",
    "motion_qpos",
    "playback_mjx",
    "playback_mujoco",
    "put_model",
    "sample_skeletons",
    "sensor_model",
    "simulate_cohort",
    "simulate_motion",
    "simulate_walk",
    "sinusoidal_motion",
    "still_motion",
]
