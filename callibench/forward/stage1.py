"""Stage I (paper Sec. III-F.1): drive the particle simulator with the train-split
trajectories, cache the contact states, train the neural contact surrogate S_psi.

Teacher data. Every train-split trajectory is resampled to the surrogate's fixed rate and,
besides itself, ``n_aug`` seeded variants of it are simulated: a rotation about the
vertical through the cell centre (|angle| <= 30 deg, poses rotated with it), an xy shift
(<= 8 mm), a press-depth scale in [0.6, 1.4] (only z < 0 is scaled), an extra tilt of the
handle (<= 10 deg about a random horizontal axis) and a time scale in [0.7, 1.4] (writing
speed). The targets stay the simulator's own output for the trajectory it was given; the
variants only widen the input distribution when the dataset is as small as the demo root.

Variant k of a sample draws its ranges from a generator seeded by (seed, sample id, k), so a
sample's variants do not depend on the rest of the split.

Cache. Each simulated sequence (resampled poses and contact states) is one ``.npz`` under
``<cache>/sequences/`` (default cache ``<root>/cache/surrogate/``), named by the sample id,
the variant and a key over the log's bytes (sha256), the simulator version
(:func:`simulator_version`: a hash of the ``callibench.sim`` source files, so any change to
the simulator's code invalidates old teacher states), the brush parameters, the rate, the
variant index and the seed. A rerun, a grown dataset (e.g. a CalliTraj-synth build still
writing logs) or another root with the same logs simulates only the missing sequences. The
checkpoint records the split's data hash (sha256 of its sample ids and log bytes) and the
simulator version.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from ..canvas import DEFAULT_CANVAS, Canvas
from ..contact import STATE_DIM
from ..trajectory import Trajectory
from ..hashing import files_hash
from ..training import LoopConfig, fit
from .surrogate import CONFIGS, ContactSurrogate, Normalization, SurrogateConfig, save_checkpoint, surrogate_loss

__all__ = [
    "TeacherData",
    "data_hash",
    "augment_trajectory",
    "split_trajectories",
    "build_teacher_data",
    "train_surrogate",
    "TrainSettings",
    "simulator_version",
    "data_description",
]

CACHE_VERSION = 3


def simulator_version() -> str:
    """16-hex-digit sha256 over the ``callibench/sim/*.py`` source files (relative names and bytes,
    sorted), prefixed by ``callibench.sim.SIM_VERSION`` where the simulator defines one.

    The declared version says when outputs changed; the source hash on top makes any code
    change a new key, so teacher states cached or distilled under another simulator code
    never match it.
    """
    import callibench.sim as sim

    folder = Path(sim.__file__).resolve().parent
    declared = getattr(sim, "SIM_VERSION", None)
    return (f"{declared}+" if declared is not None else "") + files_hash(folder.glob("*.py"), folder)


def data_hash(root: str | Path, split: str) -> str:
    """sha256 (hex) over the sorted sample ids of ``split`` and the bytes of their logs."""
    from ..data.dataset import CalliTrajDataset

    ds = CalliTrajDataset(root, split)
    h = hashlib.sha256(f"split={split}\n".encode())
    for sid, rel in sorted(zip(ds.index["sample_id"], ds.index["path"])):
        h.update(f"{sid}\n".encode())
        h.update(hashlib.sha256((Path(root) / rel).read_bytes()).digest())
    return h.hexdigest()


def data_description(root: str | Path) -> dict[str, Any]:
    """What a dataset root is, without its path: dataset label, generator (name and version),
    seed and sample counts per split, from ``synth.json`` (CalliTraj-synth roots) and the index.

    Returns a JSON-ready dict, e.g. ``{"dataset": "CalliTraj-synth", "generator":
    "callibench.synth 1.0", "seed": 0, "n_logs": 180, "splits": {"train": 97, ...}}``.
    """
    from ..data.dataset import load_index, load_splits

    root = Path(root)
    desc: dict[str, Any] = {}
    manifest = root / "synth.json"
    if manifest.is_file():
        m = json.loads(manifest.read_text(encoding="utf-8"))
        desc.update({k: m[k] for k in ("dataset", "generator", "seed", "rate_hz") if k in m})
    index = load_index(root)
    gens = sorted(set(index["generator"].astype(str)))
    desc.setdefault("dataset", "callibench-demo" if gens and all(g.startswith("callibench.demo") for g in gens) else "CalliTraj")
    desc.setdefault("generator", ", ".join(gens))
    desc["n_logs"] = int(len(index))
    desc["splits"] = {k: len(v) for k, v in sorted(load_splits(root)["splits"].items())}
    return desc


def split_trajectories(root: str | Path, split: str) -> list[tuple[str, Trajectory]]:
    """(sample_id, trajectory) of every sample of ``split`` of a dataset root."""
    from ..data.dataset import CalliTrajDataset

    return [(s.meta.sample_id, s.trajectory) for s in CalliTrajDataset(root, split)]


def augment_trajectory(traj: Trajectory, rng: np.random.Generator, canvas: Canvas = DEFAULT_CANVAS) -> Trajectory:
    """One random variant of ``traj`` (see module docstring for the ranges)."""
    c = np.array([canvas.size_mm / 2, canvas.size_mm / 2, 0.0])
    yaw = Rotation.from_euler("z", rng.uniform(-30.0, 30.0), degrees=True)
    axis_ang = rng.uniform(0.0, 2 * np.pi)
    tilt = Rotation.from_rotvec(np.radians(rng.uniform(0.0, 10.0)) * np.array([np.cos(axis_ang), np.sin(axis_ang), 0.0]))
    pos = yaw.apply(traj.pos - c) + c
    pos[:, :2] += rng.uniform(-8.0, 8.0, size=2)
    depth = rng.uniform(0.6, 1.4)
    pos[:, 2] = np.where(pos[:, 2] < 0, pos[:, 2] * depth, pos[:, 2])
    quat = (tilt * yaw * Rotation.from_quat(traj.quat)).as_quat()
    t = (traj.t - traj.t[0]) * rng.uniform(0.7, 1.4)
    return Trajectory(t, pos, quat)


@dataclass
class TeacherData:
    """Padded teacher sequences.

    Attributes:
        pos: (N, T, 3) float32 mm; quat: (N, T, 4) float32; states: (N, T, 68) float32 packed
        contact states; lengths: (N,) int frames; source: (N,) sample id of each sequence;
        meta: dict (data hash, simulator version, brush params, rate, n_aug, seed, cache hits,
        simulation time).
        Frames past a sequence's length repeat its last pose and are masked out.
    """

    pos: np.ndarray
    quat: np.ndarray
    states: np.ndarray
    lengths: np.ndarray
    source: np.ndarray
    meta: dict[str, Any]

    @property
    def mask(self) -> np.ndarray:
        """(N, T) bool, real frames."""
        return np.arange(self.pos.shape[1])[None, :] < self.lengths[:, None]


def _pad(arrs: Sequence[np.ndarray], T: int) -> np.ndarray:
    return np.stack([np.concatenate([a, np.repeat(a[-1:], T - len(a), axis=0)]) if len(a) < T else a for a in arrs])


def _sequence_key(log_digest: str, sample_id: str, variant: int, sim_v: str, brush: dict[str, Any], rate_hz: float,
                  seed: int) -> str:
    """16-hex-digit cache key of one teacher sequence (see the module docstring)."""
    src = json.dumps({"v": CACHE_VERSION, "log": log_digest, "sample": sample_id, "variant": variant, "sim": sim_v,
                      "brush": brush, "rate": rate_hz, "seed": seed}, sort_keys=True)
    return hashlib.sha256(src.encode()).hexdigest()[:16]


def _variant_rng(seed: int, sample_id: str, variant: int) -> np.random.Generator:
    """The augmentation generator of one (sample, variant): independent of the split's other samples."""
    sid = int.from_bytes(hashlib.sha256(sample_id.encode()).digest()[:8], "little")
    return np.random.default_rng([seed, sid, variant])


def build_teacher_data(
    root: str | Path,
    split: str = "train",
    *,
    params: Any = None,
    rate_hz: float = 120.0,
    n_aug: int = 12,
    seed: int = 0,
    sim_batch: int = 8,
    cache_dir: str | Path | None = None,
    log: Callable[[str], None] = print,
) -> TeacherData:
    """Simulate (or load from the cache) the teacher contact states of a split.

    Args:
        root: dataset root. split: which split drives the simulator.
        params: ``callibench.sim.BrushParams`` (None = the default brush).
        rate_hz: resampling rate, Hz (the surrogate's rate).
        n_aug: augmented variants per trajectory besides the original.
        seed: seed of the augmentation and of the simulator's root sampling.
        sim_batch: trajectories per ``simulate_batch`` call.
        cache_dir: where the per-sequence npz files go; default ``<root>/cache/surrogate``.
            Sequences are cached one file each as soon as they are simulated, so an
            interrupted run, a grown dataset or another root holding the same logs
            simulates only what is missing.
    """
    from ..data.dataset import CalliTrajDataset
    from ..sim import BrushParams, simulate_batch

    params = params or BrushParams()
    brush = params.to_dict()
    dh = data_hash(root, split)
    sim_v = simulator_version()
    cache = Path(cache_dir) if cache_dir is not None else Path(root) / "cache" / "surrogate"
    folder = cache / "sequences"
    ds = CalliTrajDataset(root, split)
    items: list[tuple[str, int, Path]] = []
    trajs: dict[Path, Trajectory] = {}
    for s in ds:
        sid = s.meta.sample_id
        rel = ds.index.loc[ds.index["sample_id"] == sid, "path"].iloc[0]
        digest = hashlib.sha256((Path(root) / rel).read_bytes()).hexdigest()
        for k in range(n_aug + 1):
            f = folder / f"{sid}-v{k}-{_sequence_key(digest, sid, k, sim_v, brush, rate_hz, seed)}.npz"
            items.append((sid, k, f))
            if not f.is_file():
                tr = s.trajectory if k == 0 else augment_trajectory(s.trajectory, _variant_rng(seed, sid, k))
                trajs[f] = tr.resample_time(rate_hz)
    if not items:
        raise ValueError(f"{root}: split {split!r} has no samples to drive the simulator with")
    n_hit = len(items) - len(trajs)
    log(f"teacher {split}: {len(items)} sequences, {n_hit} from the cache {folder}, {len(trajs)} to simulate")
    t0 = time.perf_counter()
    todo = list(trajs)
    if todo:
        folder.mkdir(parents=True, exist_ok=True)
    for i in range(0, len(todo), sim_batch):
        chunk = todo[i : i + sim_batch]
        for f, r in zip(chunk, simulate_batch([trajs[f] for f in chunk], params, DEFAULT_CANVAS, seed, ink=False)):
            tr = trajs[f]
            tmp = f.with_name(f.stem + ".tmp.npz")
            np.savez_compressed(tmp, pos=tr.pos.astype(np.float32), quat=tr.quat.astype(np.float32),
                                states=r.contact.to_array().astype(np.float32))
            tmp.replace(f)
        log(f"simulated {min(i + sim_batch, len(todo))}/{len(todo)} trajectories ({time.perf_counter() - t0:.1f} s)")
    sim_s = time.perf_counter() - t0
    pos, quat, states = [], [], []
    for _, _, f in items:
        with np.load(f, allow_pickle=False) as z:
            pos.append(z["pos"])
            quat.append(z["quat"])
            states.append(z["states"])
    T = max(len(p) for p in pos)
    meta = {
        "data_hash": dh, "simulator_version": sim_v, "split": split, "brush": brush, "rate_hz": rate_hz,
        "n_aug": n_aug, "seed": seed, "n_sequences": len(items), "n_cached": n_hit, "simulation_s": sim_s,
        "cache_version": CACHE_VERSION,
    }
    data = TeacherData(_pad(pos, T), _pad(quat, T), _pad(states, T), np.array([len(p) for p in pos]),
                       np.array([sid for sid, _, _ in items]), meta)
    # Padded state frames repeat the last frame; they are masked, but zero them for clarity.
    data.states[~data.mask] = 0.0
    log(f"teacher {split}: {len(items)} sequences, {T} frames max, {sim_s:.1f} s simulation")
    return data


@dataclass(frozen=True)
class TrainSettings:
    """Optimiser settings of Stage I.

    Attributes:
        epochs: passes over the teacher sequences. batch_size: sequences per step (global, over DDP ranks).
        lr: AdamW peak learning rate (cosine decay to 5% over all steps, 20-step warm-up).
        weight_decay: AdamW weight decay. seed: initialisation and shuffling seed.
        grad_clip: gradient norm clip.
        device: "cpu" or "cuda". checkpoint_every: steps between resumable checkpoints.
        max_steps: stop after this many steps (None = all epochs); a later run on the same folder resumes.
    """

    epochs: int = 150
    batch_size: int = 8
    lr: float = 3e-3
    weight_decay: float = 1e-4
    seed: int = 0
    grad_clip: float = 1.0
    device: str = "cpu"
    checkpoint_every: int = 200
    max_steps: int | None = None

    def loop_config(self, progress: bool = True) -> LoopConfig:
        """The :class:`callibench.training.LoopConfig` of these settings (Stage I's schedule is the loop's default)."""
        return LoopConfig(epochs=self.epochs, batch_size=self.batch_size, lr=self.lr, weight_decay=self.weight_decay,
                          grad_clip=self.grad_clip, seed=self.seed, checkpoint_every=self.checkpoint_every,
                          max_steps=self.max_steps, device=self.device, progress=progress)


class _TeacherBatches:
    """Teacher sequences as :class:`callibench.training.IndexedData`: a batch is (pos, quat, states, mask),
    cropped to its longest sequence (padding beyond it is all masked)."""

    def __init__(self, data: TeacherData) -> None:
        self.lengths = data.lengths
        self.pos, self.quat = torch.from_numpy(data.pos), torch.from_numpy(data.quat)
        self.states, self.mask = torch.from_numpy(data.states), torch.from_numpy(data.mask)

    def __len__(self) -> int:
        return len(self.pos)

    def batch(self, indices: np.ndarray, epoch: int) -> tuple[torch.Tensor, ...]:
        idx = torch.from_numpy(np.asarray(indices, dtype=np.int64))
        Tb = int(self.lengths[idx.numpy()].max())
        return self.pos[idx, :Tb], self.quat[idx, :Tb], self.states[idx, :Tb], self.mask[idx, :Tb]


def _teacher_loss(model: torch.nn.Module, batch: tuple[torch.Tensor, ...]) -> dict[str, torch.Tensor]:
    pos, quat, states, mask = batch
    return surrogate_loss(model(pos, quat), states, mask)


def _evaluate(model: ContactSurrogate, data: TeacherData, batch: int = 16) -> dict[str, float]:
    """Mean eq. (4) terms and contact accuracy over all sequences of ``data``."""
    model.eval()
    sums: dict[str, float] = {}
    n = 0
    correct = total = 0
    mask = data.mask
    with torch.no_grad():
        for i in range(0, len(data.pos), batch):
            sl = slice(i, i + batch)
            out = model(torch.from_numpy(data.pos[sl]), torch.from_numpy(data.quat[sl]))
            tgt = torch.from_numpy(data.states[sl])
            m = torch.from_numpy(mask[sl])
            parts = surrogate_loss(out, tgt, m)
            w = len(data.pos[sl])
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + float(v) * w
            n += w
            pred = out["c"] > 0.5
            correct += int(((pred == (tgt[..., 0] > 0.5)) & m).sum())
            total += int(m.sum())
    res = {k: v / n for k, v in sums.items()}
    res["contact_acc"] = correct / max(total, 1)
    return res


def train_surrogate(
    data: TeacherData,
    config: SurrogateConfig = CONFIGS["small"],
    settings: TrainSettings = TrainSettings(),
    *,
    val: TeacherData | None = None,
    init: ContactSurrogate | None = None,
    log: Callable[[str], None] = print,
    out: str | Path | None = None,
    resume: bool = True,
    command: str = "",
    progress: bool = False,
) -> tuple[ContactSurrogate, list[dict[str, float]]]:
    """Train S_psi on teacher sequences with eq. (4) through :func:`callibench.training.fit`.
    Returns (model in eval mode, per-epoch log rows).

    ``init``: continue from this model (its config and normalisation are kept; ``config`` is
    ignored), e.g. a second, lower-learning-rate schedule after a first run.
    ``out``: folder of the loop's resumable checkpoint (``last.safetensors``); a run killed and started
    again with the same arguments continues from it. None = a temporary folder (not resumable).
    """
    torch.manual_seed(settings.seed)
    mask = data.mask
    if init is not None:
        model = init
        for p in model.parameters():
            p.requires_grad_(True)
    else:
        norm = Normalization.fit(data.pos.astype(np.float64), mask)
        model = ContactSurrogate(config, norm)
    run_info = {"stage": "I", "model": model.config.to_dict(), "normalization": model.norm.to_dict(),
                "teacher": {k: data.meta.get(k) for k in ("simulator_version", "rate_hz", "n_aug", "seed", "cache_version")}}
    evaluate = (lambda m: _evaluate(m, val)) if val is not None else None
    with tempfile.TemporaryDirectory() as tmp:
        res = fit(model, _teacher_loss, _TeacherBatches(data), settings.loop_config(progress), out if out is not None else tmp,
                  run_info=run_info, data_hash=str(data.meta.get("data_hash", "")), command=command, eval_fn=evaluate,
                  eval_every=10, resume=resume and out is not None, log=log, log_every=10)
    res.model.eval()
    return res.model, res.rows


def save_trained(
    out: str | Path, model: ContactSurrogate, data: TeacherData, settings: TrainSettings, rows: list[dict[str, float]],
    extra: dict[str, Any] | None = None,
) -> Path:
    """Save the checkpoint with data hash, brush parameters, teacher meta and training summary."""
    info = {
        "data_hash": data.meta["data_hash"],
        "simulator_version": data.meta["simulator_version"],
        "brush": data.meta["brush"],
        "teacher": {k: v for k, v in data.meta.items() if k not in ("brush",)},
        "train": {**settings.__dict__, "final": rows[-1] if rows else {}},
        **(extra or {}),
    }
    return save_checkpoint(out, model, info)
