"""The one training loop: every learner (Stage I's surrogate, CalliMaster's g_phi, ...) calls :func:`fit`
with a model, a loss and an indexed data source; nothing about a particular method lives here.

What it does:

* **Seeded.** Epoch e visits the samples in the order of the e-th ``permutation`` drawn from
  ``numpy.random.default_rng(seed)``; global batches are consecutive slices of it (the last one of
  an epoch may be short unless ``drop_last``). The learning rate warms up linearly and decays by a
  cosine toward ``lr_floor`` x ``lr`` over all steps (AdamW, gradient-norm clip).
* **Resumable.** Every ``checkpoint_every`` steps and at the end, rank 0 writes
  ``OUT/last.safetensors`` (model ``model.*``, optimiser ``optim.*``, torch RNG state) atomically, with
  the run's JSON config in the file's metadata and a readable copy in ``OUT/last.json``. A run started
  again on the same OUT continues from it (same parameters as an uninterrupted run: the epoch
  permutations are replayed, the optimiser and RNG state restored). A checkpoint whose recorded
  config (loop settings, the learner's ``run_info``, data hash, callibench version, parameter names
  and shapes) differs from the current one is refused with :class:`CheckpointMismatch`, which names
  every differing field.
* **Progress.** A tqdm bar on rank 0 with the running loss and the rate in samples per second; one
  JSON row per epoch (means of the loss terms, lr, elapsed time, optional evaluation) in the result
  and in ``OUT/train_log.jsonl``.
* **Devices.** ``device`` "cpu" or "cuda" (``cuda`` means ``cuda:LOCAL_RANK`` under torchrun).
* **Distributed data parallel.** Under ``torchrun`` (``WORLD_SIZE`` > 1 in the environment) the
  process group is started with gloo on CPU or NCCL on CUDA and the model wrapped in
  ``DistributedDataParallel``. Every rank draws the same global batch and takes its contiguous share
  (``numpy.array_split``), so the global batch is the same on 1 or N processes; each rank's loss is
  scaled by ``world x n_rank / n_global`` so that DDP's gradient average equals the gradient of the
  global batch's mean loss *when the loss is a mean over samples* (a mean over frames of unequal
  lengths is weighted per rank instead: close, not identical).

The learner's data source implements :class:`IndexedData`: ``len(data)`` samples and
``data.batch(indices, epoch)`` -> a batch (tensors, or tuples / dicts of them; moved to the device
here). Randomness inside ``batch`` must come from ``indices`` and ``epoch`` so that a resumed run
sees the same batches.

    model = MyNet()
    result = fit(model, my_loss, MyData(...), LoopConfig(epochs=20, batch_size=16), "runs/my",
                 run_info={"model": model_config}, data_hash=h, command="callibench train my ...")
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol

import numpy as np
import torch
from torch import nn

from .atomic import atomic_write_bytes, atomic_write_text

__all__ = [
    "LoopConfig",
    "IndexedData",
    "TensorData",
    "FitResult",
    "CheckpointMismatch",
    "fit",
    "dist_env",
    "code_version",
    "lr_factor",
    "load_training_checkpoint",
    "line_logger",
    "add_runner_arguments",
    "parse_runner_args",
]

CHECKPOINT_FORMAT = "callibench-train 1"
# Loop settings that may change between a run and its resumption without changing its results.
_RESUME_FREE = ("max_steps", "device", "progress", "checkpoint_every")


class CheckpointMismatch(ValueError):
    """A training checkpoint was written under another config than the one running now."""

    def __init__(self, path: Path, diffs: list[str]) -> None:
        self.path, self.diffs = path, diffs
        super().__init__(
            f"{path}: the checkpoint was written under another config; differing fields: " + "; ".join(diffs)
            + ". Continue with the same settings and code, or start over in another --out folder (or remove the checkpoint)."
        )


@dataclass(frozen=True)
class LoopConfig:
    """Settings of the loop (the learner's own settings go in ``run_info``).

    Attributes:
        epochs: passes over the data.
        batch_size: samples per optimiser step, global (split over DDP ranks).
        lr: AdamW peak learning rate. weight_decay: AdamW weight decay.
        grad_clip: gradient-norm clip (None = no clip).
        warmup_steps: linear warm-up steps; None = min(20, total // 10 + 1).
        lr_floor: the cosine decays toward ``lr_floor`` x ``lr`` (see :func:`lr_factor`).
        seed: seed of the epoch permutations and of the torch RNG (rank r uses seed + r).
        drop_last: drop each epoch's last, short batch.
        checkpoint_every: steps between checkpoints (and one at the end).
        max_steps: stop after this many steps in total (the schedule still spans all epochs),
            e.g. to split a run into sessions; None = run every epoch.
        device: "cpu" or "cuda".
        progress: show the tqdm bar (rank 0).
    """

    epochs: int = 1
    batch_size: int = 8
    lr: float = 1e-3
    weight_decay: float = 0.0
    grad_clip: float | None = 1.0
    warmup_steps: int | None = None
    lr_floor: float = 0.05
    seed: int = 0
    drop_last: bool = False
    checkpoint_every: int = 100
    max_steps: int | None = None
    device: str = "cpu"
    progress: bool = True

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError(f"LoopConfig: epochs and batch_size must be >= 1, got {self.epochs} and {self.batch_size}")
        if not self.lr > 0:
            raise ValueError(f"LoopConfig.lr must be > 0, got {self.lr}")
        if self.device not in ("cpu", "cuda"):
            raise ValueError(f"LoopConfig.device must be 'cpu' or 'cuda', got {self.device!r}")
        if self.checkpoint_every < 1:
            raise ValueError(f"LoopConfig.checkpoint_every must be >= 1 step, got {self.checkpoint_every}")


class IndexedData(Protocol):
    """A data source: ``len(data)`` samples; ``batch(indices, epoch)`` builds the batch of those samples."""

    def __len__(self) -> int: ...

    def batch(self, indices: np.ndarray, epoch: int) -> Any: ...


class TensorData:
    """:class:`IndexedData` over tensors sharing their first axis: a batch is the tuple of their rows."""

    def __init__(self, *tensors: torch.Tensor) -> None:
        if not tensors or any(len(t) != len(tensors[0]) for t in tensors):
            raise ValueError("TensorData needs one or more tensors with the same first dimension")
        self.tensors = tensors

    def __len__(self) -> int:
        return len(self.tensors[0])

    def batch(self, indices: np.ndarray, epoch: int) -> tuple[torch.Tensor, ...]:
        idx = torch.from_numpy(np.asarray(indices, dtype=np.int64))
        return tuple(t[idx] for t in self.tensors)


@dataclass
class FitResult:
    """What :func:`fit` returns: the trained model (unwrapped, eval mode), the per-epoch rows, the
    number of steps done, whether every epoch ran, and the step it resumed from (0 = fresh)."""

    model: nn.Module
    rows: list[dict[str, Any]]
    step: int
    finished: bool
    resumed_from: int = 0
    config: dict[str, Any] = field(default_factory=dict)


def line_logger(path: str | os.PathLike | None) -> Callable[[str], None]:
    """A training script's log: each message printed with a ``[HH:MM:SS]`` stamp and, when
    ``path`` is given, appended to that file too (flushed per line, so a killed run keeps it)."""

    def log(msg: str) -> None:
        line = f"[{time.strftime('%H:%M:%S')}] {msg}"
        print(line, flush=True)
        if path:
            with open(path, "a", encoding="utf-8") as f:
                f.write(line + "\n")

    return log


def add_runner_arguments(ap: argparse.ArgumentParser, *, run_dir_help: str = "folder of the resumable training state (not committed)",
                         max_steps_help: str = "stop after this many steps (resumable)") -> None:
    """Add the flags every training CLI built on :func:`fit` shares to ``ap``: ``--run-dir`` (required),
    ``--device cpu|cuda``, ``--seed``, ``--max-steps``, ``--log``, ``--threads`` (torch CPU threads,
    default 1: the fastest on a shared 2-core machine) and ``--quiet``. Read them back with
    :func:`parse_runner_args`."""
    ap.add_argument("--run-dir", required=True, help=run_dir_help)
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-steps", type=int, default=None, help=max_steps_help)
    ap.add_argument("--log", default=None, help="also append messages to this file")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (1 is fastest on a shared 2-core machine)")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")


def parse_runner_args(ap: argparse.ArgumentParser, argv: list[str] | None = None) -> argparse.Namespace:
    """Parse ``argv`` (None = ``sys.argv[1:]``) with ``ap``, set torch's CPU threads from ``--threads``,
    and record the command line as ``args.command`` (``ap.prog`` followed by the shell-quoted
    arguments), which the checkpoints' configs store."""
    args = ap.parse_args(argv)
    torch.set_num_threads(max(1, args.threads))
    args.command = ap.prog + " " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    return args


def dist_env() -> tuple[int, int, int]:
    """(rank, local_rank, world_size) from the variables torchrun sets; (0, 0, 1) without them."""
    return int(os.environ.get("RANK", 0)), int(os.environ.get("LOCAL_RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def code_version() -> dict[str, str]:
    """callibench's version and, from a git checkout, its commit (``+dirty`` with local changes)."""
    from . import __version__

    out = {"callibench": __version__}
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "-C", str(here), "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True,
                             timeout=5)
        if rev.returncode == 0:
            dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--", "."], capture_output=True,
                                   text=True, timeout=5)
            out["git"] = rev.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.TimeoutExpired):
        pass
    return out


def lr_factor(step: int, total_steps: int, warmup_steps: int | None = None, floor: float = 0.05) -> float:
    """Multiplier of the peak learning rate at (0-based) ``step``: linear warm-up over ``warmup_steps``
    (None = min(20, total // 10 + 1)), then a cosine from 1 toward ``floor``, reached one step past the
    last (Stage I's schedule, kept so that its weights did not change)."""
    warm = min(20, total_steps // 10 + 1) if warmup_steps is None else max(1, warmup_steps)
    if step < warm:
        return (step + 1) / warm
    p = (step - warm) / max(1, total_steps - warm)
    return floor + (1.0 - floor) * 0.5 * (1 + math.cos(math.pi * p))


def _to_device(x: Any, device: torch.device) -> Any:
    if isinstance(x, torch.Tensor):
        return x.to(device, non_blocking=True)
    if isinstance(x, Mapping):
        return {k: _to_device(v, device) for k, v in x.items()}
    if isinstance(x, (tuple, list)):
        return type(x)(_to_device(v, device) for v in x)
    return x


def _steps_per_epoch(n: int, batch: int, drop_last: bool) -> int:
    return n // batch if drop_last else math.ceil(n / batch)


def _run_config(config: LoopConfig, run_info: Mapping[str, Any], data_hash: str, model: nn.Module) -> dict[str, Any]:
    """The fields a checkpoint must match to be resumed (see :func:`_diff`)."""
    loop = {k: v for k, v in asdict(config).items() if k not in _RESUME_FREE}
    params = {k: list(v.shape) for k, v in model.state_dict().items()}
    return {"format": CHECKPOINT_FORMAT, "loop": loop, "run": json.loads(json.dumps(run_info, sort_keys=True)),
            "data_hash": data_hash, "callibench": code_version()["callibench"], "parameters": params}


def _diff(old: Any, new: Any, prefix: str = "") -> list[str]:
    """Dotted names of the fields where ``old`` and ``new`` differ, with both values."""
    if isinstance(old, dict) and isinstance(new, dict):
        out: list[str] = []
        for k in sorted(set(old) | set(new), key=str):
            name = f"{prefix}.{k}" if prefix else str(k)
            if k not in old:
                out.append(f"{name}: absent in the checkpoint, now {new[k]!r}")
            elif k not in new:
                out.append(f"{name}: checkpoint {old[k]!r}, absent now")
            else:
                out.extend(_diff(old[k], new[k], name))
        return out
    return [] if old == new else [f"{prefix}: checkpoint {old!r}, now {new!r}"]


def _optim_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Optimiser state as flat tensors ``optim.<param>.<name>`` plus its JSON-ready remainder."""
    sd = opt.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for pid, st in sd["state"].items():
        for name, v in st.items():
            if isinstance(v, torch.Tensor):
                tensors[f"optim.{pid}.{name}"] = v.detach().cpu().contiguous()
            else:
                scalars.setdefault(str(pid), {})[name] = v
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def _load_optim(opt: torch.optim.Optimizer, tensors: Mapping[str, torch.Tensor], meta: Mapping[str, Any]) -> None:
    state: dict[int, dict[str, Any]] = {}
    for key, v in tensors.items():
        if key.startswith("optim."):
            _, pid, name = key.split(".", 2)
            state.setdefault(int(pid), {})[name] = v
    for pid, sc in meta["scalars"].items():
        state.setdefault(int(pid), {}).update(sc)
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


def load_training_checkpoint(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(tensors, config) of a ``last.safetensors`` written by :func:`fit` (config from its metadata)."""
    from safetensors import safe_open
    from safetensors.torch import load_file

    path = Path(path)
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
    if "config" not in meta:
        raise ValueError(f"{path}: not a callibench training checkpoint (no 'config' in its safetensors metadata)")
    cfg = json.loads(meta["config"])
    if cfg.get("run_config", {}).get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: checkpoint format {cfg.get('run_config', {}).get('format')!r}, this callibench reads {CHECKPOINT_FORMAT!r}")
    return load_file(str(path)), cfg


def _save(out: Path, model: nn.Module, opt: torch.optim.Optimizer, state: dict[str, Any]) -> None:
    from safetensors.torch import save as st_save

    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    otens, ometa = _optim_tensors(opt)
    tensors.update(otens)
    tensors["rng.torch"] = torch.get_rng_state()
    state = {**state, "optim": ometa}
    text = json.dumps(state, sort_keys=True, default=float)
    # The JSON copy first: the safetensors file (whose metadata is authoritative) lands last.
    atomic_write_text(out / "last.json", json.dumps(state, indent=2, sort_keys=True, default=float) + "\n")
    atomic_write_bytes(out / "last.safetensors", st_save(tensors, metadata={"config": text}))


def _allreduce_mean(values: dict[str, float], weight: float, world: int) -> dict[str, float]:
    """Weighted mean over ranks of the logged loss terms (weight = this rank's share of the batch)."""
    if world == 1:
        return values
    import torch.distributed as dist

    keys = sorted(values)
    t = torch.tensor([values[k] * weight for k in keys], dtype=torch.float64)
    dist.all_reduce(t)
    return dict(zip(keys, t.tolist()))


def fit(
    model: nn.Module,
    loss_fn: Callable[[nn.Module, Any], Mapping[str, torch.Tensor]],
    data: IndexedData,
    config: LoopConfig,
    out: str | Path,
    *,
    run_info: Mapping[str, Any] | None = None,
    data_hash: str = "",
    command: str = "",
    eval_fn: Callable[[nn.Module], Mapping[str, float]] | None = None,
    eval_every: int = 10,
    resume: bool = True,
    log: Callable[[str], None] = print,
    log_every: int = 10,
) -> FitResult:
    """Train ``model`` in place with AdamW on ``loss_fn`` over ``data``; see the module docstring.

    Args:
        model: the module to train (built by the caller after seeding; under DDP rank 0's initial
            parameters are broadcast to the others).
        loss_fn: ``loss_fn(model, batch)`` -> dict with ``"loss"`` (a scalar, mean over the batch's
            samples) and any other scalar terms to log. ``model`` is the DDP wrapper under torchrun:
            call it, do not reach into its submodules for the forward pass.
        data: an :class:`IndexedData`.
        config: :class:`LoopConfig`.
        out: folder of ``last.safetensors``, ``last.json`` and ``train_log.jsonl``.
        run_info: the learner's own settings (model config, normalisation, loss weights...), JSON-ready;
            recorded and compared on resume.
        data_hash: hash of the training data (recorded and compared on resume).
        command: the command line that reproduces the run (recorded).
        eval_fn: called on rank 0 with the unwrapped model (in eval mode, no grad) every ``eval_every``
            epochs and after the last; its values go into the epoch's row as ``val_<name>``.
        resume: continue from ``out/last.safetensors`` when it exists (refused on a config mismatch);
            False starts over and overwrites it.
        log: where rank 0's one-line messages go. log_every: epochs between logged rows (and the first
            and last).

    Returns:
        :class:`FitResult`.
    """
    out = Path(out)
    rank, local_rank, world = dist_env()
    ddp = world > 1
    if config.device == "cuda":
        if not torch.cuda.is_available():
            raise RuntimeError("--device cuda: torch sees no CUDA device here; use --device cpu")
        device = torch.device("cuda", local_rank)
        torch.cuda.set_device(device)
    else:
        device = torch.device("cpu")
    if ddp:
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    master = rank == 0
    N = len(data)
    if N == 0:
        raise ValueError("fit: the data source has no samples")
    if config.batch_size < world:
        raise ValueError(f"fit: batch_size {config.batch_size} is smaller than the {world} ranks; every rank needs a sample")
    spe = _steps_per_epoch(N, config.batch_size, config.drop_last)
    if spe == 0:
        raise ValueError(f"fit: {N} samples make no full batch of {config.batch_size} with drop_last")
    total = config.epochs * spe
    stop = total if config.max_steps is None else min(total, config.max_steps)

    model.to(device)
    run_config = _run_config(config, run_info or {}, data_hash, model)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    step, rows, acc = 0, [], {}
    ckpt = out / "last.safetensors"
    resumed_from = 0
    torch.manual_seed(config.seed + rank)
    if resume and ckpt.is_file():
        tensors, saved = load_training_checkpoint(ckpt)
        diffs = _diff(saved["run_config"], run_config)
        if diffs:
            raise CheckpointMismatch(ckpt, diffs)
        model.load_state_dict({k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")})
        _load_optim(opt, tensors, saved["optim"])
        torch.set_rng_state(tensors["rng.torch"])
        if rank:
            torch.manual_seed(config.seed + rank + 7919 * saved["step"])  # per-rank stream, deterministic on resume
        step, rows, acc = int(saved["step"]), list(saved["rows"]), dict(saved["acc"])
        resumed_from = step
        if master:
            log(f"resuming from {ckpt} at step {step}/{total}")
    net: nn.Module = model
    if ddp:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(model, device_ids=[local_rank] if device.type == "cuda" else None)

    def state() -> dict[str, Any]:
        return {"run_config": run_config, "code_version": code_version(), "command": command, "step": step,
                "total_steps": total, "epoch": step // spe, "world_size": world, "rows": rows, "acc": acc}

    bar = None
    if master and config.progress and step < stop:
        from tqdm.auto import tqdm

        bar = tqdm(total=stop, initial=step, desc="train", unit="step", dynamic_ncols=True, file=sys.stderr)
    rng = np.random.default_rng(config.seed)
    t_start = time.perf_counter()
    t_elapsed0 = rows[-1]["time_s"] if rows else 0.0
    seen = 0
    epoch0 = step // spe
    for epoch in range(config.epochs):
        perm = rng.permutation(N)  # drawn for every epoch, also skipped ones: the stream stays the same
        if epoch < epoch0 or step >= stop:
            continue
        net.train()
        for s in range(step - epoch * spe, spe):
            if step >= stop:
                break
            gidx = perm[s * config.batch_size : (s + 1) * config.batch_size]
            mine = np.array_split(gidx, world)[rank]
            batch = _to_device(data.batch(mine, epoch), device)
            parts = loss_fn(net, batch)
            share = len(mine) / len(gidx)
            for g in opt.param_groups:
                g["lr"] = config.lr * lr_factor(step, total, config.warmup_steps, config.lr_floor)
            opt.zero_grad(set_to_none=True)
            (parts["loss"] * (share * world) if ddp else parts["loss"]).backward()
            if config.grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            opt.step()
            logged = _allreduce_mean({k: float(v.detach()) for k, v in parts.items()}, share, world)
            for k, v in logged.items():
                acc[k] = acc.get(k, 0.0) + v / spe
            step += 1
            seen += len(gidx)
            if bar is not None:
                rate = seen / max(time.perf_counter() - t_start, 1e-9)
                bar.set_postfix(loss=f"{logged['loss']:.4g}", samples_s=f"{rate:.3g}", refresh=False)
                bar.update(1)
            epoch_done = step % spe == 0
            if epoch_done:
                row: dict[str, Any] = {"epoch": epoch + 1, "step": step,
                                       "time_s": round(t_elapsed0 + time.perf_counter() - t_start, 2),
                                       "lr": opt.param_groups[0]["lr"], **{f"train_{k}": v for k, v in acc.items()}}
                if master and eval_fn is not None and ((epoch + 1) % eval_every == 0 or epoch + 1 == config.epochs):
                    model.eval()
                    with torch.no_grad():
                        row.update({f"val_{k}": float(v) for k, v in eval_fn(model).items()})
                    net.train()
                rows.append(row)
                acc = {}
                if master and ((epoch + 1) % log_every == 0 or epoch == 0 or epoch + 1 == config.epochs):
                    log(json.dumps({k: (round(v, 5) if isinstance(v, float) else v) for k, v in row.items()}))
            if master and (step % config.checkpoint_every == 0 or step == stop):
                _save(out, model, opt, state())
    if bar is not None:
        bar.close()
    if master:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "train_log.jsonl", "".join(json.dumps(r, sort_keys=True) + "\n" for r in rows))
    if ddp:
        import torch.distributed as dist

        dist.barrier()
    model.eval()
    return FitResult(model, rows, step, step >= total, resumed_from, state())
