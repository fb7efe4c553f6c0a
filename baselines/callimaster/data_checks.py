"""Measurements behind the Stage IV / V data and priors (the numbers quoted in README.md).

    python -m callibench.baselines.callimaster.data_checks prior-stats --root V2_ROOT [--n 540]
    python -m callibench.baselines.callimaster.data_checks pseudo-check --pseudo PSEUDO.npz [--n 32 --n-sim 24]
    python -m callibench.baselines.callimaster.data_checks pseudo-figure --pseudo PSEUDO.npz --out FIG.png

* ``prior-stats``: over the ``train`` logs of a CalliTraj-synth root (synthetic), resampled to T = 384:
  lowest / highest tip height, duration, contact-path length over the scan's skeleton length, and
  Omega_z, Omega_revisit (several radii and gaps), Omega_break on the true trajectories (the
  non-violating reference the defaults are read from). Percentiles 0, 5, 25, 50, 75, 95, 100.
* ``pseudo-check``: for the first N pseudo-actions of a cached :class:`.pseudo.PseudoSet`, L_real's terms
  with the pseudo-action as the prediction and the clean font image as the target (surrogate +
  renderer at 128 px), timed forward and backward per batch of 4, the surrogate-rendered ink IoU;
  and for the first ``n_sim`` the bristle simulator's ink (default brush, seed 0) IoU against the font
  image at 256 px. Means with 95 % bootstrap intervals (:func:`callibench.stats.bootstrap_ci`).
* ``pseudo-figure``: four pseudo-actions over their font images, coloured by phase, above the
  simulator's ink of each.

All output is JSON on stdout (figure: the PNG). These measure synthetic labels and synthetic data.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

PCTS = [0, 5, 25, 50, 75, 95, 100]


def _pct(a) -> list[float]:
    return [round(float(x), 4) for x in np.percentile(np.asarray(a, float), PCTS)]


def _ci(v) -> dict:
    from callibench.stats import bootstrap_ci

    v = np.asarray(v, float)
    m, lo, hi = bootstrap_ci(v)
    return {"mean": float(m), "ci95": [float(lo), float(hi)], "n": int(len(v))}


def prior_stats(root: str | Path, n: int | None = None) -> dict:
    """Statistics of the train logs of ``root`` (see the module docstring)."""
    from callibench.data.mcap_io import read_sample

    from .priors import contact_path_length, omega_break, omega_revisit, omega_z, skeleton_length_mm
    from .unlabeled import synth_train_rows

    root = Path(root)
    rows = synth_train_rows(root)
    if n is not None and n < len(rows):
        rows = rows[:: max(1, len(rows) // n)][:n]
    zmin, zmax, ratio, brk, dur, oz = [], [], [], [], [], []
    rev: dict[str, list[float]] = {}
    for _sid, rel, _ch in rows:
        s = read_sample(root / rel)
        tr = s.trajectory
        zmin.append(tr.pos[:, 2].min())
        zmax.append(tr.pos[:, 2].max())
        dur.append(tr.duration)
        r = tr.resample_time(n=384)
        xy = torch.tensor(r.pos[None, :, :2])
        c = torch.tensor((r.pos[None, :, 2] < 0).astype(np.float64))
        ratio.append(float(contact_path_length(xy, c)[0]) / skeleton_length_mm(s.image))
        for rad in (1.0, 2.0, 3.0):
            for gap in (8, 16, 32):
                rev.setdefault(f"r{rad}_g{gap}", []).append(float(omega_revisit(xy, c, radius_mm=rad, min_gap=gap)))
        brk.append(float(omega_break(c, window=3)))
        oz.append(float(omega_z(torch.tensor(r.pos[None, :, 2]), c)))
    return {"root": str(root), "n_logs": len(rows), "percentiles": PCTS, "z_min_mm": _pct(zmin), "z_max_mm": _pct(zmax),
            "duration_s": _pct(dur), "contact_len_over_skeleton_len": _pct(ratio), "omega_break_w3": _pct(brk),
            "omega_z_default_band": _pct(oz), "omega_revisit": {k: _pct(v) for k, v in rev.items()}}


def pseudo_check(pseudo: str | Path, n: int = 32, n_sim: int = 24, batch: int = 4) -> dict:
    """L_real terms, timing and ink IoU of cached pseudo-actions (see the module docstring)."""
    from callibench.canvas import DEFAULT_CANVAS
    from callibench.data.fontdata import load_character
    from callibench.forward.raster import downsample_coverage
    from callibench.geometry import rot6d_to_matrix
    from callibench.metrics.image import iou
    from callibench.sim import BrushParams, simulate_batch

    from .pseudo import PseudoSet, action_to_trajectory
    from .real_loss import RealLossWeights, real_loss

    ps = PseudoSet.load(pseudo)
    n = min(n, len(ps))
    per, batches, times = [], [], []
    for b0 in range(0, n, batch):
        idx = list(range(b0, min(n, b0 + batch)))
        tgt = downsample_coverage(torch.tensor(np.stack([load_character(ps.chars[i]).ink for i in idx]), dtype=torch.float32), 128)
        u = ps.u[idx].astype(np.float64)
        xyz = torch.tensor(u[..., :3], requires_grad=True)
        R = torch.tensor(rot6d_to_matrix(u[..., 3:]))
        logit = torch.tensor(np.where(ps.contact[idx] > 0.5, 10.0, -10.0))
        keep: dict = {}
        t0 = time.perf_counter()
        loss, info = real_loss(xyz, R, logit, torch.tensor(ps.duration[idx]), tgt, DEFAULT_CANVAS,
                               torch.tensor(ps.skeleton_len_mm[idx]), None, RealLossWeights(), keep=keep)
        t1 = time.perf_counter()
        loss.backward()
        times.append({"batch": len(idx), "frames_mean": info["frames"], "forward_s": round(t1 - t0, 3),
                      "backward_s": round(time.perf_counter() - t1, 3)})
        batches.append(info)
        ink = keep["ink"].detach().numpy()
        per += [float(iou(ink[j], tgt[j].numpy())) for j in range(len(idx))]
    sim = []
    for i in range(min(n_sim, n)):
        tr = action_to_trajectory(ps.u[i], ps.duration[i]).resample_time(rate_hz=120.0)
        ink = simulate_batch([tr], BrushParams(), DEFAULT_CANVAS, 0)[0].ink
        sim.append(float(iou(ink, load_character(ps.chars[i]).ink)))
    out = {"pseudo": str(pseudo), "n": n, "n_sim": len(sim), "surrogate_iou128": _ci(per), "sim_iou256": _ci(sim),
           "durations_s": _ci(ps.duration[:n]), "skeleton_over_median_len": _ci(ps.skeleton_len_mm[:n] / ps.median_len_mm[:n]),
           "timing": times}
    for k in ("img", "z", "len_ratio", "revisit", "break"):
        out[f"{k}_batch_means"] = _ci([b[k] for b in batches])
    return out


def pseudo_figure(pseudo: str | Path, out: str | Path, idx: tuple[int, ...] = (0, 4, 5, 9)) -> Path:
    """The figure of the module docstring, written to ``out`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from callibench.canvas import DEFAULT_CANVAS
    from callibench.data.fontdata import load_character
    from callibench.metrics.image import iou
    from callibench.sim import BrushParams, simulate_batch

    from .pseudo import PHASES, PseudoSet, action_to_trajectory

    ps = PseudoSet.load(pseudo)
    colours = ("0.75", "tab:orange", "tab:blue", "tab:green")
    fig, ax = plt.subplots(2, len(idx), figsize=(3 * len(idx), 6.4))
    for j, i in enumerate(idx):
        ink = load_character(ps.chars[i]).ink
        u = ps.u[i]
        a = ax[0, j]
        a.imshow(1 - ink, cmap="gray", vmin=0, vmax=1, extent=(0, 80, 0, 80))
        for k in range(len(PHASES)):
            m = ps.phase[i] == k
            a.scatter(u[m, 0], u[m, 1], s=3, c=colours[k], label=PHASES[k] if j == 0 else None)
        a.set_title(f"U+{ord(ps.chars[i]):04X}  {ps.n_strokes[i]} strokes, {ps.duration[i]:.1f} s", fontsize=9)
        a.set_xticks([])
        a.set_yticks([])
        tr = action_to_trajectory(u, ps.duration[i]).resample_time(rate_hz=120.0)
        sim = simulate_batch([tr], BrushParams(), DEFAULT_CANVAS, 0)[0].ink
        b = ax[1, j]
        b.imshow(1 - sim, cmap="gray", vmin=0, vmax=1)
        b.set_title(f"simulator ink, IoU {iou(sim, ink):.2f} vs font", fontsize=9)
        b.set_xticks([])
        b.set_yticks([])
    ax[0, 0].legend(loc="lower left", fontsize=7, markerscale=3)
    fig.suptitle("Stage IV pseudo-actions (synthetic labels from g_phi stage3-small): tip xy by phase over the font image; "
                 "below, the bristle simulator's ink (default brush)", fontsize=9)
    fig.tight_layout()
    out = Path(out)
    from callibench.atomic import atomic_write

    with atomic_write(out, "wb") as f:
        fig.savefig(f, dpi=90, format="png")
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m callibench.baselines.callimaster.data_checks", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("prior-stats", help="statistics of a CalliTraj-synth root's train logs behind the priors' defaults")
    a.add_argument("--root", required=True)
    a.add_argument("--n", type=int, default=None, help="evenly spaced subset of the train logs (default all)")
    b = sub.add_parser("pseudo-check", help="L_real terms, timing and ink IoU of cached pseudo-actions")
    b.add_argument("--pseudo", required=True)
    b.add_argument("--n", type=int, default=32)
    b.add_argument("--n-sim", type=int, default=24)
    c = sub.add_parser("pseudo-figure", help="figure of four pseudo-actions")
    c.add_argument("--pseudo", required=True)
    c.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    if args.cmd == "prior-stats":
        print(json.dumps(prior_stats(args.root, args.n), indent=1))
    elif args.cmd == "pseudo-check":
        print(json.dumps(pseudo_check(args.pseudo, args.n, args.n_sim), indent=1))
    else:
        print(pseudo_figure(args.pseudo, args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
