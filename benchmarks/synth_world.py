"""CalliTraj-synth v2 world speed: the footprint world brush + world ink against the particle
simulator (the ``none`` control's brush), inking the same planned characters, on this CPU.

For each character: one plan (the builder's, calibrated on the world brush), then

* world: :func:`footprints` + :func:`deposit` (load, streaks) on the 2x canvas;
* particle: the control's pen-down-window simulation with ink (default BrushParams, 500 x 50)
  on the same 2x canvas (what ``--world-gap none`` runs per pass).

Prints per-character seconds for both and the ratio particle / world measured in this run.

    .venv/bin/python benchmarks/synth_world.py [--chars 永心] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import math
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--chars", default="永心", help="characters to plan (needs the stroke data)")
    ap.add_argument("--repeat", type=int, default=3, help="timed repeats of the world side (the best is kept)")
    args = ap.parse_args()

    import numpy as np

    from callibench.data.fontdata import load_character
    from callibench.data.synth import SampleSpec, SynthConfig, calibrate, calligrapher, centerline_strokes, draw_habits, plan_character
    from callibench.data.synth.build import world_for
    from callibench.data.synth.world.ink import deposit
    from callibench.data.synth.world.footprint import footprints
    from callibench.data.synth.world.particle import control_brush, particle_windows
    from callibench.data.synth.writer import PHASE_AIR

    cfg = SynthConfig(seed=0)
    rows = []
    for i, ch in enumerate(args.chars):
        spec = SampleSpec(i, "synth-reg01" if i % 2 == 0 else "synth-run01", ch)
        style = calligrapher(spec.calligrapher)
        fc = load_character(ch, cfg.canvas)
        h = draw_habits(style, np.random.default_rng([0, i]))
        strokes = centerline_strokes(fc.centerline, h)
        world = world_for(style, cfg)
        cal = calibrate(world.brush, math.radians(style.tilt_deg.mean))
        plan = plan_character(strokes, h, cal, [cal.depth_for_width(s.width) for s in strokes])
        tr = plan.trajectory
        best = math.inf
        for _ in range(max(1, args.repeat)):
            t0 = time.perf_counter()
            fp = footprints(tr, world.brush)
            deposit(fp.contours, fp.in_contact, fp.tip_dir, world.canvas, world.ink_params, load=True, centre=fp.centre)
            best = min(best, time.perf_counter() - t0)
        t0 = time.perf_counter()
        particle_windows(tr, plan.phase != PHASE_AIR, control_brush(), world.canvas, 0, True)
        t_particle = time.perf_counter() - t0
        rows.append({"char": ch, "frames": len(tr), "world_s": round(best, 4), "particle_s": round(t_particle, 3),
                     "ratio_particle_over_world": round(t_particle / best, 1)})
        print(json.dumps(rows[-1], ensure_ascii=False))
    w = sum(r["world_s"] for r in rows)
    p = sum(r["particle_s"] for r in rows)
    print(json.dumps({"total_world_s": round(w, 4), "total_particle_s": round(p, 3), "ratio_particle_over_world": round(p / w, 1)}))


if __name__ == "__main__":
    main()
