"""A tiny built-in synthetic dataset so that the CLI runs on a fresh machine with nothing fetched.

Five simple characters (一 二 三 十 人) written by three synthetic writers who differ in
tilt, twist, press depth and speed. Each stroke: descend from the air, press in, travel
along the stroke at a steady speed, lift; between strokes an airborne arc. The scan is
drawn by stamping discs whose diameter follows the press depth (a centerline ink model,
not the particle brush). Everything is labelled ``synthetic`` and ``generator=callibench.demo``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from ..canvas import DEFAULT_CANVAS, Canvas
from ..trajectory import Trajectory, resample_polyline
from .dataset import write_dataset_tables
from .mcap_io import Sample, SampleMeta, write_sample

__all__ = ["DEMO_CHARACTERS", "DEMO_WRITERS", "demo_sample", "write_demo_root"]

GENERATOR = "callibench.demo 1"

# Strokes in writing order, polylines in mm on the default 80 mm cell (y up).
DEMO_CHARACTERS: dict[str, list[list[tuple[float, float]]]] = {
    "一": [[(12, 40), (68, 40)]],
    "二": [[(20, 54), (60, 54)], [(10, 28), (70, 28)]],
    "三": [[(20, 60), (60, 60)], [(24, 41), (56, 41)], [(10, 20), (70, 20)]],
    "十": [[(10, 44), (70, 44)], [(40, 72), (40, 8)]],
    "人": [[(42, 70), (38, 46), (14, 12)], [(40, 44), (68, 12)]],
}

# Writer habits: tilt (deg, about x then y), twist about the handle (deg),
# press depth (mm), writing speed (mm/s), lift height between strokes (mm).
DEMO_WRITERS: dict[str, dict[str, float]] = {
    "demo-a": {"tilt_x": 8.0, "tilt_y": -10.0, "twist": 15.0, "depth": 2.0, "speed": 60.0, "lift": 15.0},
    "demo-b": {"tilt_x": -5.0, "tilt_y": -18.0, "twist": -20.0, "depth": 2.8, "speed": 45.0, "lift": 20.0},
    "demo-c": {"tilt_x": 12.0, "tilt_y": 4.0, "twist": 5.0, "depth": 1.5, "speed": 80.0, "lift": 12.0},
}

RATE_HZ = 120.0
PRESS_S = 0.15  # press-in and lift durations, s


def _stroke_xyz(poly: np.ndarray, depth: float, speed: float) -> np.ndarray:
    """Press in at the start, travel, lift at the end: (N, 3) mm at RATE_HZ."""
    length = float(np.sum(np.linalg.norm(np.diff(poly, axis=0), axis=-1)))
    n_move = max(2, int(round(length / speed * RATE_HZ)))
    (xy,) = resample_polyline(poly, n_move)
    n_press = int(round(PRESS_S * RATE_HZ))
    ramp = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, n_press))
    down = np.column_stack([np.repeat(xy[:1], n_press, 0), 1.0 - (1.0 + depth) * ramp])
    # Depth eases off towards the end of the stroke, as a brush thins at the exit.
    z = -depth * (1.0 - 0.4 * np.linspace(0, 1, n_move) ** 2)
    move = np.column_stack([xy, z])
    up = np.column_stack([np.repeat(xy[-1:], n_press, 0), z[-1] + (1.0 - z[-1]) * ramp])
    return np.vstack([down, move[1:], up[1:]])


def _air_xyz(a: np.ndarray, b: np.ndarray, lift: float) -> np.ndarray:
    """Airborne arc from a to b (3D, mm), peaking ``lift`` mm above the paper."""
    dist = float(np.linalg.norm(b[:2] - a[:2]))
    n = max(6, int(round((dist / 100.0 + 0.2) * RATE_HZ)))
    s = np.linspace(0.0, 1.0, n)[1:-1]
    xy = a[:2] + (b[:2] - a[:2]) * s[:, None]
    z = a[2] + (b[2] - a[2]) * s + lift * np.sin(np.pi * s)
    return np.column_stack([xy, z])


def demo_sample(character: str, writer: str, canvas: Canvas = DEFAULT_CANVAS) -> Sample:
    """The demo log of ``character`` written by ``writer`` (see DEMO_CHARACTERS, DEMO_WRITERS)."""
    style = DEMO_WRITERS[writer]
    parts: list[np.ndarray] = []
    for k, stroke in enumerate(DEMO_CHARACTERS[character]):
        xyz = _stroke_xyz(np.asarray(stroke, float), style["depth"], style["speed"])
        if parts:
            parts.append(_air_xyz(parts[-1][-1], xyz[0], style["lift"]))
        parts.append(xyz)
    pos = np.vstack(parts)
    t = np.arange(len(pos)) / RATE_HZ
    rot = Rotation.from_euler("xyz", [style["tilt_x"], style["tilt_y"], style["twist"]], degrees=True)
    quat = np.repeat(rot.as_quat()[None], len(pos), axis=0)
    contact = pos[:, 2] < 0.0
    traj = Trajectory(t, pos, quat, contact)
    meta = SampleMeta(
        sample_id=f"{writer}-{ord(character):05x}",
        character=character,
        script="regular",
        calligrapher=writer,
        synthetic=True,
        brush={"model": "disc stamp, diameter = 0.6 mm + 1.6 x press depth"},
        canvas=canvas,
        n_segments=len(DEMO_CHARACTERS[character]),
        generator=GENERATOR,
    )
    return Sample(trajectory=traj, meta=meta, image=_stamp_ink(traj, canvas))


def _stamp_ink(traj: Trajectory, canvas: Canvas, supersample: int = 4) -> np.ndarray:
    """Disc stamps at every contact frame on a supersampled grid, box-filtered down."""
    big = np.zeros((canvas.px * supersample,) * 2, np.uint8)
    uv = canvas.mm_to_px(traj.pos[:, :2]) * supersample
    for (u, v), z in zip(uv, traj.pos[:, 2]):
        if z < 0:
            r = (0.3 + 0.8 * -z) / canvas.mm_per_px * supersample
            cv2.circle(big, (int(round(u - 0.5)), int(round(v - 0.5))), max(1, int(round(r))), 255, -1)
    small = big.reshape(canvas.px, supersample, canvas.px, supersample).mean(axis=(1, 3))
    return (small / 255.0).astype(np.float32)


def write_demo_root(root: str | Path, canvas: Canvas = DEFAULT_CANVAS) -> Path:
    """Write the demo logs under ``root/logs`` and build index.csv and splits.json."""
    root = Path(root)
    for writer in DEMO_WRITERS:
        for ch in DEMO_CHARACTERS:
            s = demo_sample(ch, writer, canvas)
            write_sample(root / "logs" / writer / f"{s.meta.sample_id}.mcap", s)
    write_dataset_tables(root, seed=0, collected_max=5, collected_frac=0.34)
    return root
