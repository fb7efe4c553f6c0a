#!/usr/bin/env python
"""Measure the Enc ranking over the script test sets (issue: >= 90% of test characters).

For every test character of every built script set (see callibench.metrics.enc.ranking):
the fraction where Enc ranks the correct render (the same image with another appearance
seed) above (a) the image shifted by 10% of the cell, (b) the image thinned by erosion
(3 px disc on 256 px), (c) another character of the same set; also all three at once.
For the Running set it also reports the same with the correct render taken from the
script's other font (Long Cang <-> Zhi Mang Xing) instead.

Usage:
    python scripts/check_enc_ranking.py [--data DIR] [--scripts Regular Running ...] [--n N]
                                        [--seed 0] [--erode-px 3] [--shift 0.1] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def _fractions(cases) -> dict[str, float]:
    p = [c.passes for c in cases]
    out = {k: float(np.mean([x[k] for x in p])) for k in ("shift", "erode", "other")}
    out["all"] = float(np.mean([all(x.values()) for x in p]))
    return out


def _other_font_renders(items: list[tuple[str, str, np.ndarray]], data: str | None) -> list[tuple[int, np.ndarray]]:
    """For Running-set items: (index, the same character from the other Running font)."""
    import pandas as pd

    from callibench.data.fontdata import fetch, load_index
    from callibench.data.fontdata.glyphs import FontSource, render_glyph

    df: pd.DataFrame = load_index("Running", data)
    fonts = {}
    for pin in (fetch.LONG_CANG, fetch.ZHI_MANG_XING):
        pkg, _ = fetch.ensure_package(pin, data, verify=False)
        f = FontSource.from_fontsource(pkg)
        fonts[f.name] = f
    font_of = dict(zip(df["id"], df["font"]))
    out = []
    for k, (sid, ch, _) in enumerate(items):
        other = [f for name, f in fonts.items() if name != font_of.get(sid)]
        if len(other) == 1 and other[0].has(ch):
            img = render_glyph(other[0], ch)
            if img is not None:
                out.append((k, img))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=None)
    ap.add_argument("--scripts", nargs="*", default=["Regular", "Running", "Cursive", "Clerical"])
    ap.add_argument("--n", type=int, default=0, help="first N characters per set (0 = all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--erode-px", type=int, default=3)
    ap.add_argument("--shift", type=float, default=0.1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", default=None, help="also write the numbers here")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    from callibench.data.fontdata import load_script_set
    from callibench.metrics.enc import ENC_VERSION
    from callibench.metrics.enc.ranking import ranking_cases

    t0 = time.time()
    print(f"Enc {ENC_VERSION}; shift {args.shift:.0%} of the cell, erosion disc {args.erode_px} px (256 px cell)")
    print(f"{'set':<22} {'n':>4} {'(a) shift':>10} {'(b) erode':>10} {'(c) other':>10} {'all':>7}  Enc correct / shift / erode / other (mean)")
    report: dict = {"enc_version": ENC_VERSION, "shift_frac": args.shift, "erode_px": args.erode_px, "sets": {}}
    every = []
    for script in args.scripts:
        items = load_script_set(script, args.data)
        if args.n:
            items = items[: args.n]
        cases = ranking_cases([(c, im) for _, c, im in items], seed=args.seed, shift_frac=args.shift, erode_px=args.erode_px)
        every += cases
        rows = [(script, cases)]
        if script == "Running":
            alt = _other_font_renders(items, args.data)
            if alt:
                sub = [items[k] for k, _ in alt]
                alt_cases = ranking_cases([(c, im) for _, c, im in sub], seed=args.seed, shift_frac=args.shift,
                                          erode_px=args.erode_px, correct=[im for _, im in alt])
                rows.append(("Running (other font)", alt_cases))
        for name, cs in rows:
            f = _fractions(cs)
            m = [float(np.mean([getattr(c, k) for c in cs])) for k in ("correct", "shift", "erode", "other")]
            report["sets"][name] = {"n": len(cs), **f, "mean_enc": dict(zip(("correct", "shift", "erode", "other"), m))}
            print(f"{name:<22} {len(cs):>4} {f['shift']:>10.3f} {f['erode']:>10.3f} {f['other']:>10.3f} {f['all']:>7.3f}  "
                  + " / ".join(f"{v:.3f}" for v in m))
    f = _fractions(every)
    report["all_seed_positives"] = {"n": len(every), **f}
    print(f"{'all sets (seed)':<22} {len(every):>4} {f['shift']:>10.3f} {f['erode']:>10.3f} {f['other']:>10.3f} {f['all']:>7.3f}")
    print(f"({time.time() - t0:.0f} s)")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n", "utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
