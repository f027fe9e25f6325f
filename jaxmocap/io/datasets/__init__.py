"""Readers that turn public IMU datasets into :class:`jaxmocap.Trial` objects.

One module per dataset (``broad``, ``pyshoe``, ``gaitmap``, ``ipol``, ``xio``, ``imucal``,
``sunsided``, ``skkinematics``); import the one you need, e.g.
``from jaxmocap.io.datasets import broad``. Each reader keeps the dataset's units, axes and
sample counts as its SOURCE documents them and converts to jaxmocap conventions (m/s², rad/s,
µT, ENU world, wxyz quaternions), putting any reference into ``Trial.reference``. A reader
whose file or folder is missing raises :class:`DatasetFileNotFoundError` (both a
``FileNotFoundError`` and a ``ValueError``), naming the path.
"""

from ._common import DatasetFileNotFoundError as DatasetFileNotFoundError

__all__ = ["DatasetFileNotFoundError"]
