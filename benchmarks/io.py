"""CalliTraj log write/read speed, against the plain mcap reader in the same run.

    .venv/bin/python benchmarks/io.py [--frames 384] [--repeat 20]

Prints seconds per log for write_sample and read_sample (full validation, PNG decode),
and the ratio of read_sample to a bare iteration over the same file's messages with
the mcap library (the floor any reader pays).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from scipy.spatial.transform import Rotation

from callibench.data.mcap_io import Sample, SampleMeta, read_sample, write_sample
from callibench.trajectory import Trajectory


def _best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=384)
    ap.add_argument("--repeat", type=int, default=20)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    n = a.frames
    traj = Trajectory(np.arange(n) / 120.0, rng.uniform(0, 80, (n, 3)), Rotation.random(n, random_state=0).as_quat(), rng.random(n) < 0.5)
    img = (rng.random((256, 256)) < 0.2).astype(np.float32)
    sample = Sample(traj, SampleMeta("bench", calligrapher="b", synthetic=True), image=img)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "b.mcap"
        t_write = _best(lambda: write_sample(p, sample), a.repeat)
        t_read = _best(lambda: read_sample(p), a.repeat)

        def bare() -> None:
            with open(p, "rb") as f:
                for _ in make_reader(f).iter_messages():
                    pass

        t_bare = _best(bare, a.repeat)
    print(f"{n}-frame log with a 256x256 scan (best of {a.repeat}):")
    print(f"  write_sample   {t_write * 1e3:8.2f} ms")
    print(f"  read_sample    {t_read * 1e3:8.2f} ms")
    print(f"  bare mcap iter {t_bare * 1e3:8.2f} ms   read_sample / bare = {t_read / t_bare:.2f}x")


if __name__ == "__main__":
    main()
