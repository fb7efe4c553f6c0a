"""Conversion into the CalliTraj MCAP profile.

* :func:`convert_rosbag`: ROS 2 (sqlite3, mcap) and ROS 1 bags with
  ``geometry_msgs/msg/PoseStamped`` poses (metres) and an optional
  ``sensor_msgs/msg/CompressedImage`` scan.
* :func:`convert_mocap_csv`: motion-capture CSV exports with stated units.
* :class:`Calibration`: source frame -> paper frame and the tip offset (mm); see
  :mod:`callibench.data.convert.calibration` for the exact convention.

Every failure raises :class:`ConversionError` (a ValueError) naming the file, the topic,
column or field, the message index or line, and what to do; outputs are written
atomically, so a failed conversion leaves no file behind.
"""

from .calibration import Calibration
from ._common import ConversionResult, MetaOptions
from .errors import ConversionError
from .mocap_csv import CsvColumns, convert_mocap_csv, read_mocap_csv
from .rosbag import convert_rosbag, list_topics

__all__ = [
    "Calibration",
    "ConversionError",
    "ConversionResult",
    "CsvColumns",
    "MetaOptions",
    "convert_mocap_csv",
    "convert_rosbag",
    "list_topics",
    "read_mocap_csv",
]
