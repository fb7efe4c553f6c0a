"""Time every registered metric on one (prediction, reference) pair and compare it with
the reference implementation its tests check it against, measured in the same run.

    .venv/bin/python benchmarks/metrics.py [--px 256] [--n 256 384] [--repeat 5]

Images: seeded random coverage images px x px (float32). Paths: seeded random walks of
1000 frames with smoothly varying orientations, resampled by the metrics to n points.
Each time is the best of ``--repeat`` runs of a loop long enough to take ~0.2 s.
Ratio = metric time / reference time (below 1: faster than the reference).
"""

from __future__ import annotations

import argparse
import sys
import timeit
from functools import lru_cache
from typing import Callable

import numpy as np
from scipy.spatial.distance import cosine as scipy_cosine_distance
from scipy.spatial.distance import jaccard
from scipy.spatial.transform import Rotation
from skimage.metrics import peak_signal_noise_ratio
from skimage.morphology import skeletonize

from callibench.metrics import METRICS, discrete_frechet, prepare_paths
from callibench.trajectory import Trajectory


def best_time(fn: Callable[[], object], repeat: int, budget_s: float = 0.2) -> float:
    """Best per-call time in seconds."""
    timer = timeit.Timer(fn)
    number, _ = timer.autorange()
    number = max(1, int(number * budget_s / 0.2))
    return min(timer.repeat(repeat=repeat, number=number)) / number


def frechet_brute(a: np.ndarray, b: np.ndarray) -> float:
    """Memoised recursive discrete Fréchet (the tests' reference)."""

    @lru_cache(maxsize=None)
    def c(i: int, j: int) -> float:
        d = float(np.linalg.norm(a[i] - b[j]))
        if i == 0 and j == 0:
            return d
        if i == 0:
            return max(c(0, j - 1), d)
        if j == 0:
            return max(c(i - 1, 0), d)
        return max(min(c(i - 1, j), c(i - 1, j - 1), c(i, j - 1)), d)

    # Fill row by row so the recursion never goes deep.
    for i in range(len(a)):
        for j in range(len(b)):
            c(i, j)
    return c(len(a) - 1, len(b) - 1)


def make_traj(seed: int, frames: int = 1000) -> Trajectory:
    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(scale=0.5, size=(frames, 3)), axis=0)
    quat = Rotation.from_rotvec(np.cumsum(rng.normal(scale=0.02, size=(frames, 3)), axis=0)).as_quat()
    return Trajectory(np.linspace(0.0, 10.0, frames), pos, quat)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--px", type=int, default=256, help="image side in pixels")
    ap.add_argument("--n", type=int, nargs="+", default=[256, 384], help="path resampling sizes")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)

    rng = np.random.default_rng(0)
    # Stroke-like images: smoothed noise thresholded, so masks have ink and paper.
    from scipy.ndimage import gaussian_filter

    base = gaussian_filter(rng.random((args.px, args.px)), 4.0)
    ref_im = np.clip((base - base.mean()) * 20 + 0.5, 0, 1).astype(np.float32)
    pred_im = np.clip(ref_im + rng.normal(0, 0.1, ref_im.shape), 0, 1).astype(np.float32)

    rows: list[tuple[str, str, float, str, float]] = []
    ref_times: dict[tuple[str, str], float] = {}

    def row(metric: str, size: str, fn: Callable[[], object], ref_name: str, ref_fn: Callable[[], object]) -> None:
        t = best_time(fn, args.repeat)
        if (ref_name, size) not in ref_times:  # one reference measured once per input size
            ref_times[(ref_name, size)] = best_time(ref_fn, args.repeat)
        rows.append((metric, size, t, ref_name, ref_times[(ref_name, size)]))

    img = f"{args.px}x{args.px}"
    row("psnr", img, lambda: METRICS["psnr"](pred_im, ref_im),
        "skimage peak_signal_noise_ratio",
        lambda: peak_signal_noise_ratio(ref_im, pred_im, data_range=1.0))
    row("iou", img, lambda: METRICS["iou"](pred_im, ref_im),
        "1 - scipy jaccard (flattened masks)",
        lambda: 1.0 - jaccard((pred_im >= 0.5).ravel(), (ref_im >= 0.5).ravel()))
    row("cldice", img, lambda: METRICS["cldice"](pred_im, ref_im),
        "2x skimage skeletonize (its floor)",
        lambda: (skeletonize(pred_im >= 0.5), skeletonize(ref_im >= 0.5)))
    # The extras against the tests' other-library paths: DAVIS through skimage (find_boundaries,
    # dilation by a disc) and the width profile through OpenCV's exact distance transform.
    from skimage.morphology import dilation, disk
    from skimage.segmentation import find_boundaries
    import cv2

    def davis_skimage() -> object:
        bp = find_boundaries(pred_im >= 0.5, mode="inner")
        br = find_boundaries(ref_im >= 0.5, mode="inner")
        return (bp & dilation(br, disk(2))).sum(), (br & dilation(bp, disk(2))).sum()

    def width_cv() -> object:
        w = [cv2.distanceTransform((m >= 0.5).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
             for m in (pred_im, ref_im)]
        return w, skeletonize(ref_im >= 0.5)

    row("boundary_f", img, lambda: METRICS["boundary_f"](pred_im, ref_im),
        "skimage find_boundaries + dilation(disk 2)", davis_skimage)
    row("width_profile", img, lambda: METRICS["width_profile"](pred_im, ref_im),
        "OpenCV distanceTransform x2 + skeletonize", width_cv)
    if "enc" in METRICS:
        # Enc's floor is the ViT forward pass on the two 64 x 64 downsized images.
        from callibench.metrics.enc import embed

        row("enc", img, lambda: METRICS["enc"](pred_im, ref_im),
            "ViT embed of both images (its floor)", lambda: embed(np.stack([pred_im, ref_im])))

    pred_t, ref_t = make_traj(1), make_traj(2)
    sys.setrecursionlimit(10000)
    for n in args.n:
        pp = prepare_paths(pred_t, ref_t, n=n)
        pr = pp.pred_rigid
        size = f"{n} pts"
        row("xyz_cosine", size, lambda: METRICS["xyz_cosine"](pred_t, ref_t, n=n),
            "scipy cosine (no preprocessing)",
            lambda: 1.0 - scipy_cosine_distance(pp.pred.ravel(), pp.ref.ravel()))
        row("rmse", size, lambda: METRICS["rmse"](pred_t, ref_t, n=n),
            "scipy align_vectors (no preprocessing)",
            lambda: Rotation.align_vectors(pp.ref - pp.ref.mean(0), pp.pred - pp.pred.mean(0)))
        row("frechet", size, lambda: METRICS["frechet"](pred_t, ref_t, n=n),
            "brute-force memoised recursion",
            lambda: frechet_brute(pr, pp.ref))
        row("discrete_frechet", size, lambda: discrete_frechet(pr, pp.ref),
            "brute-force memoised recursion",
            lambda: frechet_brute(pr, pp.ref))
        row("orientation_mae", size, lambda: METRICS["orientation_mae"](pred_t, ref_t, n=n),
            "scipy Rotation magnitude (no preprocessing)",
            lambda: (Rotation.from_quat(pp.pred_quat).inv() * Rotation.from_quat(pp.ref_quat)).magnitude().mean())
        row("prepare_paths+quat", size, lambda: prepare_paths(pred_t, ref_t, n=n),
            "scipy align_vectors (no preprocessing)",
            lambda: Rotation.align_vectors(pp.ref - pp.ref.mean(0), pp.pred - pp.pred.mean(0)))

    print(f"{'metric':<18} {'input':<9} {'time':>10}  {'reference':<44} {'ref time':>10} {'ratio':>8}")
    for metric, size, t, ref_name, tr in rows:
        print(f"{metric:<18} {size:<9} {t * 1e3:>8.3f}ms  {ref_name:<44} {tr * 1e3:>8.3f}ms {t / tr:>8.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
