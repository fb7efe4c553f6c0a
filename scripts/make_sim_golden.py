"""Regenerate the golden simulator snapshot ``tests/data/sim_golden.npz`` (tests/test_sim_golden.py).

A short log, built here so it needs no dataset: 0.75 s at 120 Hz of a vertical brush that
descends onto the paper, presses to 1.2 mm while drawing a 30 mm S-curve, and lifts. It is
simulated with the default brush, seed 0, on the default Canvas, and the contact states, the
footprint contours and the ink are stored. Regenerate only when a simulator change is meant
to move the output beyond the test's tolerances, and say so (with SIM_VERSION bumped).

    .venv/bin/python scripts/make_sim_golden.py [--out tests/data/sim_golden.npz]
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path

import numpy as np

from callibench.atomic import atomic_write
from callibench.sim import SIM_VERSION, BrushParams, simulate
from callibench.trajectory import Trajectory

RATE_HZ = 120.0
N_FRAMES = 90


def golden_trajectory() -> Trajectory:
    """The snapshot's trajectory: (t s, pos mm, quat xyzw) of the S-curve stroke described above."""
    t = np.arange(N_FRAMES) / RATE_HZ
    u = np.linspace(0.0, 1.0, N_FRAMES)
    x = 25.0 + 30.0 * u
    y = 40.0 + 6.0 * np.sin(2.0 * np.pi * u)
    press = 1.2 * np.sin(np.pi * np.clip((u - 0.1) / 0.8, 0.0, 1.0))  # 0 at both ends
    z = np.where((u < 0.1) | (u > 0.9), 3.0 * np.abs(np.clip(np.minimum(u - 0.1, 0.9 - u), None, 0.0)) / 0.1, -press)
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (N_FRAMES, 1))
    return Trajectory(t, np.column_stack([x, y, z]), quat)


def snapshot() -> dict[str, np.ndarray]:
    """Simulate the golden trajectory -> the arrays stored in the snapshot."""
    res = simulate(golden_trajectory(), BrushParams(), seed=0)
    return {
        "simulator_version": np.array(SIM_VERSION),
        "c": res.contact.c.astype(np.float32),
        "mu": res.contact.mu.astype(np.float32),
        "sigma": res.contact.sigma.astype(np.float32),
        "contours": res.contours.astype(np.float32),
        "ink_u8": np.round(np.clip(res.ink, 0.0, 1.0) * 255.0).astype(np.uint8),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "tests/data/sim_golden.npz")
    args = ap.parse_args()
    buf = io.BytesIO()
    np.savez_compressed(buf, **snapshot())
    with atomic_write(args.out, "wb") as f:
        f.write(buf.getvalue())
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
