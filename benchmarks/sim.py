"""Speed of the particle bristle simulator (callibench.sim), reported as ratios measured
in one run.

    .venv/bin/python benchmarks/sim.py [--quick] [--json out.json]

The test character is a 384-frame straight stroke with press-in to 2 mm and lift
(``callibench.sim.scenes.straight_stroke``). The reference kernel does, on the same
particle arrays (3 x N_h N_p float32) and per frame, the least any simulator of this brush
must do: one explicit integration step, one 3x3 rotation of the target offsets, one
projection x += s (t - x) and one clamp of z at the paper, in numpy. The ratio
simulator / reference says how close the simulator is to this machine's limit.

Three simulators are timed in the same run: ``engine="reference"`` (the loop that rendered
the committed /s rows), the fast loop with ``air="full"`` (every frame integrated) and the
default fast loop (closed-form air). On a shared machine compare only ratios of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from callibench.sim import BrushParams, make_brush, simulate, simulate_batch  # noqa: E402
from callibench.sim.scenes import brush_quat, straight_stroke  # noqa: E402
from callibench.geometry import quat_to_matrix  # noqa: E402


def reference_kernel(params: BrushParams, n_frames: int) -> float:
    """Seconds for the minimal per-frame particle work over ``n_frames`` frames."""
    geo = make_brush(params, 0)
    rest = geo.rest
    M = rest.shape[1]
    s = np.tile(geo.gain.astype(np.float32), params.n_bristles)
    R = quat_to_matrix(np.tile(brush_quat(0.2, 0.3), (n_frames, 1))).astype(np.float32)
    p = np.zeros((n_frames, 3), np.float32)
    p[:, 0] = np.linspace(20, 60, n_frames)
    x = np.zeros((3, M), np.float32)
    xp = np.zeros_like(x)
    tgt = np.empty_like(x)
    tmp = np.empty_like(x)
    t0 = time.perf_counter()
    for t in range(n_frames):
        np.subtract(x, xp, out=tmp)  # explicit integration
        xp, x = x, xp
        np.multiply(tmp, np.float32(0.3), out=x)
        x += xp
        np.matmul(R[t], rest, out=tgt)  # 3x3 rotation of the target offsets
        tgt += p[t][:, None]
        np.subtract(tgt, x, out=tmp)  # projection x += s (t - x)
        tmp *= s
        x += tmp
        np.maximum(x[2], 0.0, out=x[2])  # clamp z at the paper
    return time.perf_counter() - t0


def best_of(fn, repeats: int) -> float:
    return min(fn() for _ in range(repeats))


def time_sim(params: BrushParams, n_frames: int, repeats: int, **kw) -> dict[str, float]:
    """Best of ``repeats`` simulations of the straight stroke; ``kw`` picks engine / air mode."""
    tr = straight_stroke(2.0, n_frames=n_frames)
    best: dict[str, float] | None = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = simulate(tr, params, **kw)
        total = time.perf_counter() - t0
        row = {"total_s": total, **res.timings, "contact_frames": int(res.in_contact.sum())}
        if best is None or total < best["total_s"]:
            best = row
    assert best is not None
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats and no scaling sweep")
    ap.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    args = ap.parse_args()
    rep = 1 if args.quick else 3
    T = 384
    default = BrushParams()
    out: dict[str, object] = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus", "frames": T}

    ref = best_of(lambda: reference_kernel(default, T), rep)
    n_particles = default.n_total
    print(f"default brush: {default.n_bristles} bristles x {default.n_particles} particles = {n_particles} particles, {T} frames")
    print(f"  reference kernel          {ref:7.3f} s per character")
    # The loop that rendered the committed /s rows, the fast loop integrating every frame, and the
    # fast loop with closed-form air (the default), all measured here against the same kernel.
    variants = {"reference engine": {"engine": "reference"}, "fast, air=full": {"air": "full"}, "fast (default)": {}}
    runs = {name: time_sim(default, T, rep, **kw) for name, kw in variants.items()}
    for name, sim in runs.items():
        print(f"  {name}:")
        print(f"    total                   {sim['total_s']:7.3f} s per character   ratio to reference {sim['total_s'] / ref:5.2f}x")
        print(f"    particle loop           {sim['particles_s']:7.3f} s                 ratio to reference {sim['particles_s'] / ref:5.2f}x"
              f"  ({sim['air_frames']} air frames)")
        print(f"    cross-sections          {sim['sections_s']:7.3f} s  ({sim['contact_frames']} contact frames)")
        print(f"    ink                     {sim['ink_s']:7.3f} s")
    sim = runs["fast (default)"]
    old = runs["reference engine"]
    print(f"  fast / reference engine: total {sim['total_s'] / old['total_s']:.2f}, particle loop {sim['particles_s'] / old['particles_s']:.2f}")
    print(f"  particle-frame updates    {n_particles * T / sim['particles_s'] / 1e6:7.2f} M/s (particle loop), "
          f"{n_particles * T / sim['total_s'] / 1e6:.2f} M/s (all)")
    print(f"  1,000 characters          {sim['total_s'] * 1000 / 60:7.1f} min")
    out.update(reference_s=ref, default=sim, variants=runs, ratio_total=sim["total_s"] / ref, ratio_particles=sim["particles_s"] / ref,
               ratio_particles_reference_engine=old["particles_s"] / ref, ratio_particles_air_full=runs["fast, air=full"]["particles_s"] / ref)

    # Batch of 4 characters through one particle loop.
    trs = [straight_stroke(2.0, n_frames=T, start_mm=(20.0, 20.0 + 12 * i), end_mm=(60.0, 20.0 + 12 * i)) for i in range(4)]
    tb = best_of(lambda: (lambda t0: (simulate_batch(trs, default), time.perf_counter() - t0)[1])(time.perf_counter()), rep)
    print(f"  batch of 4                {tb / 4:7.3f} s per character")
    out["batch4_per_char_s"] = tb / 4

    if not args.quick:
        print("scaling (particle loop / reference kernel, each measured here):")
        rows = []
        for nb, npart, nf in [(125, 50, 384), (250, 50, 384), (500, 50, 384), (500, 25, 384), (500, 100, 384), (500, 50, 96), (500, 50, 192)]:
            p = BrushParams(n_bristles=nb, n_particles=npart)
            r = time_sim(p, nf, 1)
            ro = time_sim(p, nf, 1, engine="reference")
            rk = reference_kernel(p, nf)
            rows.append({"bristles": nb, "particles": npart, "frames": nf, "sim_s": r["total_s"], "particles_s": r["particles_s"],
                         "reference_engine_particles_s": ro["particles_s"], "reference_s": rk})
            print(f"  {nb:4d} x {npart:3d} x {nf:3d} frames: sim {r['total_s']:6.3f} s (loop {r['particles_s']:6.3f} s = "
                  f"{r['particles_s'] / rk:4.2f}x; reference engine loop {ro['particles_s'] / rk:4.2f}x), reference {rk:6.3f} s")
        out["scaling"] = rows
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
