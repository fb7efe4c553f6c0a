"""Train f_theta in three stages: MAE pretraining -> Stage IV (L_sup, eq. 10) -> Stage V (L_real, eq. 11).

    python -m callibench.baselines.callimaster.train_char --config small --stage all \\
        --synth-root ROOT --run-dir RUNS [--out baselines/callimaster/weights] [--device cpu|cuda]

Each stage trains with :func:`callibench.training.fit` (seeded, resumable from
``RUN_DIR/char-<stage>-<config>/last.safetensors`` after a kill: run the same command again);
its final weights go to ``OUT/char-{mae,stage4,stage5}-<config>/`` (``model.safetensors`` +
``config.json`` recording the data hashes, the settings, the command and the code version).

* **MAE** (:mod:`.mae`): masked reconstruction of [I, S, D] on the unlabeled set of
  :mod:`.unlabeled` (non-test font renders with the appearance treatment + CalliTraj-synth train
  scans; never a test character).
* **Stage IV**: f_theta's encoder initialised from the MAE encoder; L_sup (eq. 10) on the cached
  pseudo-action set of :mod:`.pseudo` (g_phi, stroke by stroke in writing order, airborne
  transitions, resampled to T = 384). The per-channel normalisation of u (:class:`~.character.UNorm`)
  is fitted on the Stage IV training part and stored in the checkpoint; a held-out 5 % of the
  characters gives the validation curve.
* **Stage V**: from the Stage IV weights, L_real (eq. 11, :func:`.real_loss.real_loss`) on the
  unlabeled set through the frozen surrogate and renderer, with Omega_vel's teacher = the frozen
  Stage IV model.

Settings per config: section ``"character"`` of ``config.json`` next to this file.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from callibench.canvas import Canvas
from callibench.training import add_runner_arguments, parse_runner_args

from .character import CharConfig, CharacterPredictor, UNorm, count_parameters, load_character, save_character, sup_loss
from .mae import MAEConfig, MAEData, MAEModel, mae_loss

__all__ = [
    "load_char_settings",
    "mae_source",
    "array_hash",
    "PseudoData",
    "UnlabeledData",
    "stage4_loss",
    "make_stage5_loss",
    "train_mae",
    "train_stage4",
    "train_stage5",
    "save_mae",
    "load_mae_encoder",
    "main",
]

HERE = Path(__file__).resolve().parent
SETTINGS_FILE = HERE / "config.json"
CELL_MM = 80.0


def load_char_settings(name: str, path: Path = SETTINGS_FILE) -> dict[str, Any]:
    """The named config of ``config.json``'s ``"character"`` section: {"model", "unlabeled", "mae", "stage4", "stage5"}."""
    allc = json.loads(path.read_text("utf-8"))
    confs = allc.get("character", {}).get("configs", {})
    if name not in confs:
        raise ValueError(f"{path}: no character config {name!r} under 'character.configs'; have {sorted(confs)}")
    return confs[name]


def array_hash(*arrays: np.ndarray) -> str:
    """16 hex digits of sha256 over the arrays' shapes, dtypes and bytes (the data hash a checkpoint records)."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.shape}{a.dtype}".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def _t(a: np.ndarray, dtype=np.float32) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a, dtype=dtype))


class PseudoData:
    """Stage IV batches over pseudo-action arrays (an IndexedData): ``x`` (B, C, P, P), ``u_n`` (B, T, 9)
    normalised, ``contact`` (B, T), ``phase`` (B, T) int64, ``log_dur_n`` (B,)."""

    def __init__(self, x: np.ndarray, u: np.ndarray, contact: np.ndarray, phase: np.ndarray, duration: np.ndarray,
                 norm: UNorm, channels: int = 3) -> None:
        self.x, self.u, self.contact, self.phase, self.duration = x, u, contact, phase, duration
        self.norm, self.channels = norm, channels

    def __len__(self) -> int:
        return len(self.x)

    def batch(self, indices: np.ndarray, epoch: int) -> dict[str, torch.Tensor]:
        i = np.asarray(indices, np.int64)
        return {"x": _t(self.x[i, : self.channels]), "u_n": _t(self.norm.normalize(self.u[i])),
                "contact": _t(self.contact[i]), "phase": _t(self.phase[i], np.int64),
                "log_dur_n": _t(self.norm.normalize_log_dur(self.duration[i]))}


class UnlabeledData:
    """Stage V batches: ``x`` (B, C, P, P), ``target_ink`` (B, P, P) coverage, ``skeleton_len_mm`` (B,)."""

    def __init__(self, x: np.ndarray, target_ink: np.ndarray, skeleton_len_mm: np.ndarray, channels: int = 3) -> None:
        self.x, self.target, self.skel, self.channels = x, target_ink, skeleton_len_mm, channels

    def __len__(self) -> int:
        return len(self.x)

    def batch(self, indices: np.ndarray, epoch: int) -> dict[str, torch.Tensor]:
        i = np.asarray(indices, np.int64)
        return {"x": _t(self.x[i, : self.channels]), "target_ink": _t(self.target[i]), "skeleton_len_mm": _t(self.skel[i])}


def stage4_loss(model: torch.nn.Module, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """L_sup (eq. 10) of one batch, with its terms (tensors, for the loop's log)."""
    loss, terms = sup_loss(model(batch["x"]), batch)
    return {"loss": loss, **{k: torch.tensor(v) for k, v in terms.items()}}


def make_stage5_loss(teacher: CharacterPredictor | None, weights: Any, surrogate: torch.nn.Module | None,
                     render_px: int, real_loss_fn: Callable | None = None):
    """L_real (eq. 11) of one batch: f_theta -> decode -> ``real_loss`` through the frozen surrogate and
    renderer; Omega_vel's teacher trajectory from the frozen ``teacher`` (Stage IV) model."""
    if real_loss_fn is None:
        from .real_loss import real_loss as real_loss_fn  # A2's module
    canvas = Canvas(CELL_MM, render_px)

    def loss(model: torch.nn.Module, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out = model(batch["x"])
        core = getattr(model, "module", model)
        xyz, R, _, dur = core.decode(out)
        teacher_xyz = None
        if teacher is not None:
            with torch.no_grad():
                teacher_xyz = teacher.decode(teacher(batch["x"]))[0]
        total, terms = real_loss_fn(xyz, R, out["contact_logit"], dur, batch["target_ink"], canvas, batch["skeleton_len_mm"],
                                    teacher_xyz, weights, surrogate=surrogate, render_px=render_px)
        return {**{k: torch.tensor(float(v)) for k, v in terms.items() if k != "loss"}, "loss": total}

    return loss


def _loop(st: dict[str, Any], device: str, seed: int, max_steps: int | None, progress: bool = True):
    from callibench.training import LoopConfig

    return LoopConfig(epochs=int(st["epochs"]), batch_size=int(st["batch_size"]), lr=float(st["lr"]),
                      weight_decay=float(st.get("weight_decay", 0.0)), seed=seed, device=device,
                      checkpoint_every=int(st.get("checkpoint_every", 50)), max_steps=max_steps, progress=progress)


def _code_version() -> dict[str, str]:
    from callibench.training import code_version

    return code_version()


def save_mae(path: str | Path, model: MAEModel, info: dict[str, Any]) -> Path:
    """Write the pretrained MAE (encoder + light decoder) as ``model.safetensors`` + ``config.json``, atomically."""
    from safetensors.torch import save as st_save

    from callibench.atomic import atomic_write_bytes, atomic_write_text

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    cfg = {"kind": "callimaster-mae", "version": 1, "model": model.char.to_dict(), "mae": model.mae.to_dict(), **info}
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    atomic_write_bytes(path / "model.safetensors", st_save(state, metadata={"config": json.dumps(cfg["model"], sort_keys=True)}))
    atomic_write_text(path / "config.json", json.dumps(cfg, indent=1, sort_keys=True, ensure_ascii=False, default=str) + "\n")
    return path


def load_mae_encoder(path: str | Path, expect: CharConfig) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The ``encoder.*`` tensors of a saved MAE (keys without the prefix) and its config; refused (ValueError
    naming the fields) when its encoder was built under another in_channels / widths / depths."""
    from safetensors.torch import load_file

    path = Path(path)
    cfg = json.loads((path / "config.json").read_text("utf-8"))
    if cfg.get("kind") != "callimaster-mae":
        raise ValueError(f"{path / 'config.json'}: field 'kind' is {cfg.get('kind')!r}, expected 'callimaster-mae'")
    have = CharConfig.from_dict(cfg["model"])
    diffs = [f"{k}: MAE {getattr(have, k)!r}, now {getattr(expect, k)!r}" for k in ("inputs", "widths", "depths", "image_px")
             if getattr(have, k) != getattr(expect, k)]
    if diffs:
        raise ValueError(f"{path}: the MAE encoder was pretrained under another config; differing fields: " + "; ".join(diffs))
    state = load_file(str(path / "model.safetensors"))
    return {k[len("encoder."):]: v for k, v in state.items() if k.startswith("encoder.")}, cfg


def _fit(*args: Any, **kw: Any):
    from callibench.training import fit

    return fit(*args, **kw)


def train_mae(x: np.ndarray, mc: CharConfig, st: dict[str, Any], run_dir: Path, *, seed: int = 0, device: str = "cpu",
              max_steps: int | None = None, data_info: dict[str, Any] | None = None, command: str = "", log=print,
              progress: bool = True):
    """MAE pretraining on X (N, C, P, P); returns the FitResult (model = :class:`MAEModel`)."""
    mae = MAEConfig(float(st["mask_ratio"]), int(st["patch_px"]), int(st["decoder_dim"]))
    torch.manual_seed(seed)
    model = MAEModel(mc, mae)
    data = MAEData(x[:, : mc.in_channels], model.grid, mae.mask_ratio, seed=seed)
    info = data_info or {}
    run_info = {"stage": "mae", "model": mc.to_dict(), "mae": mae.to_dict(), "settings": st, "data": info}
    return _fit(model, mae_loss, data, _loop(st, device, seed, max_steps, progress), Path(run_dir),
                run_info=run_info, data_hash=info.get("hash", array_hash(x)), command=command, log=log, log_every=1)


def split_pseudo(n: int, seed: int = 0, val_fraction: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """(train, val) indices of a pseudo set of ``n`` characters: a seeded permutation, ``val_fraction`` held out
    (at least 1 when n >= 20, else none)."""
    perm = np.random.default_rng([seed, 4]).permutation(n)
    k = int(round(val_fraction * n)) if n >= 20 else 0
    return np.sort(perm[k:]), np.sort(perm[:k])


def train_stage4(arrays: dict[str, np.ndarray], mc: CharConfig, st: dict[str, Any], run_dir: Path, *,
                 encoder_state: dict[str, torch.Tensor] | None, seed: int = 0, device: str = "cpu",
                 max_steps: int | None = None, data_info: dict[str, Any] | None = None, command: str = "",
                 log=print, progress: bool = True):
    """Stage IV on pseudo-action arrays ``x, u, contact, phase, duration``; returns (FitResult, UNorm, val indices)."""
    tr, va = split_pseudo(len(arrays["x"]), seed)
    norm = UNorm.fit(arrays["u"][tr], arrays["duration"][tr])
    torch.manual_seed(seed)
    model = CharacterPredictor(mc, norm)
    if encoder_state is not None:
        model.encoder.load_state_dict(encoder_state)
    take = lambda idx: PseudoData(*(arrays[k][idx] for k in ("x", "u", "contact", "phase", "duration")), norm, mc.in_channels)  # noqa: E731
    train, val = take(tr), (take(va) if len(va) else None)

    def eval_fn(m: torch.nn.Module) -> dict[str, float]:
        b = val.batch(np.arange(len(val)), 0)
        b = {k: v.to(next(m.parameters()).device) for k, v in b.items()}
        loss, terms = sup_loss(m(b["x"]), b)
        return {"loss": float(loss), **terms}

    info = data_info or {}
    run_info = {"stage": 4, "model": mc.to_dict(), "normalization": norm.to_dict(), "settings": st, "data": info,
                "mae_init": encoder_state is not None, "val_n": int(len(va))}
    res = _fit(model, stage4_loss, train, _loop(st, device, seed, max_steps, progress), Path(run_dir), run_info=run_info,
               data_hash=info.get("hash", array_hash(arrays["x"], arrays["u"])), command=command,
               eval_fn=eval_fn if val is not None else None, eval_every=1, log=log, log_every=1)
    return res, norm, va


def train_stage5(arrays: dict[str, np.ndarray], init: CharacterPredictor, st: dict[str, Any], run_dir: Path, *,
                 surrogate: torch.nn.Module | None, weights: Any, seed: int = 0, device: str = "cpu",
                 max_steps: int | None = None, data_info: dict[str, Any] | None = None, command: str = "", log=print,
                 real_loss_fn: Callable | None = None, progress: bool = True):
    """Stage V from the Stage IV model ``init`` on unlabeled arrays ``x, target_ink, skeleton_len_mm``;
    the teacher of Omega_vel is a frozen copy of ``init``. Returns the FitResult."""
    import copy
    from dataclasses import asdict, is_dataclass

    teacher = copy.deepcopy(init).eval()
    for p in teacher.parameters():
        p.requires_grad_(False)
    dev = torch.device("cuda" if device == "cuda" else "cpu")
    teacher.to(dev)
    if surrogate is not None:
        surrogate.to(dev)
    torch.manual_seed(seed)
    model = copy.deepcopy(init).train()
    for p in model.parameters():
        p.requires_grad_(True)
    n = len(arrays["x"]) if st.get("max_samples") is None else min(len(arrays["x"]), int(st["max_samples"]))
    data = UnlabeledData(arrays["x"][:n], arrays["target_ink"][:n], arrays["skeleton_len_mm"][:n], init.config.in_channels)
    loss = make_stage5_loss(teacher, weights, surrogate, int(st["render_px"]), real_loss_fn)
    info = dict(data_info or {}, n_used=int(n))
    run_info = {"stage": 5, "model": init.config.to_dict(), "normalization": init.norm.to_dict(), "settings": st, "data": info,
                "weights": asdict(weights) if is_dataclass(weights) else repr(weights)}
    return _fit(model, loss, data, _loop(st, device, seed, max_steps, progress), Path(run_dir), run_info=run_info,
                data_hash=info.get("hash", array_hash(arrays["x"][:n])), command=command, log=log, log_every=1)


# --------------------------------------------------------------------------- CLI


def _rel(p: Path) -> str:
    repo = HERE.parent.parent
    try:
        return Path(p).resolve().relative_to(repo).as_posix()
    except ValueError:
        return str(p)


def _meta(obj: Any) -> dict[str, Any]:
    m = getattr(obj, "metadata", None) or getattr(obj, "meta", None) or {}
    return json.loads(json.dumps(m, default=str))


def _unlabeled(args: argparse.Namespace, conf: dict[str, Any], mc: CharConfig, log):
    from .unlabeled import build_unlabeled_set

    u = conf["unlabeled"]
    s = build_unlabeled_set(int(u["n_font"]), synth_root=args.synth_root, image_px=mc.image_px, seed=args.seed,
                            cache=Path(args.cache), progress=not args.quiet)
    srcs = [str(v) for v in s.source]
    counts = {k: srcs.count(k) for k in sorted(set(map(str, srcs)))}
    info = {"n": int(len(s.x)), "sources": counts, "hash": array_hash(s.x), "synth_root": str(args.synth_root),
            "n_font": int(u["n_font"]), "metadata": _meta(s), "synthetic_label": "font renders and CalliTraj-synth scans (synthetic)"}
    log(f"unlabeled set: {info['n']} images {counts}, hash {info['hash']}")
    return s, info


def mae_source(conf: dict[str, Any]) -> str:
    """Name of the MAE checkpoint (``char-mae-<name>``) whose encoder starts Stage IV: the config's
    ``"mae_from"`` when it reuses another config's MAE (MAE pretraining sees the encoder only, so a
    config that changes only the decoder or heads can share it), else the config's own model name."""
    return str(conf.get("mae_from") or conf["model"]["name"])


def run_mae(args, conf, log) -> Path:
    mc = CharConfig.from_dict(conf["model"])
    s, info = _unlabeled(args, conf, mc, log)
    res = train_mae(np.asarray(s.x), mc, conf["mae"], Path(args.run_dir) / f"char-mae-{mc.name}", seed=args.seed,
                    device=args.device, max_steps=args.max_steps, data_info=info, command=args.command, log=log,
                    progress=not args.quiet)
    out = Path(args.out) / f"char-mae-{mc.name}"
    if res.finished:
        save_mae(out, res.model, {"stage": "mae", "data": info, "settings": conf["mae"], "command": args.command,
                                  "code_version": _code_version(), "steps": res.step, "seed": args.seed,
                                  "parameters": count_parameters(res.model), "train_rows": res.rows})
        log(f"MAE weights -> {out} ({res.step} steps)")
    return out


def run_stage4(args, conf, log) -> Path:
    from .pseudo import build_pseudo_set

    mc = CharConfig.from_dict(conf["model"])
    st = conf["stage4"]
    g_phi = Path(args.g_phi)
    ps = build_pseudo_set(int(st["n_chars"]), image_px=mc.image_px, g_phi_dir=g_phi, seed=args.seed,
                          cache=Path(args.cache), progress=not args.quiet, appearance=bool(st.get("appearance", False)))
    arrays = {k: np.asarray(getattr(ps, k)) for k in ("x", "u", "contact", "phase", "duration")}
    info = {"n": int(len(arrays["x"])), "hash": array_hash(arrays["x"], arrays["u"]), "g_phi": _rel(g_phi),
            "inputs": "appearance treatment without affine jitter" if st.get("appearance") else "clean font render",
            "chars_hash": hashlib.sha256("".join(map(str, ps.chars)).encode()).hexdigest()[:16], "metadata": _meta(ps),
            "synthetic_label": "pseudo-actions from g_phi on font characters (synthetic)"}
    log(f"stage IV data: {info['n']} pseudo-action characters, hash {info['hash']}")
    mae_dir = Path(args.out) / f"char-mae-{mae_source(conf)}"
    enc = None
    if not args.no_mae:
        enc, _ = load_mae_encoder(mae_dir, mc)
    res, norm, va = train_stage4(arrays, mc, st, Path(args.run_dir) / f"char-stage4-{mc.name}", encoder_state=enc,
                                 seed=args.seed, device=args.device, max_steps=args.max_steps, data_info=info,
                                 command=args.command, log=log, progress=not args.quiet)
    out = Path(args.out) / f"char-stage4-{mc.name}"
    if res.finished:
        save_character(out, res.model, {"stage": 4, "init": _rel(mae_dir) if enc is not None else None, "data": info,
                                        "val_chars": [str(ps.chars[i]) for i in va], "settings": st,
                                        "command": args.command, "code_version": _code_version(), "steps": res.step,
                                        "seed": args.seed, "parameters": count_parameters(res.model), "train_rows": res.rows})
        log(f"stage IV weights -> {out} ({res.step} steps)")
    return out


def run_stage5(args, conf, log) -> Path:
    from callibench.forward.surrogate import load_checkpoint

    from .real_loss import RealLossWeights

    mc = CharConfig.from_dict(conf["model"])
    st = conf["stage5"]
    init_dir = Path(args.out) / f"char-stage4-{mc.name}"
    init, init_cfg = load_character(init_dir, expect=mc)
    surrogate, scfg = load_checkpoint(Path(args.surrogate))
    for p in surrogate.parameters():
        p.requires_grad_(False)
    surrogate.eval()
    s, info = _unlabeled(args, conf, mc, log)
    weights = RealLossWeights(**st.get("weights", {}))
    arrays = {"x": np.asarray(s.x), "target_ink": np.asarray(s.target_ink), "skeleton_len_mm": np.asarray(s.skeleton_len_mm)}
    # A fixed seeded order of the unlabeled images, so max_samples takes a mix of its sources.
    order = np.random.default_rng([args.seed, 5]).permutation(len(arrays["x"]))
    arrays = {k: v[order] for k, v in arrays.items()}
    res = train_stage5(arrays, init, st, Path(args.run_dir) / f"char-stage5-{mc.name}", surrogate=surrogate, weights=weights,
                       seed=args.seed, device=args.device, max_steps=args.max_steps, data_info=info, command=args.command,
                       log=log, progress=not args.quiet)
    out = Path(args.out) / f"char-stage5-{mc.name}"
    if res.finished:
        from dataclasses import asdict

        save_character(out, res.model, {"stage": 5, "init": _rel(init_dir), "init_data": init_cfg.get("data"), "data": info,
                                        "surrogate": {"path": _rel(Path(args.surrogate)), "data_hash": scfg.get("data_hash")},
                                        "weights": asdict(weights), "settings": st, "command": args.command,
                                        "code_version": _code_version(), "steps": res.step, "seed": args.seed,
                                        "parameters": count_parameters(res.model), "train_rows": res.rows})
        log(f"stage V weights -> {out} ({res.step} steps)")
    return out


def run_stages_iv_v(args: argparse.Namespace, conf: dict[str, Any], log, t0: float) -> None:
    """Stage IV then Stage V as ``args.stage`` asks ("4", "5" or "all"), logging the elapsed time after each."""
    if args.stage in ("4", "all"):
        run_stage4(args, conf, log)
        log(f"stage IV done at {time.time() - t0:.0f} s")
    if args.stage in ("5", "all"):
        run_stage5(args, conf, log)
        log(f"stage V done at {time.time() - t0:.0f} s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m callibench.baselines.callimaster.train_char", description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="small", help="character config of baselines/callimaster/config.json (small | paper)")
    ap.add_argument("--stage", default="all", choices=["mae", "4", "5", "all"])
    ap.add_argument("--synth-root", default=None, help="CalliTraj-synth root whose train scans join the unlabeled set")
    ap.add_argument("--out", default=str(HERE / "weights"), help="folder of char-{mae,stage4,stage5}-<config>/")
    ap.add_argument("--cache", default=None, help="folder of the cached unlabeled / pseudo-action sets (default ~/.cache/callibench/callimaster)")
    ap.add_argument("--g-phi", default=str(HERE / "weights" / "stage3-small"), help="g_phi checkpoint for the pseudo-actions")
    ap.add_argument("--surrogate", default=None, help="frozen contact surrogate folder (default: the committed small one)")
    ap.add_argument("--no-mae", action="store_true", help="Stage IV from a random encoder (the 'w/o pretraining' ablation)")
    add_runner_arguments(ap, max_steps_help="stop each stage after this many steps (resumable)")
    args = parse_runner_args(ap, argv)
    if args.cache is None:
        args.cache = str(Path.home() / ".cache" / "callibench" / "callimaster")
    if args.surrogate is None:
        import callibench

        args.surrogate = str(Path(callibench.__file__).resolve().parent / "assets" / "surrogate" / "small")
    conf = load_char_settings(args.config)
    from callibench.training import line_logger

    log = line_logger(args.log)
    t0 = time.time()
    if args.stage in ("mae", "all") and not args.no_mae:
        if conf.get("mae_from"):
            log(f"MAE: reusing char-mae-{conf['mae_from']} (config field mae_from; MAE does not involve the decoder or heads)")
        else:
            run_mae(args, conf, log)
            log(f"MAE done at {time.time() - t0:.0f} s")
    run_stages_iv_v(args, conf, log, t0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
