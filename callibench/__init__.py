"""callibench: dataset, brush simulator and benchmark for 6-DoF brush trajectory recovery."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("callibench")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

from .canvas import DEFAULT_CANVAS, Canvas
from .trajectory import Centerline, Trajectory

__all__ = ["Canvas", "DEFAULT_CANVAS", "Trajectory", "Centerline", "__version__"]
