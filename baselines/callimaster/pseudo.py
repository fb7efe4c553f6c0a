"""Stage IV pseudo-actions (paper Sec. III-F.4): whole-character trajectories made by g_phi.

For one font character (hanzi-writer stroke data, never a test character):

1. **Stroke images.** Each stroke's input image is made exactly as Stage III made it
   (:func:`.data.build_font_strokes`: the stroke mask with the appearance treatment minus its
   affine jitter, area-resized to g_phi's ``image_px``), in the stroke data's writing order.
2. **Strokes.** g_phi (:class:`.stroke.StrokePredictor`) predicts each stroke's control poses
   and duration; the SE(3) B-spline (:func:`.stroke.controls_to_trajectory`) samples it at
   ``rate_hz`` (120 Hz, the rate g_phi's training strokes and the contact surrogate use).
   Strokes whose image has no ink are skipped (counted in ``PseudoAction.n_skipped``).
3. **Airborne transitions** (:class:`Transitions`) are inserted: before the first stroke the
   brush descends from the clearance height above the stroke's first pose; between strokes it
   rises from the last pose of stroke k to the clearance height, travels, and descends to the
   first pose of stroke k + 1 (one arc: height eased up to the peak at 45 % of the move, eased
   down after; xy by minimum-jerk progress; orientation slerped with the same progress); after
   the last stroke it rises to the clearance height. Heights, speeds and durations are those
   the CalliTraj-synth writer plans for its Regular calligraphers
   (:mod:`callibench.data.synth.writer`, :mod:`callibench.data.synth.styles`), so a pseudo-action
   moves in the air the way the synthetic data that trained g_phi does:
   clearance 14 mm (the synth-reg01 habit; the per-log peak height of the 540 v2 train logs has
   median 13.5 mm, 5-95 % 5.8-21.2 mm), move time 0.2 s + distance / 120 mm/s + peak / 150 mm/s
   (the writer's formula, 120 mm/s being its Regular air speed), 0.25 s for the first
   descent and the last rise (the writer's).
4. **Resampling** to T = 384 points uniformly in time over the whole duration (positions
   linearly, orientations by slerp: :meth:`callibench.trajectory.Trajectory.at_times`).
5. **Labels** on the T points. ``contact`` = tip below the paper (z < 0 mm, the contact flag
   CalliTraj-synth logs carry). ``phase`` (:data:`PHASES`) follows the synth writer's phases:
   ``write`` in contact; ``air`` out of contact at or above the hover height
   ``HOVER_MM`` = 1.5 mm (where the writer's press-in starts and its lift ends); below it, a
   run of non-contact points is ``lift`` after a contact and ``press`` before one (a run
   between two contacts is split at its highest point; a run touching neither is ``air``).

The action vector per point is ``u = [x, y, z (mm), r6]`` with r6 the first two columns of
the rotation matrix (:func:`matrix_to_rot6d`, the convention of
:func:`callibench.geometry.rot6d_to_matrix`). Pseudo-actions are synthetic labels: the set's
metadata says so.

:func:`build_pseudo_set` makes N of them (with the whole-character input X = [I, S, D] at
``image_px`` of the clean font image, or of the image after the appearance treatment without
its affine jitter, and the skeleton length) resumably: chunks of characters are written atomically
under the cache folder and a finished set is one ``.npz`` reloaded on the next call.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from callibench.canvas import DEFAULT_CANVAS
from callibench.geometry import matrix_to_quat, quat_slerp, quat_to_matrix
from callibench.trajectory import Trajectory

from .data import build_font_strokes, font_character_pools, resize_area
from .stroke import StrokePredictor, controls_to_trajectory, load_predictor

__all__ = [
    "PHASES",
    "HOVER_MM",
    "PSEUDO_VERSION",
    "Transitions",
    "matrix_to_rot6d",
    "phase_labels",
    "PseudoAction",
    "pseudo_action",
    "action_to_trajectory",
    "PseudoSet",
    "build_pseudo_set",
    "pseudo_characters",
    "input_seed",
    "restyle_inputs",
    "file_hash",
]

#: Writing phases, index = label value: air (between strokes / above the paper), press
#: (descent to the first contact), write (in contact), lift (rising after contact).
PHASES: tuple[str, ...] = ("air", "press", "write", "lift")
AIR, PRESS, WRITE, LIFT = range(4)
#: Height where the synth writer's press-in starts and its lift ends, mm.
HOVER_MM = 1.5
PSEUDO_VERSION = 1
#: Characters per resumable chunk of :func:`build_pseudo_set`.
CHUNK = 50


@dataclass(frozen=True)
class Transitions:
    """Airborne moves inserted between g_phi's strokes (values: see the module docstring).

    Attributes:
        clearance_mm: peak tip height of a move between strokes, and the height the brush
            starts from and ends at, mm.
        air_speed_mm_s: horizontal speed term of the move time, mm/s.
        base_s: fixed part of the move time, s.
        climb_mm_s: the peak height adds peak / climb_mm_s to the move time, mm/s.
        start_s, end_s: durations of the first descent and the last rise, s.
        peak_at: fraction of a move at which the peak height is reached.
    """

    clearance_mm: float = 14.0
    air_speed_mm_s: float = 120.0
    base_s: float = 0.2
    climb_mm_s: float = 150.0
    start_s: float = 0.25
    end_s: float = 0.25
    peak_at: float = 0.45

    def move_s(self, dist_mm: float) -> float:
        """Duration of a move of horizontal length ``dist_mm`` between strokes, s."""
        return self.base_s + dist_mm / self.air_speed_mm_s + self.clearance_mm / self.climb_mm_s


def matrix_to_rot6d(R: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
    """Rotation matrices (..., 3, 3) -> 6-D representation (..., 6) = [first column, second column].

    The inverse (up to Gram–Schmidt) of :func:`callibench.geometry.rot6d_to_matrix`, which reads
    r6[..., :3] as the first column and r6[..., 3:] as the second. numpy in, numpy out
    (float64); torch in, torch out (same dtype/device, differentiable)."""
    if torch.is_tensor(R):
        if R.shape[-2:] != (3, 3):
            raise ValueError(f"matrix_to_rot6d: expected (..., 3, 3) matrices, got shape {tuple(R.shape)}")
        return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)
    R = np.asarray(R, np.float64)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"matrix_to_rot6d: expected (..., 3, 3) matrices, got shape {R.shape}")
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def _ease(u: np.ndarray) -> np.ndarray:
    """Cosine ease 0 -> 1 with zero slope at both ends (the synth writer's)."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(u, 0.0, 1.0))


def _minjerk(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk progress 0 -> 1 (the synth writer's)."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u * u)


def _move(p0: np.ndarray, q0: np.ndarray, p1: np.ndarray, q1: np.ndarray, n: int, peak: float | None,
          peak_at: float) -> tuple[np.ndarray, np.ndarray]:
    """Interior points (n - 1 of them) of a move from pose 0 to pose 1 in n steps: (pos (n-1, 3), quat (n-1, 4)).

    With ``peak`` the height rises (eased) to ``peak`` at ``peak_at`` of the move and falls
    (eased) to p1's height; without it the height is eased straight from p0 to p1."""
    u = np.arange(1, n) / n
    m = _minjerk(u)
    xy = p0[:2] + m[:, None] * (p1[:2] - p0[:2])
    if peak is None:
        z = p0[2] + (p1[2] - p0[2]) * _ease(u)
    else:
        z = np.where(m <= peak_at, p0[2] + (peak - p0[2]) * _ease(m / peak_at),
                     peak - (peak - p1[2]) * _ease((m - peak_at) / (1.0 - peak_at)))
    q = quat_slerp(np.broadcast_to(q0, (len(u), 4)), np.broadcast_to(q1, (len(u), 4)), m)
    return np.concatenate([xy, z[:, None]], axis=1), q


def phase_labels(z_mm: np.ndarray, contact: np.ndarray, hover_mm: float = HOVER_MM) -> np.ndarray:
    """Phase label per point (int64 indices into :data:`PHASES`), rules in the module docstring.

    Args:
        z_mm: (T,) tip height, mm. contact: (T,) bool.
        hover_mm: points out of contact at or above this height are ``air``.
    """
    z = np.asarray(z_mm, np.float64)
    c = np.asarray(contact, bool)
    T = len(z)
    ph = np.full(T, AIR, np.int64)
    ph[c] = WRITE
    low = (~c) & (z < hover_mm)
    i = 0
    while i < T:
        if not low[i]:
            i += 1
            continue
        j = i
        while j < T and low[j]:
            j += 1
        after_contact = i > 0 and c[i - 1]
        before_contact = j < T and c[j]
        if after_contact and before_contact:
            k = i + int(np.argmax(z[i:j]))
            ph[i : k + 1] = LIFT
            ph[k + 1 : j] = PRESS
        elif after_contact:
            ph[i:j] = LIFT
        elif before_contact:
            ph[i:j] = PRESS
        i = j
    return ph


@dataclass
class PseudoAction:
    """One whole-character pseudo-action (synthetic label).

    Attributes:
        u: (T, 9) float32 [x, y, z mm, r6].
        contact: (T,) float32 in {0, 1}.
        phase: (T,) int64 indices into :data:`PHASES`.
        duration_s: total duration, s (the T points span it uniformly).
        char: the character.
        source: where it came from ("g_phi:<hash> font:<char>").
        n_strokes: strokes predicted; n_skipped: strokes left out (no ink in the stroke image).
    """

    u: np.ndarray
    contact: np.ndarray
    phase: np.ndarray
    duration_s: float
    char: str
    source: str
    n_strokes: int = 0
    n_skipped: int = 0


def action_to_trajectory(u: np.ndarray, duration_s: float) -> Trajectory:
    """u (T, 9) [x, y, z mm, r6] over ``duration_s`` -> a Trajectory (contact = z < 0)."""
    from callibench.geometry import rot6d_to_matrix

    u = np.asarray(u, np.float64)
    q = matrix_to_quat(rot6d_to_matrix(u[:, 3:9]))
    return Trajectory(np.linspace(0.0, float(duration_s), len(u)), u[:, :3], q, u[:, 2] < 0.0)


def _concatenate(strokes: Sequence[Trajectory], rate_hz: float, tr: Transitions) -> Trajectory:
    """Strokes at ``rate_hz`` with the airborne moves of :class:`Transitions` between them, on one time grid."""
    dt = 1.0 / rate_hz
    pos: list[np.ndarray] = []
    quat: list[np.ndarray] = []
    first = strokes[0]
    p_top = np.r_[first.pos[0, :2], tr.clearance_mm]
    n = max(2, int(round(tr.start_s * rate_hz)))
    pos.append(p_top[None])
    quat.append(first.quat[:1])
    mp, mq = _move(p_top, first.quat[0], first.pos[0], first.quat[0], n, None, tr.peak_at)
    pos.append(mp)
    quat.append(mq)
    for k, s in enumerate(strokes):
        pos.append(s.pos)
        quat.append(s.quat)
        if k + 1 < len(strokes):
            nxt = strokes[k + 1]
            dist = float(np.linalg.norm(nxt.pos[0, :2] - s.pos[-1, :2]))
            n = max(2, int(round(tr.move_s(dist) * rate_hz)))
            peak = max(tr.clearance_mm, float(s.pos[-1, 2]), float(nxt.pos[0, 2]))
            mp, mq = _move(s.pos[-1], s.quat[-1], nxt.pos[0], nxt.quat[0], n, peak, tr.peak_at)
            pos.append(mp)
            quat.append(mq)
    last = strokes[-1]
    p_end = np.r_[last.pos[-1, :2], max(tr.clearance_mm, float(last.pos[-1, 2]))]
    n = max(2, int(round(tr.end_s * rate_hz)))
    mp, mq = _move(last.pos[-1], last.quat[-1], p_end, last.quat[-1], n, None, tr.peak_at)
    pos += [mp, p_end[None]]
    quat += [mq, last.quat[-1:]]
    P = np.concatenate(pos)
    Q = np.concatenate(quat)
    return Trajectory(np.arange(len(P)) * dt, P, Q)


def _g_phi_hash(g_phi: StrokePredictor) -> str:
    """A hash of g_phi's parameters (16 hex), so the source of a pseudo-action is recorded."""
    h = hashlib.sha256()
    for k, v in sorted(g_phi.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


@torch.no_grad()
def _from_stroke_images(char: str, images: np.ndarray, g_phi: StrokePredictor, *, T: int, rate_hz: float,
                        transitions: Transitions, source: str, n_skipped: int) -> PseudoAction:
    """Pseudo-action from the stroke images (S, px, px) uint8 in writing order."""
    if len(images) == 0:
        raise ValueError(f"font character {char!r}: no stroke has ink, so there is no pseudo-action to make")
    g_phi.eval()
    x = torch.from_numpy(images.astype(np.float32) / 255.0)
    controls, dur = g_phi.decode(g_phi(x))
    strokes = [controls_to_trajectory(controls[k], float(dur[k]), rate_hz) for k in range(len(images))]
    full = _concatenate(strokes, rate_hz, transitions)
    res = full.resample_time(n=T)
    R = quat_to_matrix(res.quat)
    u = np.concatenate([res.pos, matrix_to_rot6d(R)], axis=1).astype(np.float32)
    contact = res.pos[:, 2] < 0.0
    return PseudoAction(u=u, contact=contact.astype(np.float32), phase=phase_labels(res.pos[:, 2], contact),
                        duration_s=float(full.duration), char=char, source=source,
                        n_strokes=len(images), n_skipped=n_skipped)


def pseudo_action(char_record: Any, g_phi: StrokePredictor, *, T: int = 384, rate_hz: float = 120.0, seed: int = 0,
                  transitions: Transitions = Transitions(), data: str | Path | None = None) -> PseudoAction:
    """The Stage IV pseudo-action of one font character (steps in the module docstring).

    Args:
        char_record: the character (str) or a :class:`callibench.data.fontdata.strokes.FontCharacter`
            (only its ``char`` is used: the stroke images are remade as Stage III made them).
        g_phi: the trained stroke predictor (e.g. ``load_predictor("weights/stage3-small")[0]``).
        T: points of the resampled trajectory. rate_hz: rate the strokes are sampled at, Hz.
        seed: appearance seed of the stroke images (as in Stage III's ``build_font_strokes``).
        transitions: the airborne moves.

    Raises:
        ValueError: a test character (from ``build_font_strokes``), or no stroke with ink.
    """
    char = char_record if isinstance(char_record, str) else char_record.char
    fs = build_font_strokes([char], image_px=g_phi.config.image_px, seed=seed, data=data, pool_name="pseudo")
    n_all = len(fs) + sum(fs.skipped.values())
    return _from_stroke_images(char, fs.images, g_phi, T=T, rate_hz=rate_hz, transitions=transitions,
                               source=f"g_phi:{_g_phi_hash(g_phi)} font:{char}", n_skipped=n_all - len(fs))


def file_hash(path: str | Path) -> str:
    """sha256 of a file's bytes, 16 hex."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def pseudo_characters(n_chars: int, seed: int = 0, data: str | Path | None = None) -> list[str]:
    """The first ``n_chars`` characters of Stage III's seeded non-test pool order, after the
    40 characters Stage III holds out (so g_phi's held-out characters stay unseen here too).
    Every script test character is excluded (:func:`.data.font_character_pools`)."""
    train, _held = font_character_pools(n_chars, 40, seed=seed, data=data)
    return train


@dataclass
class PseudoSet:
    """N pseudo-actions with their whole-character inputs (synthetic labels).

    Attributes:
        x: (N, 3, P, P) float16 X = [I, S, D] of the character image (union of the stroke
            masks, the clean font render) area-resized to P = ``image_px``.
        u: (N, T, 9) float32; contact: (N, T) float32; phase: (N, T) int64; duration: (N,) s.
        skeleton_len_mm: (N,) length of the skeleton of the character image, mm
            (:func:`.priors.skeleton_length_mm` on the 256 px render).
        median_len_mm: (N,) total length of the stroke data's medians, mm (for comparison).
        n_strokes: (N,) strokes per character (the stroke data's).
        chars: the N characters.
        meta: dict with ``synthetic`` (True), ``g_phi`` {path, hash}, ``chars_hash``, ``T``,
            ``rate_hz``, ``image_px``, ``seed``, ``transitions``, ``version``, ``skipped``.
    """

    x: np.ndarray
    u: np.ndarray
    contact: np.ndarray
    phase: np.ndarray
    duration: np.ndarray
    skeleton_len_mm: np.ndarray
    chars: list[str]
    median_len_mm: np.ndarray = field(default_factory=lambda: np.zeros(0))
    n_strokes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.chars)

    def save(self, path: str | Path) -> Path:
        """Write one ``.npz`` atomically (temporary file in the same folder, then rename)."""
        from callibench.atomic import atomic_write

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(path, "wb") as f:
            np.savez_compressed(f, x=self.x.astype(np.float16), u=self.u.astype(np.float32),
                                contact=self.contact.astype(np.float32), phase=self.phase.astype(np.int8),
                                duration=self.duration.astype(np.float64), skeleton_len_mm=self.skeleton_len_mm.astype(np.float64),
                                median_len_mm=self.median_len_mm.astype(np.float64), n_strokes=self.n_strokes.astype(np.int64),
                                chars=np.array(json.dumps(self.chars, ensure_ascii=False)),
                                meta=np.array(json.dumps(self.meta, ensure_ascii=False, sort_keys=True)))
        return path

    @classmethod
    def load(cls, path: str | Path) -> "PseudoSet":
        """Read a file written by :meth:`save`; raises ValueError naming the file on a bad one."""
        path = Path(path)
        try:
            z = np.load(path, allow_pickle=False)
            out = cls(x=z["x"], u=z["u"], contact=z["contact"], phase=z["phase"].astype(np.int64), duration=z["duration"],
                      skeleton_len_mm=z["skeleton_len_mm"], chars=json.loads(str(z["chars"])),
                      median_len_mm=z["median_len_mm"], n_strokes=z["n_strokes"], meta=json.loads(str(z["meta"])))
        except (OSError, KeyError, ValueError) as e:
            raise ValueError(f"{path}: not a readable PseudoSet file ({e}); delete it and rebuild with build_pseudo_set") from e
        n = len(out.chars)
        for name in ("x", "u", "contact", "phase", "duration", "skeleton_len_mm"):
            if len(getattr(out, name)) != n:
                raise ValueError(f"{path}: field {name!r} has {len(getattr(out, name))} rows, 'chars' has {n}; rebuild it")
        if not out.meta.get("synthetic"):
            raise ValueError(f"{path}: metadata lacks synthetic=True; pseudo-actions are synthetic labels")
        return out

    @classmethod
    def concat(cls, parts: Sequence["PseudoSet"], meta: dict[str, Any]) -> "PseudoSet":
        cat = lambda name: np.concatenate([getattr(p, name) for p in parts])  # noqa: E731
        return cls(x=cat("x"), u=cat("u"), contact=cat("contact"), phase=cat("phase"), duration=cat("duration"),
                   skeleton_len_mm=cat("skeleton_len_mm"), chars=[c for p in parts for c in p.chars],
                   median_len_mm=cat("median_len_mm"), n_strokes=cat("n_strokes"), meta=meta)


def _char_inputs(char: str, image_px: int, data: str | Path | None) -> tuple[np.ndarray, float, float, int]:
    """X (3, P, P), skeleton length mm, median length mm, stroke count of a font character."""
    from callibench.data.fontdata import load_character
    from callibench.data.fontdata.features import image_features
    from callibench.trajectory import arc_length

    from .priors import skeleton_length_mm

    fc = load_character(char, DEFAULT_CANVAS, data)
    ink = np.clip(fc.ink, 0.0, 1.0).astype(np.float32)
    x = image_features(resize_area(ink, image_px))
    med = float(sum(arc_length(np.asarray(s))[-1] for s, _ in fc.centerline))
    return x, skeleton_length_mm(ink, DEFAULT_CANVAS.size_mm), med, len(fc.masks)


def _build_chunk(chars: Sequence[str], g_phi: StrokePredictor, gh: str, *, image_px: int, T: int, rate_hz: float,
                 seed: int, transitions: Transitions, data: str | Path | None, skipped: dict[str, int]) -> PseudoSet:
    fs = build_font_strokes(list(chars), image_px=g_phi.config.image_px, seed=seed, data=data, pool_name="pseudo")
    by_char: dict[str, list[int]] = {}
    for i, key in enumerate(fs.keys):
        by_char.setdefault(key.rsplit("/", 1)[0], []).append(i)
    rows: dict[str, list[Any]] = {k: [] for k in ("x", "u", "contact", "phase", "duration", "skel", "med", "ns", "chars")}
    for ch in chars:
        idx = by_char.get(ch, [])
        try:
            x, skel, med, ns = _char_inputs(ch, image_px, data)
            pa = _from_stroke_images(ch, fs.images[idx], g_phi, T=T, rate_hz=rate_hz, transitions=transitions,
                                     source=f"g_phi:{gh} font:{ch}", n_skipped=0)
        except (KeyError, ValueError) as e:
            skipped[type(e).__name__] = skipped.get(type(e).__name__, 0) + 1
            continue
        if not (np.all(np.isfinite(pa.u)) and np.isfinite(pa.duration_s)):
            skipped["non_finite"] = skipped.get("non_finite", 0) + 1
            continue
        for k, v in (("x", x.astype(np.float16)), ("u", pa.u), ("contact", pa.contact), ("phase", pa.phase),
                     ("duration", pa.duration_s), ("skel", skel), ("med", med), ("ns", ns), ("chars", ch)):
            rows[k].append(v)
    for reason, n in fs.skipped.items():
        skipped[f"stroke_{reason}"] = skipped.get(f"stroke_{reason}", 0) + n
    P = image_px
    st = lambda k, shape, dt: np.stack(rows[k]).astype(dt) if rows[k] else np.zeros(shape, dt)  # noqa: E731
    return PseudoSet(x=st("x", (0, 3, P, P), np.float16), u=st("u", (0, T, 9), np.float32),
                     contact=st("contact", (0, T), np.float32), phase=st("phase", (0, T), np.int64),
                     duration=np.asarray(rows["duration"], np.float64), skeleton_len_mm=np.asarray(rows["skel"], np.float64),
                     chars=rows["chars"], median_len_mm=np.asarray(rows["med"], np.float64),
                     n_strokes=np.asarray(rows["ns"], np.int64), meta={"synthetic": True})


def input_seed(char: str, seed: int = 0) -> int:
    """Appearance seed of a pseudo-set character's input image: CRC-32 of "callimaster-pseudo-x:<char>"
    plus ``seed`` (depends on the character alone, not on the set it is in)."""
    import zlib

    return (zlib.crc32(f"callimaster-pseudo-x:{char}".encode("utf-8")) + int(seed)) % 2**32


def restyle_inputs(ps: PseudoSet, *, seed: int = 0, data: str | Path | None = None, progress: bool = False) -> PseudoSet:
    """The same pseudo-actions with inputs X made from the character image after the appearance
    treatment minus its affine jitter (as Stage III's stroke inputs: the jitter would move the
    ink off the labels), seed :func:`input_seed`. Labels, skeleton lengths and characters are unchanged."""
    from callibench.data.fontdata import apply_appearance, load_character
    from callibench.data.fontdata.features import image_features

    from .data import no_jitter_appearance

    cfg = no_jitter_appearance()
    P = ps.x.shape[-1]
    xs = []
    it = ps.chars
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="restyle inputs", unit="char")
    for ch in it:
        ink = np.clip(load_character(ch, DEFAULT_CANVAS, data).ink, 0.0, 1.0).astype(np.float32)
        treated = apply_appearance(ink, seed=input_seed(ch, seed), config=cfg)
        xs.append(image_features(np.clip(resize_area(treated, P), 0.0, 1.0)).astype(np.float16))
    meta = dict(ps.meta, inputs="appearance treatment without affine jitter (seed: input_seed)", inputs_seed=seed)
    return PseudoSet(x=np.stack(xs) if xs else ps.x[:0], u=ps.u, contact=ps.contact, phase=ps.phase, duration=ps.duration,
                     skeleton_len_mm=ps.skeleton_len_mm, chars=list(ps.chars), median_len_mm=ps.median_len_mm,
                     n_strokes=ps.n_strokes, meta=meta)


def build_pseudo_set(n_chars: int, *, image_px: int, g_phi_dir: str | Path, seed: int = 0, cache: str | Path,
                     progress: bool = True, T: int = 384, rate_hz: float = 120.0,
                     transitions: Transitions = Transitions(), data: str | Path | None = None,
                     appearance: bool = False) -> PseudoSet:
    """Pseudo-actions of ``n_chars`` non-test font characters (:func:`pseudo_characters`), cached.

    The set is written to ``<cache>/pseudo-<key>.npz`` (key = hash of the g_phi weights, the
    character list and every setting) and returned from there on the next call. While it is
    being built, every ``CHUNK`` characters are written to ``<cache>/pseudo-<key>.parts/`` (atomic),
    so a killed build resumes where it stopped. Inputs X are of the clean font image
    (``meta["inputs"] == "clean"``); with ``appearance=True`` they are of the image after the
    appearance treatment without affine jitter (:func:`restyle_inputs`), cached beside it as
    ``pseudo-<key>-appearance.npz`` (the labels are the clean set's).
    """
    if appearance:
        base = build_pseudo_set(n_chars, image_px=image_px, g_phi_dir=g_phi_dir, seed=seed, cache=cache, progress=progress,
                                T=T, rate_hz=rate_hz, transitions=transitions, data=data)
        f = Path(cache) / f"pseudo-{base.meta['key']}-appearance.npz"
        if f.is_file():
            return PseudoSet.load(f)
        out = restyle_inputs(base, seed=seed, data=data, progress=progress)
        out.save(f)
        return out
    from callibench.data.fontdata import test_characters

    g_phi_dir = Path(g_phi_dir)
    g_phi, gcfg = load_predictor(g_phi_dir)
    weights = g_phi_dir / "model.safetensors"
    gh = file_hash(weights)
    chars = pseudo_characters(n_chars, seed=seed, data=data)
    leak = sorted(set(chars) & test_characters(data))
    if leak:  # font_character_pools already excludes them; checked again at the point of use
        raise ValueError(f"pseudo-action characters include test characters {leak[:5]}")
    chars_hash = hashlib.sha256("".join(chars).encode()).hexdigest()[:16]
    settings = {"version": PSEUDO_VERSION, "g_phi_hash": gh, "chars_hash": chars_hash, "T": T, "rate_hz": rate_hz,
                "image_px": image_px, "seed": seed, "transitions": asdict(transitions), "chunk": CHUNK}
    key = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:12]
    cache = Path(cache)
    final = cache / f"pseudo-{key}.npz"
    if final.is_file():
        out = PseudoSet.load(final)
        out.meta.setdefault("key", key)
        out.meta.setdefault("inputs", "clean")
        return out
    parts_dir = cache / f"pseudo-{key}.parts"
    parts_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    parts: list[PseudoSet] = []
    skipped: dict[str, int] = {}
    chunks = [chars[i : i + CHUNK] for i in range(0, len(chars), CHUNK)]
    it = enumerate(chunks)
    if progress:
        from tqdm import tqdm

        it = tqdm(list(it), desc="pseudo-actions", unit=f"{CHUNK} chars")
    for ci, chunk in it:
        pf = parts_dir / f"{ci:05d}.npz"
        if pf.is_file():
            p = PseudoSet.load(pf)
            for k, v in p.meta.get("skipped", {}).items():
                skipped[k] = skipped.get(k, 0) + v
        else:
            local: dict[str, int] = {}
            p = _build_chunk(chunk, g_phi, gh, image_px=image_px, T=T, rate_hz=rate_hz, seed=seed,
                             transitions=transitions, data=data, skipped=local)
            p.meta = {"synthetic": True, "skipped": local}
            p.save(pf)
            for k, v in local.items():
                skipped[k] = skipped.get(k, 0) + v
        parts.append(p)
    meta = dict(settings, synthetic=True, key=key, inputs="clean",
                label="synthetic pseudo-actions from g_phi (Stage IV), not recorded actions",
                g_phi={"path": str(g_phi_dir), "hash": gh, "stage": gcfg.get("stage"), "data": gcfg.get("data", {}).get("dataset")},
                n_requested=n_chars, skipped=skipped, chars_source="hanzi-writer-data strokes, non-test characters",
                phases=list(PHASES), build_s=round(time.time() - t0, 1))
    out = PseudoSet.concat(parts, meta)
    out.save(final)
    return out
