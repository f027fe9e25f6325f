"""Live recording from serial IMU units (needs pyserial: ``pip install jaxmocap[serial]``).

Never imported by :mod:`jaxmocap` or :mod:`jaxmocap.io`. Two wire modes:

- ``binary``: the jaxmocap frame for MPU6050 + HMC5883L units (:func:`encode_frame`,
  :class:`FrameParser`; details and decoding rules in :mod:`jaxmocap.io.serial._frame`),
  little-endian::

      0  u8   0xA5          sync
      1  u8   0x5A          sync
      2  u8   N             payload length: 25 (9-axis) or 19 (6-axis, no magnetometer)
      3  u16  seq           per sensor, +1 per sample, wraps
      5  u32  t_us          device time of the sample, µs, wraps (71.6 min)
      9  u8   sensor id     0..6 = pelvis, thigh_l, shank_l, foot_l, thigh_r, shank_r, foot_r
      10 3xi16 acc          raw MPU6050 counts
      16 3xi16 gyr          raw MPU6050 counts
      22 3xi16 mag          raw HMC5883L counts (N == 25 only; -4096 = overflow)
      3+N u16 CRC           CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection,
                            xorout 0; b"123456789" -> 0x29B1) of bytes 2 .. 2+N

- ``csv``: ``t_ms,sensor,ax,ay,az,gx,gy,gz,mx,my,mz`` text lines; :class:`CsvLineParser`.

Both decoders take any bytes in any chunking and never raise: trouble is counted in
:class:`StreamStats`. :func:`record` journals what arrives crash-safely and converts it into a
``jaxmocap-trial/1`` file (:func:`recover` rebuilds a trial from any journal); :func:`stream`
yields decoded :class:`Frame` samples and :func:`live_samples` turns them into the
``ImuSample`` a live orientation filter ``step`` takes. :class:`Emulator` and
:class:`PtyPort` play data out as a device on a pseudo-terminal.
"""

from ._align import align_batch as align_batch
from ._align import placement_name as placement_name
from ._csvline import CsvLineParser as CsvLineParser
from ._csvline import CsvUnits as CsvUnits
from ._csvline import encode_csv_line as encode_csv_line
from ._emulator import Emulator as Emulator
from ._emulator import EmulatorSource as EmulatorSource
from ._emulator import PtyPort as PtyPort
from ._emulator import synthetic_source as synthetic_source
from ._emulator import trial_source as trial_source
from ._frame import FRAME_6AXIS_BYTES as FRAME_6AXIS_BYTES
from ._frame import FRAME_9AXIS_BYTES as FRAME_9AXIS_BYTES
from ._frame import FrameParser as FrameParser
from ._frame import crc16_ccitt_false as crc16_ccitt_false
from ._frame import encode_frame as encode_frame
from ._frame import encode_frames as encode_frames
from ._journal import read_journal as read_journal
from ._live import live_samples as live_samples
from ._recorder import Recorder as Recorder
from ._recorder import RecordResult as RecordResult
from ._recorder import find_ports as find_ports
from ._recorder import format_status as format_status
from ._recorder import journal_path_for as journal_path_for
from ._recorder import make_parser as make_parser
from ._recorder import open_port as open_port
from ._recorder import record as record
from ._recorder import recover as recover
from ._recorder import stream as stream
from ._scaling import Ranges as Ranges
from ._scaling import parse_ranges as parse_ranges
from ._types import Frame as Frame
from ._types import FrameBatch as FrameBatch
from ._types import SensorHealth as SensorHealth
from ._types import StreamStats as StreamStats

__all__ = [name for name in dir() if not name.startswith("_")]
