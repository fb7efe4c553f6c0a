"""Build (or resume) a CalliTraj-synth dataset root and report what it measured.

Usage::

    nice .venv/bin/python scripts/build_synth.py --n 1000 --out data/callitraj-synth --workers 2 \
        --report synth-report.md --figure synth-fig1.png

The build is ``callibench data synth`` (same seed, same bytes, resumable). The report is
computed from the logs' own metadata, so it covers every sample in the root, however many
runs wrote them: per calligrapher, the scan-vs-stroke-mask IoU, the tip path's mean distance
from the median (the paper's Fig. 1 effect), the width tracking error, and how often contact
segmentation recovers the intended number of pen-down segments. The figure shows a few scans
with the tip path of the pen-down frames projected in red, like the paper's Fig. 1.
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


def figure(root: Path, out: Path, n: int = 6) -> None:
    """Scans with the pen-down tip path in red (the paper's Fig. 1), ``n`` samples."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from callibench.data.mcap_io import read_sample

    paths = sorted((root / "logs").glob("*/*.mcap"))[:n]
    if not paths:
        raise FileNotFoundError(f"{root}: no logs to draw")
    fig, axes = plt.subplots(1, len(paths), figsize=(2.6 * len(paths), 2.9))
    for ax, p in zip(np.atleast_1d(axes), paths):
        s = read_sample(p)
        c = s.meta.canvas
        ax.imshow(1.0 - s.image, cmap="gray", vmin=0, vmax=1, extent=(0, c.size_mm, 0, c.size_mm))
        tr = s.trajectory
        down = tr.pos[:, 2] < 0
        xy = np.where(down[:, None], tr.pos[:, :2], np.nan)
        ax.plot(xy[:, 0], xy[:, 1], color="red", lw=0.8)
        ax.set_title(f"U+{ord(s.meta.character):04X} {s.meta.calligrapher}", fontsize=8)  # CJK fonts may be absent
        ax.set_axis_off()
    fig.suptitle("CalliTraj-synth: scans (world brush) with the tip path in red", fontsize=9)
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
    ap.add_argument("--no-build", action="store_true", help="only report on an existing root")
    args = ap.parse_args(argv)

    if not args.no_build:
        from callibench.data.synth import SynthConfig, build_dataset

        t0 = time.perf_counter()
        res = build_dataset(args.out, args.n, SynthConfig(seed=args.seed, rate_hz=args.rate), workers=args.workers)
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
