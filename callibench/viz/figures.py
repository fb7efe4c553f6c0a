"""Fig. 5-style figures from saved predictions: the input ink beside each /s line's render,
its pen-down path coloured by writing progress."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

__all__ = ["plot_figures", "fit_title"]

_TITLE_MARGIN_PX = 4  # kept free between the title and the figure's edge


def _inside(fig: Any, artist: Any, renderer: Any) -> bool:
    bb = artist.get_window_extent(renderer)
    return bb.x0 >= _TITLE_MARGIN_PX and bb.x1 <= fig.bbox.width - _TITLE_MARGIN_PX and bb.y1 <= fig.bbox.height


def fit_title(fig: Any, title: Any) -> None:
    """Make a laid-out figure's suptitle fit its width: a narrow figure (one or two method
    columns) gets the title wrapped onto as few lines as fit, and the axes moved down to make
    room for them. A title that already fits is left as it is (the same bytes as before)."""
    import textwrap

    renderer = fig.canvas.get_renderer()
    if _inside(fig, title, renderer):
        return
    text = title.get_text()
    for width in range(len(text) - 1, 9, -1):
        title.set_text(textwrap.fill(text, width))
        if _inside(fig, title, renderer):
            break
    # Lay out again: tight_layout keeps the axes (and their titles) below the suptitle's lines.
    fig.tight_layout()


def _path_xy(pred: Any) -> list[np.ndarray]:
    """Pen-down pieces (M, 2) mm of a prediction: a Centerline's strokes, a Trajectory's contact frames."""
    from ..trajectory import Centerline

    if isinstance(pred, Centerline):
        return [np.asarray(s, float) for s in pred.strokes]
    down = pred.contact if pred.contact is not None else pred.pos[:, 2] < 0.0
    down = np.asarray(down, bool)
    pieces, start = [], None
    for k, d in enumerate(np.append(down, False)):
        if d and start is None:
            start = k
        elif not d and start is not None:
            if k - start >= 2:
                pieces.append(pred.pos[start:k, :2])
            start = None
    return pieces


def plot_figures(rows: Sequence[dict[str, Any]], results_dir: str | Path, out_dir: str | Path, *,
                 n_samples: int = 4) -> list[Path]:
    """Fig. 5-style figures from saved predictions, one PNG per (dataset, split).

    Columns: the input ink, then each /s line's render (grey) with its pen-down path coloured
    by writing progress (viridis, 0 = first point, 1 = last, over the whole character).
    Rows: the first ``n_samples`` sample ids (sorted) that every /s line of the split scored
    without failure and whose prediction file is present (committed results keep the first
    5 of every line), on the default Canvas (80 mm cell). Predictions are read from ``row["prediction"]`` relative to
    ``results_dir`` (the results files' folder). Returns the written paths
    (``<dataset>__<split>.png``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from ..canvas import DEFAULT_CANVAS
    from ..eval.predictions import load_saved_prediction
    from ..eval.results import safe_name
    from ..leaderboard import GroupSummary, data_label

    size = DEFAULT_CANVAS.size_mm  # predictions are in paper-frame mm of the default cell

    results_dir, out_dir = Path(results_dir), Path(out_dir)
    by: dict[tuple[str, str], dict[str, dict[str, dict[str, Any]]]] = {}
    for r in rows:
        if r.get("protocol") != "s" or r.get("failure") or not r.get("prediction"):
            continue
        if not (results_dir / r["prediction"]).exists():  # not committed: see `callibench leaderboard --pack`
            continue
        label = GroupSummary(str(r["dataset"]), str(r["split"]), str(r["method"]), "s", r.get("calibration"),
                             bool(r.get("is_reference")), bool(r.get("synthetic")), "", "", 0, 0).label
        by.setdefault((str(r["dataset"]), str(r["split"])), {}).setdefault(label, {})[r["sample_id"]] = r
    written = []
    for (ds, sp), lines in sorted(by.items()):
        labels = sorted(lines, key=lambda lb: (bool(next(iter(lines[lb].values())).get("is_reference")), lb))
        common = sorted(set.intersection(*(set(v) for v in lines.values())))[:n_samples]
        if not common:
            continue
        fig, axes = plt.subplots(len(common), 1 + len(labels), figsize=(2.0 * (1 + len(labels)), 2.0 * len(common)),
                                 squeeze=False)
        for i, sid in enumerate(common):
            inp = None
            for j, lb in enumerate(labels):
                pred, rend, inp_j = load_saved_prediction(results_dir / lines[lb][sid]["prediction"])
                inp = inp if inp is not None else inp_j
                ax = axes[i, j + 1]
                if rend is not None:
                    ax.imshow(1.0 - rend, cmap="gray", vmin=0, vmax=1, extent=(0, size, 0, size))
                pieces = _path_xy(pred)
                total = sum(len(p) for p in pieces)
                k0 = 0
                for p in pieces:
                    segs = np.stack([p[:-1], p[1:]], axis=1)
                    prog = (k0 + np.arange(len(p) - 1)) / max(total - 1, 1)
                    ax.add_collection(LineCollection(segs, array=prog, cmap="viridis", norm=plt.Normalize(0, 1),
                                                     linewidths=1.2))
                    k0 += len(p)
                if i == 0:
                    ax.set_title(lb, fontsize=8)
            ax = axes[i, 0]
            if inp is not None:
                ax.imshow(1.0 - inp, cmap="gray", vmin=0, vmax=1, extent=(0, size, 0, size))
            ax.set_ylabel(sid, fontsize=6)
            if i == 0:
                ax.set_title("input ink", fontsize=8)
        for ax in axes.ravel():
            ax.set_xlim(0, size)
            ax.set_ylim(0, size)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_aspect("equal")
        title = fig.suptitle(f"{data_label(ds, any(next(iter(v.values())).get('synthetic') for v in lines.values()))}, "
                             f"split {sp}: /s renders, path coloured by writing progress", fontsize=8)
        fig.tight_layout()
        fit_title(fig, title)
        out_dir.mkdir(parents=True, exist_ok=True)
        path = out_dir / f"{safe_name(ds)}__{safe_name(sp)}.png"
        fig.savefig(path, dpi=110, metadata={"Software": None})
        plt.close(fig)
        written.append(path)
    return written
