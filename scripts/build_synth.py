"""Build (or resume) a CalliTraj-synth dataset root and report what it measured.

Usage::

    nice .venv/bin/python scripts/build_synth.py --n 1000 --out data/callitraj-synth --workers 2 \
        --report synth-report.md --figure synth-fig1.png

The build is ``callibench data synth`` (same seed, same bytes, resumable). The report is
computed from the logs' own metadata, so it covers every sample in the root, however many
runs wrote them: per calligrapher, the scan-vs-stroke-mask IoU, the tip path's mean distance
from the median (the paper's Fig. 1 effect), the width tracking error, and how often contact
segmentation recovers the intended number of pen-down segments. The figure shows a few scans
with the tip path of the pen-down frames projected in red, like the paper's Fig. 1 (v2 logs:
the recorded path in red and the true world path in blue); ``--streaks`` draws dry-brush
streaks and stroke ends close up.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np


def report(root: Path) -> tuple[str, dict]:
    """Per-calligrapher statistics of a CalliTraj-synth root -> (Markdown, dict)."""
    from callibench.data.mcap_io import read_sample
    from callibench.trajectory import segment_strokes

    rows: dict[str, list[dict]] = defaultdict(list)
    for p in sorted((root / "logs").glob("*/*.mcap")):
        s = read_sample(p)
        st = s.meta.extra.get("stats", {})
        found = len(segment_strokes(s.trajectory))
        rows[s.meta.calligrapher].append(
            {
                "script": s.meta.script,
                "iou": st.get("iou", float("nan")),
                "tip_median_mm": st.get("tip_median_mm", float("nan")),
                "width_mae_mm": st.get("width_mae_mm", float("nan")),
                "width_rel_err": st.get("width_rel_err", float("nan")),
                "seg_ok": found == s.meta.n_segments,
                "segments": s.meta.n_segments,
                "duration_s": s.trajectory.duration,
            }
        )
    out = {}
    lines = [
        "| calligrapher | script | n | IoU scan vs masks | tip-median mm | width MAE mm | width rel. err | segments recovered | segments/char |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    allr = [r for v in rows.values() for r in v]
    for name in sorted(rows) + (["all"] if allr else []):
        r = allr if name == "all" else rows[name]
        m = {k: float(np.nanmean([x[k] for x in r])) for k in ("iou", "tip_median_mm", "width_mae_mm", "width_rel_err", "segments")}
        m["seg_recovered"] = float(np.mean([x["seg_ok"] for x in r]))
        m["n"] = len(r)
        out[name] = m
        script = r[0]["script"] if name != "all" else "-"
        lines.append(
            f"| {name} | {script} | {m['n']} | {m['iou']:.3f} | {m['tip_median_mm']:.2f} | {m['width_mae_mm']:.2f} | "
            f"{100 * m['width_rel_err']:.1f} % | {100 * m['seg_recovered']:.1f} % | {m['segments']:.1f} |"
        )
    return "CalliTraj-synth report for " + str(root) + "\n\n" + "\n".join(lines) + "\n", out


def _paths(p: Path, s) -> tuple[np.ndarray, np.ndarray | None]:
    """Pen-down xy of the recorded trajectory and of the true one (v2 logs; None for v1)."""
    from callibench.data.synth import read_true_trajectory

    tr = s.trajectory
    rec = np.where((tr.pos[:, 2] < 0)[:, None], tr.pos[:, :2], np.nan)
    try:
        t = read_true_trajectory(p)
    except ValueError:
        return rec, None
    return rec, np.where((t.pos[:, 2] < 0)[:, None], t.pos[:, :2], np.nan)


def figure(root: Path, out: Path, n: int = 6) -> None:
    """Scans with the pen-down tip path (the paper's Fig. 1), ``n`` samples: the recorded path
    in red and, for v2 logs, the true world path in blue."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from callibench.data.mcap_io import read_sample

    # The first log of each calligrapher, so the figure shows n different writers.
    firsts = [sorted(d.glob("*.mcap")) for d in sorted((root / "logs").iterdir()) if d.is_dir()]
    paths = [f[0] for f in firsts if f][:n]
    if not paths:
        raise FileNotFoundError(f"{root}: no logs to draw")
    fig, axes = plt.subplots(1, len(paths), figsize=(2.6 * len(paths), 2.9))
    v2 = False
    for ax, p in zip(np.atleast_1d(axes), paths):
        s = read_sample(p)
        c = s.meta.canvas
        ax.imshow(1.0 - s.image, cmap="gray", vmin=0, vmax=1, extent=(0, c.size_mm, 0, c.size_mm))
        rec, true = _paths(p, s)
        if true is not None:
            v2 = True
            ax.plot(true[:, 0], true[:, 1], color="tab:blue", lw=0.7)
        ax.plot(rec[:, 0], rec[:, 1], color="red", lw=0.5)
        ax.set_title(f"U+{ord(s.meta.character):04X} {s.meta.calligrapher}", fontsize=8)  # CJK fonts may be absent
        ax.set_axis_off()
    gap = read_sample(paths[0]).meta.extra.get("world_gap", "v1")
    title = ("CalliTraj-synth v2 (synthetic; world gap: " + gap + "): scans, recorded tip path (red), true tip path (blue)"
             if v2 else "CalliTraj-synth: scans (world brush) with the tip path in red")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=150)


def _end_turns(true) -> list[tuple[float, int, int]]:
    """(turn in rad over the last ~12 pen-down frames, start, end) of every pen-down segment."""
    from callibench.trajectory import segment_strokes

    out = []
    for a, b in segment_strokes(true):
        if b - a < 14:
            continue
        xy = true.pos[a:b, :2]
        d1, d2 = xy[-8] - xy[-14], xy[-2] - xy[-8]
        if min(np.linalg.norm(d1), np.linalg.norm(d2)) < 0.3:
            continue
        ang = abs(np.arctan2(d1[0] * d2[1] - d1[1] * d2[0], d1 @ d2))
        out.append((float(ang), a, b))
    return out


def streaks_figure(root: Path, out: Path, n: int = 4) -> None:
    """Dry-brush streaks and hooked stroke ends on v2 scans. Top row: the ``n`` scans whose
    world ink ran dry longest (``extra.stats.dry_frames``). Bottom row: 16 mm close-ups of the
    ``n`` pen-down segment ends that turn most over their last frames (where the ink has not
    run dry), with the true tip path in blue."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from callibench.data.mcap_io import read_meta, read_sample
    from callibench.data.synth import read_true_trajectory

    logs = sorted((root / "logs").glob("*/*.mcap"))
    metas = [(read_meta(p).extra.get("stats", {}).get("dry_frames", 0.0), p) for p in logs]
    if not metas:
        raise FileNotFoundError(f"{root}: no logs to draw")
    dry = sorted(metas, key=lambda x: (-x[0], str(x[1])))[:n]
    ends = []
    for frac, p in metas:
        t = read_true_trajectory(p)
        img = read_sample(p).image
        c = read_meta(p).canvas
        for ang, a, b in _end_turns(t):
            u, v = np.clip(c.mm_to_px(t.pos[b - 1, :2]).astype(int), 0, c.px - 1)
            if img[v, u] > 0.5:  # still inking there (not run dry)
                ends.append((ang, p, a, b))
    ends = sorted(ends, key=lambda x: (-x[0], str(x[1])))[:n]
    fig, axes = plt.subplots(2, n, figsize=(2.6 * n, 5.4), squeeze=False)
    for ax, (frac, p) in zip(axes[0], dry):
        s = read_sample(p)
        c = s.meta.canvas
        ax.imshow(1.0 - s.image, cmap="gray", vmin=0, vmax=1, extent=(0, c.size_mm, 0, c.size_mm))
        ax.set_title(f"U+{ord(s.meta.character):04X} {s.meta.calligrapher}\ndry (load < 30 %) {100 * frac:.0f} % of frames", fontsize=7)
    for ax, (ang, p, a, b) in zip(axes[1], ends):
        s = read_sample(p)
        c = s.meta.canvas
        t = read_true_trajectory(p)
        x, y = t.pos[b - 1, :2]
        ax.imshow(1.0 - s.image, cmap="gray", vmin=0, vmax=1, extent=(0, c.size_mm, 0, c.size_mm))
        ax.plot(t.pos[a:b, 0], t.pos[a:b, 1], color="tab:blue", lw=0.8)
        ax.set_xlim(x - 8, x + 8)
        ax.set_ylim(y - 8, y + 8)
        ax.set_title(f"stroke end, U+{ord(s.meta.character):04X} {s.meta.calligrapher}\nturns {np.degrees(ang):.0f} deg in its last frames", fontsize=7)
    for ax in axes.ravel():
        ax.set_axis_off()
    fig.suptitle("CalliTraj-synth v2 (synthetic): dry-brush streaks (top); hooked stroke ends, the lagging tip flaring each turn (bottom)", fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=150)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="characters (default 1000)")
    ap.add_argument("--out", type=Path, required=True, help="dataset root")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=float, default=120.0, help="motion-capture rate, Hz")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--report", type=Path, default=None, help="write the Markdown report here")
    ap.add_argument("--figure", type=Path, default=None, help="write the Fig. 1-style figure here (PNG)")
    ap.add_argument("--streaks", type=Path, default=None, help="write the dry-brush / stroke-end figure here (PNG, v2 roots)")
    ap.add_argument("--world-gap", default="all", help="world-gap setting of the build (none|brush|ink|measurement|all)")
    ap.add_argument("--no-build", action="store_true", help="only report on an existing root")
    args = ap.parse_args(argv)

    if not args.no_build:
        from callibench.data.synth import SynthConfig, build_dataset

        t0 = time.perf_counter()
        res = build_dataset(args.out, args.n, SynthConfig(seed=args.seed, rate_hz=args.rate, world_gap=args.world_gap), workers=args.workers)
        dt = time.perf_counter() - t0
        k = len(res["written"])
        print(f"built {k} samples ({res['skipped']} already there) in {dt:.0f} s"
              + (f": {dt / k:.1f} s per character with {args.workers} worker(s)" if k else ""))
    md, stats = report(args.out)
    print(md)
    if args.report:
        args.report.write_text(md + "\n```json\n" + json.dumps(stats, indent=1) + "\n```\n", encoding="utf-8")
    if args.figure:
        figure(args.out, args.figure)
        print(f"figure -> {args.figure}")
    if args.streaks:
        streaks_figure(args.out, args.streaks)
        print(f"figure -> {args.streaks}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
