"""Input checks shared by the metric functions.

Every check raises ``ValueError`` with the name of the offending argument, so that a
bad prediction in a long evaluation run is found from the message alone.
"""

from __future__ import annotations

import numbers

import numpy as np

from ..geometry import normalize_quat
from ..trajectory import UNIT_QUAT_TOL, Trajectory

__all__ = [
    "check_image",
    "check_image_pair",
    "check_threshold",
    "check_positive",
    "check_n_points",
    "as_path",
]


def check_image(name: str, image: object) -> np.ndarray:
    """Check a coverage image (H, W): floating dtype, finite, in [0, 1]; return it unchanged.

    Integer and bool arrays are refused rather than coerced: an 8-bit scan has the
    opposite polarity (0 = black ink) and must go through
    :func:`callibench.canvas.to_coverage`; a bool mask becomes a coverage image with
    ``mask.astype(np.float32)``.
    """
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name} must be a numpy array (H, W) of coverage in [0, 1], got {type(image).__name__}")
    if image.ndim != 2:
        raise ValueError(f"{name} must have shape (H, W), got shape {image.shape}")
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise ValueError(f"{name} must have at least one pixel, got shape {image.shape}")
    if not np.issubdtype(image.dtype, np.floating):
        hint = (
            "convert a bool mask with mask.astype(np.float32)"
            if image.dtype == np.bool_
            else "convert an 8-bit scan with callibench.canvas.to_coverage (0 = black ink there, 1 = ink here)"
        )
        raise ValueError(f"{name} must have a floating dtype (coverage in [0, 1], 1 = ink), got {image.dtype}; {hint}")
    # min/max propagate NaN and see +-inf, so one pass of each checks finiteness and range;
    # the slower search for the offending pixel runs only on failure.
    lo, hi = image.min(), image.max()
    if not (lo >= 0.0 and hi <= 1.0):
        finite = np.isfinite(image)
        if not finite.all():
            r, c = np.argwhere(~finite)[0]
            raise ValueError(f"{name} has a non-finite value at pixel (row {r}, column {c})")
        raise ValueError(
            f"{name} must lie in [0, 1] (coverage, 1 = ink), got values in [{float(lo):.6g}, {float(hi):.6g}]"
        )
    return image


def check_image_pair(pred: object, ref: object) -> tuple[np.ndarray, np.ndarray]:
    """Check both images (see :func:`check_image`) and that their shapes agree."""
    p = check_image("pred", pred)
    r = check_image("ref", ref)
    if p.shape != r.shape:
        raise ValueError(f"pred and ref must have the same shape, got pred {p.shape} and ref {r.shape}")
    return p, r


def check_threshold(threshold: object) -> float:
    """A binarization threshold in (0, 1]: a pixel is ink where coverage >= threshold."""
    if isinstance(threshold, bool) or not isinstance(threshold, numbers.Real):
        raise ValueError(f"threshold must be a real number in (0, 1], got {threshold!r}")
    t = float(threshold)
    if not (0.0 < t <= 1.0):
        raise ValueError(f"threshold must be in (0, 1] (pixel is ink where coverage >= threshold), got {t!r}")
    return t


def check_positive(name: str, value: object) -> float:
    """A positive finite real number."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    v = float(value)
    if not (np.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be a positive finite number, got {v!r}")
    return v


def check_n_points(n: object) -> int:
    """The resampling size: an integer >= 2."""
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or int(n) < 2:
        raise ValueError(f"n must be an integer >= 2 (points after arc-length resampling), got {n!r}")
    return int(n)


def as_path(name: str, path: object) -> tuple[np.ndarray, np.ndarray | None]:
    """A trajectory argument -> (positions (N, 3) mm float64, quaternions (N, 4) xyzw or None).

    Accepted forms:

    * :class:`callibench.trajectory.Trajectory` (positions and orientations);
    * an array (N, 3) of tip positions in mm (no orientation);
    * an array (N, 7): positions in mm then unit quaternions (x, y, z, w).

    Arrays of any real numeric dtype are converted to float64; bool, complex and object
    arrays are refused. N must be at least 2 and every value finite.
    """
    if isinstance(path, Trajectory):
        pos, quat = path.pos, path.quat
    elif isinstance(path, np.ndarray):
        if path.dtype == np.bool_ or not (
            np.issubdtype(path.dtype, np.integer) or np.issubdtype(path.dtype, np.floating)
        ):
            raise ValueError(f"{name} must be a real numeric array (N, 3) or (N, 7), got dtype {path.dtype}")
        if path.ndim != 2 or path.shape[1] not in (3, 7):
            raise ValueError(
                f"{name} must have shape (N, 3) (positions, mm) or (N, 7) (positions, then quaternion xyzw), "
                f"got shape {path.shape}"
            )
        arr = path.astype(np.float64, copy=False)
        finite = np.all(np.isfinite(arr), axis=1)
        if not finite.all():
            raise ValueError(f"{name} has a non-finite value at point {int(np.argmin(finite))}")
        pos = arr[:, :3]
        quat = None
        if arr.shape[1] == 7:
            quat = normalize_quat(arr[:, 3:], name=f"{name} quaternion columns", tol=UNIT_QUAT_TOL)
    else:
        raise ValueError(
            f"{name} must be a Trajectory or a numpy array (N, 3) / (N, 7), got {type(path).__name__}"
        )
    if len(pos) < 2:
        raise ValueError(f"{name} must have at least 2 points to define a path, got {len(pos)}")
    return np.asarray(pos, dtype=np.float64), quat
