"""Check the stroke data's 1024-box -> cell mapping against Arphic KaitiM GB.

Make Me a Hanzi's stroke outlines were cut from Arphic PL KaitiM GB (Debian package
``fonts-arphic-gkai00mp``: ``apt-get install -y fonts-arphic-gkai00mp``). The font has 1024
units per em with descender -124, so its em square is the stroke data's 1024 box (y from
-124 to 900); both are mapped so that square fills the Canvas cell. The script prints the
mean IoU of the union of each character's stroke masks with the font's glyph (must be
>= 0.9) and the fraction of median length inside its own stroke mask (must be >= 0.95),
over a seeded sample of characters. Exit status 1 if either bound fails.

Usage: .venv/bin/python scripts/check_stroke_mapping.py [--n 300] [--seed 0] [--data DIR]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main(argv: list[str] | None = None) -> int:
    from callibench.data.fontdata.glyphs import FontSource
    from callibench.data.fontdata.mapcheck import check_characters, find_gkai
    from callibench.data.fontdata.strokes import stroke_data_chars

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300, help="number of characters to sample (default 300)")
    ap.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    ap.add_argument("--data", default=None, help="callibench data directory (default $CALLIBENCH_DATA or the user cache)")
    args = ap.parse_args(argv)

    path = find_gkai()
    if path is None:
        print("gkai00mp.ttf not found: install it with `apt-get install -y fonts-arphic-gkai00mp`", file=sys.stderr)
        return 2
    font = FontSource.from_path(path)
    chars = [c for c in stroke_data_chars(args.data) if font.has(c)]
    rng = np.random.default_rng(args.seed)
    sample = [chars[i] for i in rng.choice(len(chars), size=min(args.n, len(chars)), replace=False)]
    rows = check_characters(sample, font, data=args.data)
    iou = np.array([r["iou"] for r in rows])
    inside = np.array([r["median_inside"] for r in rows])
    print(f"font: {path} ({len(chars)} of {len(stroke_data_chars(args.data))} stroke-data characters in its cmap)")
    print(f"characters checked: {len(rows)} (seed {args.seed})")
    print(f"IoU(union of stroke masks, glyph): mean {iou.mean():.4f}, median {np.median(iou):.4f}, min {iou.min():.4f}")
    print(f"median length inside own stroke mask: mean {inside.mean():.4f}, min {inside.min():.4f}, "
          f"characters >= 0.95: {np.mean(inside >= 0.95):.3f}")
    worst = sorted(rows, key=lambda r: r["iou"])[:5]
    print("lowest IoU: " + ", ".join(f"{r['char']} {r['iou']:.3f}" for r in worst))
    ok = iou.mean() >= 0.9 and inside.mean() >= 0.95
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
