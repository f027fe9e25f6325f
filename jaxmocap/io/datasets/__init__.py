"""Readers that turn public IMU datasets into :class:`jaxmocap.Trial` objects.

One module per dataset (``broad``, ``gaitmap``, ``ipol``, ``kiel``, ``pyshoe``, ``xio``,
``imucal``, ``sunsided``, ``skkinematics``); import the one you need, e.g.
``from jaxmocap.io.datasets import broad``.

Two shapes of reader:

- datasets of walks or trials (``broad``, ``gaitmap``, ``ipol``, ``kiel``, ``pyshoe``,
  ``xio``) list them with ``list_trials(root)`` and read one with ``read_trial(...)``; what
  identifies a trial (a path, an id, a subject and pace) differs by dataset. The older names
  (``trial_paths``, ``list_recordings``, ``read_example``, ``read_vicon``, ``list_walks``,
  ``read_ngimu``) are the same functions, kept so that existing scripts run.
- the others read what a file or folder holds and are named by it: ``imucal`` calibration
  sessions (``read_session``; ``read_expected`` for an imucal calibration JSON),
  ``sunsided`` calibration logs (``read_log`` per recording folder, ``read_magnetometer``),
  ``skkinematics`` vendor file formats (``read_xsens``, ``read_yei``, ``read_ximu``,
  ``read_ngimu_session``, ``read_c3d_imu``; ``read_walking`` for its one thigh + shank walk).
  They are inputs to calibration or format tests, not collections of walks to list.

Each reader keeps the dataset's units, axes and
sample counts as its SOURCE documents them and converts to jaxmocap conventions (m/s², rad/s,
µT, ENU world, wxyz quaternions), putting any reference into ``Trial.reference``. A reader
whose file or folder is missing raises :class:`DatasetFileNotFoundError` (both a
``FileNotFoundError`` and a ``ValueError``), naming the path.
"""

from ._common import DatasetFileNotFoundError as DatasetFileNotFoundError

__all__ = ["DatasetFileNotFoundError"]
