"""``world_ink``: ink any brush trajectory in the CalliTraj-synth v2 world (for robot replay,
Table IV): the calligrapher's footprint brush, ink load and streaks, a sheet's fibre spread,
bleed, texture and scanner. Not the /s simulator, which stays what scores /s.
"""

from __future__ import annotations

import numpy as np

from ....canvas import Canvas
from ....trajectory import Trajectory
from .footprint import draw_footprint_brush, footprints
from .ink import deposit, draw_ink_params
from .scan import SUPERSAMPLE, diffuse_along_fibres, draw_paper_params, draw_scan_params, render_scan

__all__ = ["world_ink", "SCRIPT_SET_CALLIGRAPHER"]

SCRIPT_SET_CALLIGRAPHER = "world-script-sets"  # the one fixed world writer for the font script sets


def world_ink(trajectory: Trajectory, calligrapher: str, canvas: Canvas, seed: int, *, dataset_seed: int = 0,
              scan: bool = True) -> np.ndarray:
    """Ink ``trajectory`` (mm, s, xyzw) with ``calligrapher``'s world brush and ink on ``canvas``.

    Args:
        trajectory: the executed tip path, at a motion-capture rate (100-240 Hz; the tip lag
            and the load are per frame).
        calligrapher: whose brush and ink (any name; a CalliTraj-synth writer's name gives the
            brush its logs were written with when ``dataset_seed`` is that root's seed).
        canvas: the cell to draw on.
        seed: the sheet: paper, fibre spread and scanner noise.
        dataset_seed: the dataset seed the calligrapher's brush and ink are drawn with.
        scan: apply paper texture and scanner (True, as the scans are); False returns the
            deposited, fibre-spread coverage at the canvas resolution.

    Returns:
        (H, W) float32 coverage in [0, 1], 1 = ink.
    """
    brush = draw_footprint_brush(calligrapher, dataset_seed)
    ink_p = draw_ink_params(calligrapher, dataset_seed)
    hi = Canvas(canvas.size_mm, canvas.px * SUPERSAMPLE)
    fp = footprints(trajectory, brush)
    img, _ = deposit(fp.contours, fp.in_contact, fp.tip_dir, hi, ink_p, load=True, centre=fp.centre)
    rng = np.random.default_rng([seed, 0x7A])
    scan_p = draw_scan_params(rng)
    paper = draw_paper_params(np.random.default_rng([seed, 0x7B]), scan_p.fibre_angle)
    img = diffuse_along_fibres(img, paper, hi.mm_per_px)
    if scan:
        return render_scan(img, canvas, scan_p, rng)
    import cv2

    return cv2.resize(img, (canvas.px, canvas.px), interpolation=cv2.INTER_AREA).astype(np.float32)
