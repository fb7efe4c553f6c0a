"""callibench.sim: the particle bristle-bundle simulator of the paper's Sec. III-C, the
contact cross-sections it produces, and the ink it deposits (eq. 5, each frame weighted by
the time it stands for).

Public API::

    from callibench.sim import BrushParams, simulate, simulate_batch, SimResult
    res = simulate(traj, BrushParams(), canvas, seed=0)
    res.ink          # float32 (H, W) coverage in [0, 1]
    res.contact      # ContactStates: c (T,), mu (T, 2), sigma (T,), F (T, 64)
    res.contours     # (T, 128, 2) mm, NaN off contact
    res.chi          # (T,) contact fraction
    res.n_clamped    # frames whose pose was clamped at the paper
    width_map("sim")(w_mm)  # width -> tip height z (mm) for the /s protocol ("callirewrite" too)

This package never imports ``callibench.forward``.
"""

#: Version of the simulator's outputs (states, footprints, ink). Bump it whenever a change
#: alters what a given trajectory and brush produce: /s result rows record it, so rows
#: rendered by different physics never mix in one leaderboard line.
#: 1: the paper's eq. (5) once per frame.  2: ink weighted by frame exposure (dt x 120 Hz).
SIM_VERSION = "2"

from .brush import BrushGeometry, make_brush  # noqa: E402
from .ink import INK_REFERENCE_RATE_HZ, InkAccumulator, frame_exposure, polygon_coverage  # noqa: E402
from .params import BrushParams  # noqa: E402
from .section import footprint_contour  # noqa: E402
from .simulator import SimResult, prepare_poses, simulate, simulate_batch  # noqa: E402

__all__ = [
    "SIM_VERSION",
    "BrushParams",
    "BrushGeometry",
    "make_brush",
    "SimResult",
    "simulate",
    "simulate_batch",
    "prepare_poses",
    "footprint_contour",
    "InkAccumulator",
    "INK_REFERENCE_RATE_HZ",
    "frame_exposure",
    "polygon_coverage",
    "WidthDepthMap",
    "width_map",
    "fit_width_map",
    "measure_width_depth",
    "callirewrite_map",
]

_CALIBRATION = {"WidthDepthMap", "width_map", "fit_width_map", "measure_width_depth", "callirewrite_map"}


def __getattr__(name: str):  # lazy, so `python -m callibench.sim.calibration` runs it only once
    if name in _CALIBRATION:
        from . import calibration

        return getattr(calibration, name)
    raise AttributeError(f"module 'callibench.sim' has no attribute {name!r}")
