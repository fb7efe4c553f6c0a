"""How close the surrogate + renderer's ink comes to its teacher's (the particle simulator +
its ink), on the trajectories of one split: the Table I "neural surrogate vs particle
simulator" question.

For every sample the trajectory is resampled to the surrogate's rate, simulated (teacher ink,
area-coverage rasterisation of each footprint), and run through S_psi and the soft
rasterizer (surrogate ink). Both inks are compared with the sample's scan and with each
other by mIoU and clDice (``callibench.metrics.image``, threshold 0.5) and PSNR.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ..canvas import Canvas
from .raster import RasterSettings, render_states
from .surrogate import ContactSurrogate

__all__ = ["surrogate_ink", "fidelity_report"]


def surrogate_ink(
    model: ContactSurrogate, pos: np.ndarray, quat: np.ndarray, canvas: Canvas, settings: RasterSettings = RasterSettings()
) -> np.ndarray:
    """Ink (H, W) float32 of one trajectory (T, 3) mm, (T, 4) xyzw at the model's rate."""
    with torch.no_grad():
        out = model(torch.as_tensor(pos, dtype=torch.float32)[None], torch.as_tensor(quat, dtype=torch.float32)[None])
        ink = render_states(out["c"], out["mu"], out["sigma"], out["F"], canvas, settings)
    return ink[0].numpy().astype(np.float32)


def fidelity_report(
    model: ContactSurrogate, root: str, split: str = "collected", *, params: Any = None, seed: int = 0
) -> dict[str, Any]:
    """Per-sample and mean metrics of teacher and surrogate ink on ``split`` of ``root``.

    Returns a dict: ``per_sample`` rows (sample id; iou/cldice/psnr of sim vs scan, of
    surrogate vs scan, of surrogate vs sim; contact accuracy of the surrogate), ``mean`` of
    each, and the drops mean(sim vs scan) - mean(surrogate vs scan) for mIoU and clDice.
    """
    from ..data.dataset import CalliTrajDataset
    from ..metrics.image import cldice, iou, psnr
    from ..sim import BrushParams, simulate

    params = params or BrushParams()
    rows = []
    for s in CalliTrajDataset(root, split):
        canvas = s.meta.canvas
        tr = s.trajectory.resample_time(model.config.rate_hz)
        sim = simulate(tr, params, canvas, seed)
        sur = surrogate_ink(model, tr.pos, tr.quat, canvas)
        st = model.predict_states(tr.pos, tr.quat)
        row: dict[str, Any] = {"sample_id": s.meta.sample_id,
                               "contact_acc": float(np.mean((st.c > 0.5) == (sim.contact.c > 0.5)))}
        pairs = {"sur_vs_sim": (sur, sim.ink)}
        if s.image is not None:
            pairs.update({"sim_vs_scan": (sim.ink, s.image), "sur_vs_scan": (sur, s.image)})
        for name, (a, b) in pairs.items():
            row[f"{name}_iou"] = iou(a, b)
            row[f"{name}_cldice"] = cldice(a, b)
            row[f"{name}_psnr"] = psnr(a, b)
        rows.append(row)
    keys = [k for k in rows[0] if k != "sample_id"] if rows else []
    mean = {k: float(np.mean([r[k] for r in rows if k in r])) for k in keys}
    rep: dict[str, Any] = {"split": split, "n": len(rows), "mean": mean, "per_sample": rows}
    if "sim_vs_scan_iou" in mean:
        rep["miou_drop"] = mean["sim_vs_scan_iou"] - mean["sur_vs_scan_iou"]
        rep["cldice_drop"] = mean["sim_vs_scan_cldice"] - mean["sur_vs_scan_cldice"]
    return rep
