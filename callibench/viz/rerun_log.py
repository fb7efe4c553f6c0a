"""Rerun recordings (.rrd) of a sample: the tip path, brush poses, the ink, and optionally
what a robot arm executed. Written straight to a file; no viewer is needed.

Everything is logged in the paper frame in millimetres (``world`` has right-handed z-up
view coordinates), on the timeline ``time`` (trajectory seconds):

* ``world/target/path``: the tip path as LineStrips3D, one segment per frame pair,
  coloured from blue (start) to yellow (end) by progress; static.
* ``world/target/brush_axis``: Arrows3D of the brush axis (tip -> bristle root, +z of the
  brush frame, ``axis_mm`` long) at every ``arrow_every``-th frame; static.
* ``world/target/brush``: the brush frame as a Transform3D per frame (with a short axis arrow).
* ``world/executed/...``: the same for an executed trajectory (orange path), when given.
* ``world/arm``: the arm as a LineStrips3D polyline per frame, when joint skeletons are given.
* ``world/prediction/...``: a saved prediction beside the reference: a 6-DoF prediction as
  a green path with its brush frames, a Centerline as green LineStrips3D on the paper
  (z = 0) and as LineStrips2D over the ink (``ink/prediction``).
* ``ink``: the reference ink image (dark ink on light paper), static; ``prediction_ink``:
  the prediction's stored render beside it, static.
* ``world/footprint/<name>`` and ``ink/footprint/<name>``: the simulator's contact
  footprint of each frame (LineStrips3D on the paper plane, LineStrips2D in pixels over
  the ink), cleared on frames without contact.
* ``world/particles/<name>``: the simulator's bristle particles (Points3D, mm) of a few
  chosen frames (:class:`ParticleFrames`), particles within the contact tolerance of the
  paper in red, the others grey; each stays shown until the next chosen frame.
* ``ink/accumulated/<name>``: the ink as it accumulates (:class:`InkSteps`): the deposit of
  every footprint up to a frame, as an Image (dark ink on light paper) at chosen frames; the
  last equals the simulator's final ink.

Open the file with ``rerun FILE.rrd``; check it with ``rerun rrd verify FILE.rrd``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..canvas import DEFAULT_CANVAS, Canvas
from ..geometry import quat_to_matrix
from ..trajectory import Centerline, Trajectory

__all__ = [
    "record_trajectory",
    "progress_colors",
    "Footprints",
    "FOOTPRINT_COLORS",
    "ParticleFrames",
    "InkSteps",
    "particle_frames",
    "ink_steps",
    "evenly",
    "CONTACT_PARTICLE_COLOR",
    "FREE_PARTICLE_COLOR",
]

PREDICTION_COLOR = np.array([40, 170, 80], np.uint8)
EXECUTED_COLOR = np.array([240, 120, 30], np.uint8)
FOOTPRINT_COLORS: dict[str, tuple[int, int, int]] = {"target": (200, 40, 40), "executed": (240, 120, 30),
                                                      "prediction": (40, 170, 80)}


@dataclass(frozen=True)
class Footprints:
    """The simulator's contact footprints of one simulated trajectory.

    Attributes:
        name: entity name under ``world/footprint/`` and ``ink/footprint/`` ("target", ...).
        t: (T,) frame times, s (the simulated, resampled trajectory's).
        contours: (T, M, 2) footprint contours in the paper frame, mm; NaN rows off contact
            (``callibench.sim.SimResult.contours``).
    """

    name: str
    t: np.ndarray
    contours: np.ndarray


CONTACT_PARTICLE_COLOR = np.array([220, 40, 40], np.uint8)
FREE_PARTICLE_COLOR = np.array([90, 90, 100], np.uint8)


@dataclass(frozen=True)
class ParticleFrames:
    """Bristle particles of a few simulator frames.

    Attributes:
        name: entity name under ``world/particles/`` ("target", ...).
        frames: (F,) indices of the chosen frames in the simulated trajectory.
        t: (F,) their times, s.
        points: (F, N, 3) float32 particle positions in the paper frame, mm (N = bristles x
            particles per bristle, root to tip per bristle).
        contact: (F, N) bool, particles with z <= the brush's contact tolerance (mm).
    """

    name: str
    frames: np.ndarray
    t: np.ndarray
    points: np.ndarray
    contact: np.ndarray


@dataclass(frozen=True)
class InkSteps:
    """The ink of one simulated trajectory as it accumulates.

    Attributes:
        name: entity name under ``ink/accumulated/`` ("target", ...).
        frames: (S,) frame indices after whose footprint each image was taken.
        t: (S,) their times, s.
        images: (S, H, W) float32 ink coverage in [0, 1] (1 = ink) on the canvas.
    """

    name: str
    frames: np.ndarray
    t: np.ndarray
    images: np.ndarray


def evenly(candidates: np.ndarray, n: int) -> np.ndarray:
    """``n`` entries of the sorted index array ``candidates`` spread evenly from its first to
    its last (all of them when it has at most ``n``); (<= n,) int64, unique, increasing."""
    c = np.asarray(candidates, dtype=np.int64)
    if n <= 0 or len(c) == 0:
        return np.zeros(0, np.int64)
    if len(c) <= n:
        return c.copy()
    return np.unique(c[np.round(np.linspace(0, len(c) - 1, n)).astype(np.int64)])


def particle_frames(name: str, t: np.ndarray, particles: np.ndarray, in_contact: np.ndarray, n_frames: int,
                    contact_eps_mm: float) -> ParticleFrames:
    """Pick ``n_frames`` frames evenly over the contact frames (over all frames when the brush
    never touches) of a simulation recorded with ``record_particles=True``.

    Args:
        t: (T,) frame times, s.
        particles: (T, N_h, N_p, 3) particle positions, mm (``SimResult.particles``).
        in_contact: (T,) bool, frames with a footprint (``SimResult.in_contact``).
        n_frames: how many frames to keep (>= 1).
        contact_eps_mm: contact tolerance (``BrushParams.contact_eps_mm``), mm.

    Raises ValueError for mismatched shapes or n_frames < 1.
    """
    P = np.asarray(particles)
    t = np.asarray(t, dtype=np.float64)
    on = np.asarray(in_contact, dtype=bool)
    if P.ndim != 4 or P.shape[-1] != 3 or t.shape != (len(P),) or on.shape != (len(P),):
        raise ValueError(f"particles must be (T, N_h, N_p, 3) with t and in_contact (T,); got {P.shape}, {t.shape}, {on.shape}")
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    cand = np.flatnonzero(on) if on.any() else np.arange(len(P))
    idx = evenly(cand, n_frames)
    pts = P[idx].reshape(len(idx), -1, 3).astype(np.float32)
    return ParticleFrames(name, idx, t[idx].copy(), pts, pts[..., 2] <= contact_eps_mm)


def ink_steps(name: str, t: np.ndarray, contours: np.ndarray, canvas: Canvas, n_steps: int,
              supersample: int = 4) -> InkSteps:
    """Accumulate the footprints ``contours`` (T, M, 2) mm (NaN rows off contact,
    ``SimResult.contours``) on ``canvas`` frame by frame, as the simulator deposits its ink
    (:class:`callibench.sim.InkAccumulator`, eq. 5), and keep the image after ``n_steps``
    frames spread evenly over the contact frames (the last one included; its image equals
    ``SimResult.ink`` for the same supersampling). A trajectory that never touches gives one
    blank image at its last frame. ``t`` (T,) s.
    """
    from ..sim.ink import InkAccumulator, frame_exposure

    c = np.asarray(contours, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if c.ndim != 3 or c.shape[-1] != 2 or t.shape != (len(c),):
        raise ValueError(f"contours must be (T, M, 2) with t (T,); got {c.shape} and {t.shape}")
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    has = np.all(np.isfinite(c), axis=(1, 2))
    keep = evenly(np.flatnonzero(has), n_steps) if has.any() else np.array([len(c) - 1])
    acc = InkAccumulator(canvas, supersample)
    exposure = frame_exposure(t)
    images, j = [], 0
    for k in range(int(keep[-1]) + 1):
        if has[k]:
            acc.add(c[k], exposure=float(exposure[k]))
        if k == keep[j]:
            images.append(acc.image())
            j += 1
    return InkSteps(name, keep, t[keep].copy(), np.stack(images))


def progress_colors(n: int) -> np.ndarray:
    """(n, 3) uint8 RGB from blue (start) to yellow (end)."""
    s = np.linspace(0.0, 1.0, max(n, 1))[:, None]
    start, end = np.array([40, 70, 200]), np.array([250, 210, 40])
    return np.round(start + s * (end - start)).astype(np.uint8)


def _log_path(rec: object, base: str, traj: Trajectory, color: np.ndarray | None, axis_mm: float, arrow_every: int) -> None:
    import rerun as rr

    p = traj.pos
    if len(p) >= 2:
        segs = np.stack([p[:-1], p[1:]], axis=1)
        cols = progress_colors(len(segs)) if color is None else np.tile(color, (len(segs), 1))
        rec.log(f"{base}/path", rr.LineStrips3D(segs, colors=cols, radii=0.2), static=True)
    R = quat_to_matrix(traj.quat)
    idx = np.arange(0, len(traj), max(1, arrow_every))
    rec.log(
        f"{base}/brush_axis",
        rr.Arrows3D(origins=p[idx], vectors=R[idx, :, 2] * axis_mm, radii=0.15,
                    colors=progress_colors(len(idx)) if color is None else np.tile(color, (len(idx), 1))),
        static=True,
    )
    rec.log(f"{base}/brush/axis", rr.Arrows3D(origins=[[0.0, 0.0, 0.0]], vectors=[[0.0, 0.0, axis_mm]], radii=0.4), static=True)
    for i in range(len(traj)):
        rec.set_time("time", duration=float(traj.t[i]))
        rec.log(f"{base}/brush", rr.Transform3D(translation=p[i], quaternion=rr.Quaternion(xyzw=traj.quat[i])))


def _log_footprints(rec: object, fp: Footprints, canvas: Canvas, every: int) -> None:
    """Per frame: the closed footprint contour on the paper (3D, z = 0) and over the ink (px)."""
    import rerun as rr

    c = np.asarray(fp.contours, dtype=np.float64)
    t = np.asarray(fp.t, dtype=np.float64)
    if c.ndim != 3 or c.shape[-1] != 2 or t.shape != (len(c),):
        raise ValueError(f"footprint {fp.name!r}: contours must be (T, M, 2) with t (T,); got {c.shape} and {t.shape}")
    color = [FOOTPRINT_COLORS.get(fp.name, (200, 40, 40))]
    was_on = False
    for k in range(0, len(c), every):
        ring = c[k][np.all(np.isfinite(c[k]), axis=1)]
        on = len(ring) >= 2
        if not on and not was_on:
            continue  # nothing to draw and nothing to clear
        rec.set_time("time", duration=float(t[k]))
        if on:
            ring = np.vstack([ring, ring[:1]])
            rec.log(f"world/footprint/{fp.name}", rr.LineStrips3D([np.column_stack([ring, np.zeros(len(ring))])],
                                                                 radii=0.08, colors=color))
            rec.log(f"ink/footprint/{fp.name}", rr.LineStrips2D([canvas.mm_to_px(ring)], radii=0.4, colors=color))
        else:
            rec.log(f"world/footprint/{fp.name}", rr.Clear(recursive=False))
            rec.log(f"ink/footprint/{fp.name}", rr.Clear(recursive=False))
        was_on = on


def _ink_u8(im: np.ndarray) -> np.ndarray:
    """Coverage (H, W) in [0, 1] (1 = ink) -> uint8 grey image, dark ink on light paper."""
    return np.round((1.0 - np.clip(np.asarray(im, np.float32), 0, 1)) * 255).astype(np.uint8)


def _log_particles(rec: object, pf: ParticleFrames) -> None:
    import rerun as rr

    pts, on = np.asarray(pf.points, np.float32), np.asarray(pf.contact, bool)
    if pts.ndim != 3 or pts.shape[-1] != 3 or on.shape != pts.shape[:2] or np.shape(pf.t) != (len(pts),):
        raise ValueError(f"particles {pf.name!r}: points must be (F, N, 3) with contact (F, N) and t (F,); "
                         f"got {pts.shape}, {on.shape}, {np.shape(pf.t)}")
    for k in range(len(pts)):
        rec.set_time("time", duration=float(pf.t[k]))
        cols = np.where(on[k][:, None], CONTACT_PARTICLE_COLOR, FREE_PARTICLE_COLOR).astype(np.uint8)
        rec.log(f"world/particles/{pf.name}", rr.Points3D(pts[k], colors=cols, radii=0.04))


def _log_ink_steps(rec: object, ink: InkSteps) -> None:
    import rerun as rr

    ims = np.asarray(ink.images, np.float32)
    if ims.ndim != 3 or np.shape(ink.t) != (len(ims),):
        raise ValueError(f"ink steps {ink.name!r}: images must be (S, H, W) with t (S,); got {ims.shape} and {np.shape(ink.t)}")
    for k in range(len(ims)):
        rec.set_time("time", duration=float(ink.t[k]))
        rec.log(f"ink/accumulated/{ink.name}", rr.Image(_ink_u8(ims[k])))


def record_trajectory(
    path: str | os.PathLike,
    trajectory: Trajectory,
    *,
    executed: Trajectory | None = None,
    image: np.ndarray | None = None,
    arm_t: np.ndarray | None = None,
    arm_points_mm: np.ndarray | None = None,
    prediction: Trajectory | Centerline | None = None,
    prediction_image: np.ndarray | None = None,
    footprints: list[Footprints] | None = None,
    particles: list[ParticleFrames] | None = None,
    ink_accumulation: list[InkSteps] | None = None,
    canvas: Canvas = DEFAULT_CANVAS,
    footprint_every: int = 1,
    axis_mm: float = 25.0,
    arrow_every: int = 10,
    name: str = "callibench",
) -> Path:
    """Write a rerun recording of ``trajectory`` (paper frame, mm) to ``path`` (.rrd).

    Args:
        trajectory: the target / recorded trajectory.
        executed: optionally the trajectory a robot executed (drawn in orange).
        image: optional (H, W) ink coverage in [0, 1] (1 = ink), logged as ``ink``.
        arm_t, arm_points_mm: optional (K,) times in s and (K, J, 3) arm skeleton points in mm
            (e.g. :meth:`callibench.robot.scene.Scene.skeleton_mm`), one polyline per time.
        prediction: optionally a saved prediction (:func:`callibench.eval.predictions.load_prediction`)
            drawn beside the reference in green.
        prediction_image: optional (H, W) coverage of the prediction's render, logged as ``prediction_ink``.
        footprints: optional simulator footprints per frame (:class:`Footprints`).
        particles: optional bristle particles of chosen frames (:class:`ParticleFrames`, :func:`particle_frames`).
        ink_accumulation: optional accumulating ink images (:class:`InkSteps`, :func:`ink_steps`).
        canvas: the Canvas of ``image``, used to draw mm geometry over it in pixels.
        footprint_every: log every this many footprint frames.
        axis_mm: length of the brush-axis arrows, mm (default: the bristle length).
        arrow_every: draw a static brush-axis arrow every this many frames.
        name: the recording's application id.

    Returns the path written. Raises ValueError for mismatched arm, footprint, particle or
    ink-step arrays, or an image that is not 2D.
    """
    import rerun as rr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(name, recording_id=f"{name}-{path.stem}")
    rec.save(path)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    _log_path(rec, "world/target", trajectory, None, axis_mm, arrow_every)
    if executed is not None:
        _log_path(rec, "world/executed", executed, EXECUTED_COLOR, axis_mm, arrow_every)
    for entity, im in (("ink", image), ("prediction_ink", prediction_image)):
        if im is not None:
            im = np.asarray(im, dtype=np.float32)
            if im.ndim != 2:
                raise ValueError(f"{entity} image must be (H, W) coverage, got shape {im.shape}")
            rec.log(entity, rr.Image(_ink_u8(im)), static=True)
    if isinstance(prediction, Trajectory):
        _log_path(rec, "world/prediction", prediction, PREDICTION_COLOR, axis_mm, arrow_every)
    elif isinstance(prediction, Centerline):
        strokes = [np.asarray(s, float) for s in prediction.strokes if len(s)]
        rec.log("world/prediction/centerline",
                rr.LineStrips3D([np.column_stack([s, np.zeros(len(s))]) for s in strokes], radii=0.3,
                                colors=[PREDICTION_COLOR]), static=True)
        rec.log("ink/prediction", rr.LineStrips2D([canvas.mm_to_px(s) for s in strokes], radii=0.5,
                                                  colors=[PREDICTION_COLOR]), static=True)
    for fp in footprints or []:
        _log_footprints(rec, fp, canvas, max(1, footprint_every))
    for pf in particles or []:
        _log_particles(rec, pf)
    for ink in ink_accumulation or []:
        _log_ink_steps(rec, ink)
    if arm_points_mm is not None:
        pts = np.asarray(arm_points_mm, dtype=np.float64)
        at = np.asarray(arm_t, dtype=np.float64) if arm_t is not None else None
        if pts.ndim != 3 or pts.shape[-1] != 3 or at is None or at.shape != (len(pts),):
            raise ValueError(f"arm_points_mm must be (K, J, 3) with arm_t (K,); got {pts.shape} and {None if at is None else at.shape}")
        for k in range(len(pts)):
            rec.set_time("time", duration=float(at[k]))
            rec.log("world/arm", rr.LineStrips3D([pts[k]], radii=3.0, colors=[[120, 170, 205]]))
    rec.flush()
    rec.disconnect()
    return path
