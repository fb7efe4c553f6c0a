"""Regenerate the simulator-fitted width -> depth calibration of the /s protocol.

CalliRewrite's procedure on our particle brush: a vertical brush writes a straight stroke
at each of a range of press depths; the measured ink widths, inverted by interpolation,
turn a Centerline's widths into tip heights. The table is written to
``callibench/assets/calibration_sim.json`` with the hash of the brush it was fitted on.

Usage::

    .venv/bin/python scripts/calibrate_width_depth.py [--out PATH] [--seed 0]

Takes about a minute on one CPU core for the default brush (12 strokes, batched).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from callibench.atomic import atomic_write_text
from callibench.protocols import calibration_path, fit_calibration
from callibench.sim import BrushParams


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(calibration_path("sim")), help="output JSON (default: the packaged table)")
    ap.add_argument("--seed", type=int, default=0, help="bristle-root seed of the brush")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    cal = fit_calibration(BrushParams(), seed=args.seed)
    atomic_write_text(args.out, json.dumps(cal.to_dict(), indent=1) + "\n")
    for d, w in zip(cal.depths_mm, cal.widths_mm):
        print(f"depth {d:5.2f} mm -> width {w:6.3f} mm")
    print(f"wrote {args.out} (brush {cal.brush_hash}) in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
