"""Table I's fidelity report: how close the neural surrogate's ink comes to its teacher's
(the particle simulator) on the same recorded trajectories, from the saved inks of both runs.

The per-sample pairs are what the committed Table I predictions are kept for (see
``docs/evaluation.md``, "Results that fit in git"): a pair is computed where both saved
predictions are present locally.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

__all__ = ["surrogate_particle_pairs", "fidelity_summary"]


def surrogate_particle_pairs(rows: dict[str, list[dict[str, Any]]], out_dir: str | Path,
                             ids: Sequence[str], surrogate: str = "surrogate") -> list[dict[str, Any]]:
    """Per-sample IoU and clDice (threshold 0.5) of the surrogate's saved ink against the particle
    simulator's, for the ids where both rows succeeded and both prediction files exist.

    Args:
        rows: {model name: its rows}; needs ``surrogate`` and "particle" (else []).
        out_dir: the folder the rows' ``prediction`` paths are relative to.
        ids: sample ids in report order.
        surrogate: the surrogate line's model name ("surrogate", "surrogate-small", ...).
    """
    from ..metrics.image import cldice, iou
    from .predictions import load_saved_prediction

    if surrogate not in rows or "particle" not in rows:
        return []
    out_dir = Path(out_dir)
    saved = {name: {r["sample_id"]: out_dir / r["prediction"] for r in rows[name]
                    if r.get("prediction") and not r.get("failure")} for name in (surrogate, "particle")}
    pairs = []
    for sid in ids:
        a_p, b_p = saved[surrogate].get(sid), saved["particle"].get(sid)
        if a_p is None or b_p is None or not (a_p.exists() and b_p.exists()):
            continue
        a, b = load_saved_prediction(a_p)[1], load_saved_prediction(b_p)[1]
        if a is not None and b is not None:
            pairs.append({"sample_id": sid, "iou": iou(a, b), "cldice": cldice(a, b)})
    return pairs


def fidelity_summary(result: dict[str, Any]) -> dict[str, Any]:
    """Means per model and the surrogate's drops from :func:`callibench.eval.table1.run_table1`'s result
    (the surrogate line its "surrogate" entry names; default "surrogate").

    Returns {"mean": {model: {metric: mean over samples with a value}}, "miou_drop",
    "cldice_drop" (particle minus surrogate, both against the scans; None without both
    models), "sur_vs_particle": {"iou", "cldice", "n"} (means over the pairs rendered in
    this run; None when none)}.
    """
    mean: dict[str, dict[str, float]] = {}
    for name, rows in result["rows"].items():
        vals: dict[str, list[float]] = {}
        for r in rows:
            for k, v in (r.get("metrics") or {}).items():
                if v is not None:
                    vals.setdefault(k, []).append(float(v))
        mean[name] = {k: float(np.mean(v)) for k, v in vals.items()}
        mean[name]["n"] = float(len(rows))
    out: dict[str, Any] = {"mean": mean, "miou_drop": None, "cldice_drop": None, "sur_vs_particle": None}
    sur = result.get("surrogate", "surrogate")
    out["surrogate"] = sur
    if "particle" in mean and sur in mean and "iou" in mean["particle"] and "iou" in mean[sur]:
        out["miou_drop"] = mean["particle"]["iou"] - mean[sur]["iou"]
        out["cldice_drop"] = mean["particle"]["cldice"] - mean[sur]["cldice"]
    if result["pairs"]:
        out["sur_vs_particle"] = {"iou": float(np.mean([p["iou"] for p in result["pairs"]])),
                                  "cldice": float(np.mean([p["cldice"] for p in result["pairs"]])),
                                  "n": len(result["pairs"])}
    return out
