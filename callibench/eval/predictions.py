"""The documented ``.npz`` prediction format, its content hash, and :class:`PredictionDirMethod`.

A prediction file holds (:func:`save_prediction`): ``kind`` = "6dof" with ``t`` (T,) s,
``pos`` (T, 3) mm, ``quat`` (T, 4) xyzw and optionally ``contact`` (T,) bool; or ``kind`` =
"centerline" with ``points`` (sum N_i, 2) mm, ``widths`` (sum N_i,) mm and ``offsets``
(K + 1,) int (stroke k is rows offsets[k]:offsets[k + 1]); optionally ``render`` (uint8 (H, W)
coverage x 255 under the row's protocol) and ``input`` (the method's input ink, same
encoding). The same format is the input of ``callibench evaluate --predictions DIR``.

Every row records :func:`prediction_sha256` of its file: a hash of the arrays (names,
dtypes, shapes, bytes), not of the zip container, so the same prediction gives the same
hash on every machine and a row stays checkable when its file is not committed.
"""

from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_write
from ..canvas import Canvas
from ..trajectory import Centerline, Trajectory
from .results import safe_name

__all__ = [
    "prediction_arrays",
    "arrays_sha256",
    "prediction_sha256",
    "save_prediction",
    "load_prediction",
    "load_saved_prediction",
    "PREDICTION_MAX_DURATION_S",
    "prediction_kind",
    "check_prediction_bounds",
    "PredictionDirMethod",
]

# A stored 6-DoF prediction of one character lasts at most this long, s (docs/evaluation.md).
PREDICTION_MAX_DURATION_S = 600.0


def prediction_arrays(pred: Trajectory | Centerline, rendered: np.ndarray | None = None,
                      input_image: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The arrays :func:`save_prediction` writes (see the module docstring for the format)."""
    arrays: dict[str, np.ndarray] = {}
    if isinstance(pred, Trajectory):
        arrays.update(kind=np.array("6dof"), t=pred.t, pos=pred.pos, quat=pred.quat)
        if pred.contact is not None:
            arrays["contact"] = pred.contact
    else:
        n = [len(s) for s in pred.strokes]
        arrays.update(
            kind=np.array("centerline"),
            points=np.vstack(pred.strokes) if n else np.zeros((0, 2)),
            widths=np.concatenate(pred.widths) if n else np.zeros(0),
            offsets=np.concatenate([[0], np.cumsum(n)]).astype(np.int64),
        )
    if rendered is not None:
        arrays["render"] = np.round(np.clip(rendered, 0.0, 1.0) * 255.0).astype(np.uint8)
    if input_image is not None:
        arrays["input"] = np.round(np.clip(input_image, 0.0, 1.0) * 255.0).astype(np.uint8)
    return arrays


def arrays_sha256(arrays: dict[str, np.ndarray]) -> str:
    """16 hex digits of the SHA-256 over the arrays in name order: name, dtype, shape, C-order bytes."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(f"{k}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def prediction_sha256(path: str | os.PathLike) -> str:
    """:func:`arrays_sha256` of a saved prediction file (ValueError when it is not one)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return arrays_sha256({k: z[k] for k in z.files})
    except (OSError, EOFError, ValueError) as e:
        raise ValueError(f"{path}: not a readable prediction file ({type(e).__name__}: {e})") from None


def save_prediction(path: str | os.PathLike, pred: Trajectory | Centerline, rendered: np.ndarray | None = None,
                    input_image: np.ndarray | None = None) -> str:
    """Save a prediction (and its render and input) as a compressed ``.npz``, atomically.

    Returns the content hash (:func:`arrays_sha256`) that the row records.
    """
    arrays = prediction_arrays(pred, rendered, input_image)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    with atomic_write(path, "wb") as f:
        f.write(buf.getvalue())
    return arrays_sha256(arrays)


def load_prediction(path: str | os.PathLike) -> Trajectory | Centerline:
    """Read a prediction saved by :func:`save_prediction` (ValueError when malformed)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            kind = str(z["kind"])
            for key in ("t", "pos", "quat", "points", "widths") if kind in ("6dof", "centerline") else ():
                if key in z and z[key].dtype.kind not in "fiu":
                    raise ValueError(f"array {key!r} is {z[key].dtype} data, not numbers")
            if "contact" in z and kind == "6dof" and z["contact"].dtype.kind not in "biu":
                raise ValueError(f"array 'contact' is {z['contact'].dtype} data, not booleans")
            if kind == "6dof":
                return Trajectory(z["t"], z["pos"], z["quat"], z["contact"] if "contact" in z else None)
            if kind == "centerline":
                pts, w, off = z["points"], z["widths"], z["offsets"]
                _check_offsets(path, pts, w, off)
                return Centerline([pts[a:b] for a, b in zip(off[:-1], off[1:])], [w[a:b] for a, b in zip(off[:-1], off[1:])])
    except (KeyError, OSError, EOFError) as e:
        raise ValueError(f"{path}: not a callibench prediction file ({type(e).__name__}: {e})") from None
    except Exception as e:  # zipfile / array shape errors of a damaged file
        if isinstance(e, ValueError):
            raise ValueError(f"{path}: malformed prediction: {e}") from None
        raise ValueError(f"{path}: not a callibench prediction file ({type(e).__name__}: {e})") from None
    raise ValueError(f"{path}: prediction kind {kind!r} is neither '6dof' nor 'centerline'")



def _check_offsets(path: Any, pts: np.ndarray, widths: np.ndarray, off: np.ndarray) -> None:
    """The stroke index of a centerline file: ``offsets`` (K + 1,) integers from 0, increasing,
    ending at the number of points, one width per point (else a stroke would be dropped or cut)."""
    if off.ndim != 1 or off.dtype.kind not in "iu" or len(off) < 1:
        raise ValueError(f"{path}: malformed prediction: offsets must be a 1-D integer array, got {off.dtype} {off.shape}")
    n = len(pts) if pts.ndim >= 1 else -1
    if off[0] != 0 or off[-1] != n or np.any(np.diff(off) < 1):
        raise ValueError(f"{path}: malformed prediction: offsets {off[:6].tolist()}{'...' if len(off) > 6 else ''} must "
                         f"start at 0, increase and end at the {n} points")
    if widths.shape != (n,):
        raise ValueError(f"{path}: malformed prediction: widths has shape {widths.shape}, one width per point ({n},)")


def load_saved_prediction(path: str | os.PathLike) -> tuple[Trajectory | Centerline, np.ndarray | None, np.ndarray | None]:
    """A saved prediction with its images: (prediction, render, input), the images float32
    (H, W) coverage in [0, 1] or None where the file has none. ValueError when malformed."""
    pred = load_prediction(path)
    with np.load(path, allow_pickle=False) as z:
        imgs = [z[k].astype(np.float32) / 255.0 if k in z else None for k in ("render", "input")]
    return pred, imgs[0], imgs[1]



def prediction_kind(path: str | os.PathLike) -> str:
    """The ``kind`` of a saved prediction ("6dof" or "centerline") without reading its arrays
    (ValueError when the file is not a prediction file)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            kind = str(z["kind"])
    except Exception as e:  # zip, pickle and missing-key errors of a damaged or foreign file
        raise ValueError(f"{path}: not a callibench prediction file ({type(e).__name__}: {e})") from None
    if kind not in ("6dof", "centerline"):
        raise ValueError(f"{path}: prediction kind {kind!r} is neither '6dof' nor 'centerline'")
    return kind


def check_prediction_bounds(pred: Trajectory | Centerline, path: str | os.PathLike,
                            max_duration_s: float = PREDICTION_MAX_DURATION_S) -> None:
    """ValueError when a stored 6-DoF prediction breaks a documented bound: more frames than
    :data:`~callibench.data.bounds.DEFAULT_LIMITS` ``.max_frames``, or longer than
    ``max_duration_s`` (times in ms read as s make a 3 s character last 3000 s, which /s would
    simulate at 240 Hz for minutes)."""
    from ..data.bounds import DEFAULT_LIMITS

    if not isinstance(pred, Trajectory) or len(pred) == 0:
        return
    if len(pred) > DEFAULT_LIMITS.max_frames:
        raise ValueError(f"{path}: {len(pred)} frames, more than the bound of {DEFAULT_LIMITS.max_frames}")
    dur = float(pred.t[-1] - pred.t[0])
    if dur > max_duration_s:
        raise ValueError(f"{path}: the trajectory lasts {dur:.6g} s, more than the bound of {max_duration_s:g} s "
                         f"for one character: are the times in ms instead of s?")


class PredictionDirMethod:
    """Scores predictions made elsewhere: ``DIR/<prediction stem>.npz`` in the :func:`save_prediction`
    format, the stem being the sample id where it is made of ``[A-Za-z0-9._-]``, else its
    :func:`~callibench.eval.results.safe_name` plus an 8-hex-digit hash of the id
    (:func:`~callibench.eval.results.prediction_stem`).

    The output kind of the run is that of most readable files (each file's own ``kind``, read
    at start; a tie is refused): a file of the other kind, a damaged, NaN, missing or
    out-of-bounds file (:func:`check_prediction_bounds`), or a file or symlink that resolves
    outside ``DIR`` fails that sample's row, and the run goes on.
    """

    version = "1"
    uses_reference = False

    def __init__(self, folder: str | os.PathLike, name: str | None = None, *,
                 max_duration_s: float = PREDICTION_MAX_DURATION_S) -> None:
        from collections import Counter

        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise FileNotFoundError(f"{self.folder}: no such predictions folder")
        files = sorted(self.folder.glob("*.npz"))
        if not files:
            raise FileNotFoundError(f"{self.folder}: no .npz prediction files")
        self.name = name or f"predictions:{self.folder.name}"
        self.max_duration_s = float(max_duration_s)
        kinds: Counter[str] = Counter()
        unreadable: list[str] = []
        for f in files:
            try:
                kinds[prediction_kind(f)] += 1
            except ValueError as e:
                unreadable.append(str(e))
        if not kinds:
            raise ValueError(f"{self.folder}: none of the {len(files)} .npz files is a prediction file "
                             f"({unreadable[0]})")
        (top, n_top), *rest = kinds.most_common()
        if rest and rest[0][1] == n_top:
            raise ValueError(f"{self.folder}: as many 6-DoF as centerline prediction files ({n_top} each); "
                             f"a run scores one kind: put the other kind in a folder of its own")
        self.output = top
        self.file_kinds = dict(kinds)

    def setup(self, device: str = "cpu") -> None:
        """Nothing to load."""

    def path_of(self, sample_id: str) -> Path:
        """The prediction file of ``sample_id``; ValueError when it resolves outside the folder."""
        from .results import prediction_stem

        p = self.folder / f"{prediction_stem(sample_id)}.npz"
        if p.is_symlink() or p.exists():
            real, top = p.resolve(), self.folder.resolve()
            if not real.is_relative_to(top):
                raise ValueError(f"{p}: resolves to {real}, outside the predictions folder {top}; "
                                 f"copy the file into the folder instead of linking it")
        return p

    def predict(self, image: np.ndarray, canvas: Canvas, *, sample_id: str) -> Trajectory | Centerline:
        """The stored prediction of ``sample_id`` (checked against the bounds)."""
        p = self.path_of(sample_id)
        if not p.exists():
            old = self.folder / f"{safe_name(sample_id)}.npz"
            if old != p and old.exists():
                raise FileNotFoundError(
                    f"{p}: no prediction for sample {sample_id!r}; {old.name} has the old name, which ids that "
                    f"differ only in characters outside [A-Za-z0-9._-] share: rename it to {p.name}")
            raise FileNotFoundError(f"{p}: no prediction for sample {sample_id!r}")
        pred = load_prediction(p)
        check_prediction_bounds(pred, p, self.max_duration_s)
        return pred
