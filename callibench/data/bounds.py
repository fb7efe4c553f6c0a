"""Documented bounds on CalliTraj data (docs/callitraj-format.md, "Bounds"), checked by every reader.

Errors are values that cannot be right (a frame 1000 km up, a 10^9-bristle brush, a scan that is
not the canvas's size); warnings are values that are plausible but odd (a trajectory smaller than
a pixel, which is what metres read as millimetres look like). Each check returns
``(errors, warnings)`` as lists of ``(what, fix)`` pairs / strings, so that the MCAP reader and the
converters can raise their own error type naming the file.

Resource bounds (duration, frame count, file and scan size) are :class:`Limits` fields; a user
whose data needs more passes a larger value (``--max-duration-s``, ``--max-frames``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "Limits",
    "DEFAULT_LIMITS",
    "CANVAS_SIZE_MM",
    "CANVAS_PX",
    "BRUSH_BOUNDS",
    "check_sample_id",
    "check_canvas",
    "check_times",
    "check_positions",
    "check_brush",
    "check_scan_header",
    "scan_polarity_warning",
]

CANVAS_SIZE_MM = (1.0, 2000.0)  # edge of the character cell, mm
CANVAS_PX = (4, 8192)  # pixels per edge; a scan therefore has at most 8192^2 = 67,108,864 pixels
# Brush parameters (BrushParams names) with their allowed closed ranges, checked where present.
BRUSH_BOUNDS: dict[str, tuple[float, float, bool]] = {  # name -> (low, high, integer)
    "n_bristles": (1, 100_000, True),
    "n_particles": (2, 1000, True),
    "n_kinematic": (1, 999, True),
    "length_mm": (0.1, 500.0, False),
    "root_radius_mm": (0.01, 100.0, False),
}
MAX_BRUSH_PARTICLES = 2_000_000  # n_bristles x n_particles (the default brush has 25,000)
RATE_HZ_PLAUSIBLE = (1.0, 10_000.0)  # median frame rate outside this: a warning (a time-unit slip?)


@dataclass(frozen=True)
class Limits:
    """Resource bounds on one log, documented; raise them where real data needs more.

    Attributes:
        max_duration_s: last minus first timestamp, s (a character takes seconds to minutes).
        max_frames: poses in one log.
        max_log_bytes: size of one .mcap file, bytes.
        margin_canvas: positions must lie within the cell grown by this many cell edges on every
            side: x, y, z in [-m S, (1 + m) S] for cell edge S (mm).
    """

    max_duration_s: float = 3600.0
    max_frames: int = 1_000_000
    max_log_bytes: int = 1 << 30
    margin_canvas: float = 1.0

    def __post_init__(self) -> None:
        for name in ("max_duration_s", "max_frames", "max_log_bytes", "margin_canvas"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"Limits.{name} must be a positive finite number, got {v!r}")


DEFAULT_LIMITS = Limits()
Problems = tuple[list[tuple[str, str]], list[str]]


def check_sample_id(sample_id: Any) -> str | None:
    """Why ``sample_id`` cannot name a file of its own (None if it can).

    A sample id becomes a file name (``<sample_id>.mcap``, prediction files): 1 to 200
    characters, no '/', '\\', control characters or leading/trailing spaces, not '.' or '..'.
    """
    if not isinstance(sample_id, str) or not sample_id:
        return f"sample id {sample_id!r} is empty or not text"
    if len(sample_id) > 200:
        return f"sample id is {len(sample_id)} characters long (at most 200)"
    if sample_id in (".", "..") or "/" in sample_id or "\\" in sample_id:
        return f"sample id {sample_id!r} is a path, not a name"
    if any(ord(c) < 32 or ord(c) == 127 for c in sample_id) or sample_id != sample_id.strip():
        return f"sample id {sample_id!r} has control characters or surrounding spaces"
    return None


def check_canvas(size_mm: Any, px: Any) -> list[tuple[str, str]]:
    """Errors of a canvas record: types (numbers, an integer px) and the documented ranges."""
    errs = []
    if isinstance(size_mm, bool) or not isinstance(size_mm, (int, float)) or not math.isfinite(size_mm):
        errs.append((f"canvas size_mm is {size_mm!r}, not a finite number", 'Give {"size_mm": mm, "px": pixels} with numbers'))
    elif not CANVAS_SIZE_MM[0] <= size_mm <= CANVAS_SIZE_MM[1]:
        errs.append((f"canvas size_mm {size_mm:g} is outside [{CANVAS_SIZE_MM[0]:g}, {CANVAS_SIZE_MM[1]:g}] mm", "Check the unit: the cell edge is in mm"))
    if isinstance(px, bool) or not isinstance(px, int):
        errs.append((f"canvas px is {px!r}, not an integer", 'Give {"size_mm": mm, "px": pixels} with an integer px'))
    elif not CANVAS_PX[0] <= px <= CANVAS_PX[1]:
        errs.append((f"canvas px {px} is outside [{CANVAS_PX[0]}, {CANVAS_PX[1]}]", "Rescale the scan to at most 8192 px per edge"))
    return errs


def check_times(t_ns: np.ndarray, limits: Limits = DEFAULT_LIMITS) -> Problems:
    """Frame count, duration and frame-rate plausibility of (T,) int64 ns stamps (increasing)."""
    errs: list[tuple[str, str]] = []
    warns: list[str] = []
    n = len(t_ns)
    if n > limits.max_frames:
        errs.append((f"{n} poses, more than the bound of {limits.max_frames}", "Split the recording, or raise --max-frames"))
    if n >= 2:
        dur = (int(t_ns[-1]) - int(t_ns[0])) / 1e9
        if dur > limits.max_duration_s:
            errs.append((
                f"duration {dur:.6g} s exceeds the bound of {limits.max_duration_s:g} s",
                "Check the time unit (ms read as s?), or raise --max-duration-s for a long recording",
            ))
        dt = np.diff(np.asarray(t_ns, dtype=np.int64)).astype(np.float64)
        rate = 1e9 / float(np.median(dt))
        if not RATE_HZ_PLAUSIBLE[0] <= rate <= RATE_HZ_PLAUSIBLE[1]:
            warns.append(f"median frame rate {rate:.4g} Hz is outside {RATE_HZ_PLAUSIBLE[0]:g}-{RATE_HZ_PLAUSIBLE[1]:g} Hz: is the time unit right?")
    return errs, warns


def check_positions(pos_mm: np.ndarray, size_mm: float, limits: Limits = DEFAULT_LIMITS) -> Problems:
    """Positions (T, 3) mm against the cell of edge ``size_mm`` grown by the margin; a warning for
    a trajectory whose xy extent is under 1 % of the cell (metres read as millimetres)."""
    errs: list[tuple[str, str]] = []
    warns: list[str] = []
    p = np.asarray(pos_mm, dtype=np.float64)
    lo, hi = -limits.margin_canvas * size_mm, (1.0 + limits.margin_canvas) * size_mm
    out = ~np.all((p >= lo) & (p <= hi), axis=1)
    if np.any(out):
        i = int(np.argmax(out))
        errs.append((
            f"position of frame {i} ({p[i, 0]:.6g}, {p[i, 1]:.6g}, {p[i, 2]:.6g}) mm lies outside [{lo:g}, {hi:g}] mm, "
            f"the {size_mm:g} mm cell plus a margin of {limits.margin_canvas:g} cell",
            "Check the position unit (mm read as m?) and the calibration into the paper frame",
        ))
    elif len(p) >= 2:
        ext = float(np.max(np.ptp(p[:, :2], axis=0)))
        if ext < 0.01 * size_mm:
            warns.append(f"the trajectory spans only {ext:.3g} mm in x and y on a {size_mm:g} mm cell: is the position unit right (m read as mm)?")
    return errs, warns


def check_brush(brush: Any) -> list[tuple[str, str]]:
    """Errors of a brush record: a JSON object whose known parameters are numbers within BRUSH_BOUNDS."""
    if not isinstance(brush, dict):
        return [(f"metadata field 'brush' is a JSON {type(brush).__name__}, not an object", "Store the brush as a JSON object")]
    errs = []
    for name, (lo, hi, integer) in BRUSH_BOUNDS.items():
        if name not in brush:
            continue
        v = brush[name]
        ok_type = not isinstance(v, bool) and (isinstance(v, int) if integer else isinstance(v, (int, float)))
        if not ok_type or not math.isfinite(v) or not lo <= v <= hi:
            kind = "an integer" if integer else "a number"
            errs.append((f"brush parameter {name} is {v!r}, not {kind} in [{lo:g}, {hi:g}]", "Fix the brush record"))
    nb, npart = brush.get("n_bristles"), brush.get("n_particles", 50)
    if not errs and isinstance(nb, int) and isinstance(npart, int) and nb * npart > MAX_BRUSH_PARTICLES:
        errs.append((f"brush has {nb * npart} particles (n_bristles x n_particles), more than {MAX_BRUSH_PARTICLES}", "Use fewer bristles or particles"))
    return errs


def check_scan_header(fmt: str | None, mode: str, size: tuple[int, int], px: int) -> list[tuple[str, str]]:
    """Errors of a scan from its header alone (before decoding): PNG, 8-bit grayscale, px x px."""
    errs = []
    if fmt != "PNG":
        errs.append((f"scan is {fmt or 'an unknown format'} data, not PNG", "Store the scan as an 8-bit grayscale PNG"))
    elif mode != "L":
        errs.append((f"scan is PNG mode {mode!r}, the profile needs 8-bit grayscale ('L')", "Convert it, e.g. PIL Image.convert('L')"))
    if tuple(size) != (px, px):
        errs.append((f"scan is {size[0]}x{size[1]} px, the canvas metadata says {px}x{px}", "Store the scan of the canvas cell, or fix the canvas record"))
    return errs


def scan_polarity_warning(gray_u8: np.ndarray) -> str | None:
    """A warning when the scan's border (paper, away from the character) is dark: ink polarity inverted?"""
    g = np.asarray(gray_u8)
    if g.ndim != 2 or min(g.shape) < 4:
        return None
    border = np.concatenate([g[0], g[-1], g[:, 0], g[:, -1]])
    if float(np.median(border)) < 128:
        return "the scan's border is dark: the profile stores dark ink on light paper; is the polarity inverted?"
    return None
