"""Train the paper's Baseline (:mod:`.model`) on font characters' medians, widths and writing order.

    python -m callibench.baselines.baseline.train --config small --run-dir RUNS \\
        [--pseudo-cache /work/runs/char-data/cache] [--target-cache DIR] [--out baselines/baseline/weights]

Data (the same characters and input images as CalliMaster's Stage IV, never a test character):
the inputs X = [I, S, D] are those of Stage IV's cached pseudo-action set
(:func:`callibench.baselines.callimaster.pseudo.build_pseudo_set` with the Stage IV settings of
``baselines/callimaster/config.json``: 1,000 non-test font characters, the appearance treatment
without affine jitter, 128 px), only its images and character list are used. The targets come
from each character's hanzi-writer strokes (:func:`callibench.data.fontdata.load_character` on
the default 80 mm canvas): :func:`.model.path_targets`. The held-out 5 % is Stage IV's
(:func:`callibench.baselines.callimaster.train_char.split_pseudo`, same seed). The encoder starts
from CalliMaster's MAE encoder (``char-mae-<config>``) as Stage IV's does.

Training: :func:`callibench.training.fit` (seeded, resumable from ``RUN_DIR/baseline-<config>``:
run the same command again). Final weights -> ``OUT/baseline-<config>/`` with the data hash,
character hash, settings, command and code version recorded. All labels are font data
(synthetic appearance); the checkpoint says so.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from callibench.baselines.callimaster.character import CharConfig, count_parameters
from callibench.training import add_runner_arguments, parse_runner_args

from .model import BaselinePredictor, baseline_loss, path_targets, save_baseline

__all__ = ["SETTINGS_FILE", "load_settings", "FontPathData", "build_targets", "train_baseline", "main"]

HERE = Path(__file__).resolve().parent
SETTINGS_FILE = HERE / "config.json"
CALLIMASTER = HERE.parent / "callimaster"


def load_settings(name: str, path: Path = SETTINGS_FILE) -> dict[str, Any]:
    """The named config of ``config.json`` ({"model", "train", "mae_init"}); ValueError naming the file otherwise."""
    confs = json.loads(Path(path).read_text("utf-8")).get("configs", {})
    if name not in confs:
        raise ValueError(f"{path}: no config {name!r} under 'configs'; have {sorted(confs)}")
    return confs[name]


class FontPathData:
    """IndexedData of ``x`` (N, C, P, P) and targets ``xy`` (N, T, 2), ``width`` (N, T), ``pen`` (N, T)."""

    def __init__(self, x: np.ndarray, xy: np.ndarray, width: np.ndarray, pen: np.ndarray, channels: int = 3) -> None:
        if not (len(x) == len(xy) == len(width) == len(pen)):
            raise ValueError(f"FontPathData: arrays of {len(x)}, {len(xy)}, {len(width)}, {len(pen)} rows; they must agree")
        self.x, self.xy, self.width, self.pen, self.channels = x, xy, width, pen, channels

    def __len__(self) -> int:
        return len(self.x)

    def batch(self, indices: np.ndarray, epoch: int) -> dict[str, torch.Tensor]:
        i = np.asarray(indices, np.int64)
        f = lambda a: torch.from_numpy(np.ascontiguousarray(a[i], np.float32))  # noqa: E731
        return {"x": f(self.x)[:, : self.channels], "xy": f(self.xy), "width": f(self.width), "pen": f(self.pen)}


def build_targets(chars: Sequence[str], T: int = 384, data: str | Path | None = None,
                  cache: str | Path | None = None, chunk: int = 50, log=None) -> dict[str, np.ndarray]:
    """Stacked :func:`.model.path_targets` of ``chars`` on the default canvas: ``xy`` (N, T, 2),
    ``width`` (N, T), ``pen`` (N, T) float32. Cached as ``<cache>/baseline-targets-<hash>.npz``; while
    it is built every ``chunk`` characters go to ``<cache>/baseline-targets-<hash>.parts/`` (atomic
    writes), so a killed build resumes where it stopped.

    Raises ValueError naming the character when its stroke data cannot make targets."""
    from callibench.atomic import atomic_write
    from callibench.canvas import DEFAULT_CANVAS
    from callibench.data.fontdata import load_character

    def save(f: Path, arrays: dict[str, np.ndarray]) -> None:
        f.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(f, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    def make(part: Sequence[str]) -> dict[str, np.ndarray]:
        rows = []
        for ch in part:
            try:
                rows.append(path_targets(load_character(ch, DEFAULT_CANVAS, data).centerline, DEFAULT_CANVAS.size_mm, T))
            except ValueError as e:
                raise ValueError(f"character {ch!r}: {e}") from e
        return {"xy": np.stack([r.xy for r in rows]).astype(np.float32), "width": np.stack([r.width for r in rows]).astype(np.float32),
                "pen": np.stack([r.pen for r in rows]).astype(np.float32)}

    key = hashlib.sha256(json.dumps([list(chars), T, DEFAULT_CANVAS.to_dict()], ensure_ascii=False).encode()).hexdigest()[:12]
    if cache is None:
        return make(chars)
    f = Path(cache) / f"baseline-targets-{key}.npz"
    if f.is_file():
        z = np.load(f)
        return {k: z[k] for k in ("xy", "width", "pen")}
    parts = []
    for i in range(0, len(chars), chunk):
        pf = Path(cache) / f"baseline-targets-{key}.parts" / f"{i:06d}.npz"
        if pf.is_file():
            z = np.load(pf)
            parts.append({k: z[k] for k in ("xy", "width", "pen")})
            continue
        parts.append(make(chars[i : i + chunk]))
        save(pf, parts[-1])
        if log is not None:
            log(f"targets: {min(i + chunk, len(chars))}/{len(chars)} characters")
    out = {k: np.concatenate([p[k] for p in parts]) for k in ("xy", "width", "pen")}
    save(f, out)
    return out


def train_baseline(x: np.ndarray, targets: dict[str, np.ndarray], mc: CharConfig, st: dict[str, Any], run_dir: Path, *,
                   encoder_state: dict[str, torch.Tensor] | None, val_idx: np.ndarray, seed: int = 0, device: str = "cpu",
                   max_steps: int | None = None, data_info: dict[str, Any] | None = None, command: str = "",
                   log=print, progress: bool = True):
    """Fit the Baseline on the rows not in ``val_idx``; returns the FitResult."""
    from callibench.baselines.callimaster.train_char import array_hash
    from callibench.training import LoopConfig, fit

    tr = np.setdiff1d(np.arange(len(x)), val_idx)
    torch.manual_seed(seed)
    model = BaselinePredictor(mc)
    if encoder_state is not None:
        model.trunk.encoder.load_state_dict(encoder_state)
    take = lambda idx: FontPathData(x[idx], targets["xy"][idx], targets["width"][idx], targets["pen"][idx], mc.in_channels)  # noqa: E731
    train, val = take(tr), (take(val_idx) if len(val_idx) else None)

    def loss_fn(m: torch.nn.Module, b: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        loss, terms = baseline_loss(m(b["x"]), b)
        return {"loss": loss, **{k: torch.tensor(v) for k, v in terms.items()}}

    def eval_fn(m: torch.nn.Module) -> dict[str, float]:
        b = val.batch(np.arange(len(val)), 0)
        b = {k: v.to(next(m.parameters()).device) for k, v in b.items()}
        loss, terms = baseline_loss(m(b["x"]), b)
        return {"loss": float(loss), **terms}

    loop = LoopConfig(epochs=int(st["epochs"]), batch_size=int(st["batch_size"]), lr=float(st["lr"]),
                      weight_decay=float(st.get("weight_decay", 0.0)), seed=seed, device=device,
                      checkpoint_every=int(st.get("checkpoint_every", 50)), max_steps=max_steps, progress=progress)
    info = data_info or {}
    run_info = {"method": "baseline", "model": mc.to_dict(), "settings": st, "data": info,
                "mae_init": encoder_state is not None, "val_n": int(len(val_idx))}
    return fit(model, loss_fn, train, loop, Path(run_dir), run_info=run_info,
               data_hash=info.get("hash", array_hash(x, targets["xy"])), command=command,
               eval_fn=eval_fn if val is not None else None, eval_every=1, log=log, log_every=1)


def _rel(p: Path) -> str:
    try:
        return Path(p).resolve().relative_to(HERE.parent.parent).as_posix()
    except ValueError:
        return str(p)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m callibench.baselines.baseline.train", description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="small", help="config of baselines/baseline/config.json (small | paper)")
    ap.add_argument("--out", default=str(HERE / "weights"), help="folder of baseline-<config>/")
    ap.add_argument("--pseudo-cache", default=None, help="folder of CalliMaster's cached Stage IV set (its images are the inputs)")
    ap.add_argument("--target-cache", default=None, help="folder for the cached path targets (default: --run-dir)")
    ap.add_argument("--g-phi", default=str(CALLIMASTER / "weights" / "stage3-small"), help="g_phi of the cached Stage IV set (its cache key)")
    ap.add_argument("--no-mae", action="store_true", help="start from a random encoder instead of CalliMaster's MAE encoder")
    ap.add_argument("--max-chars", type=int, default=None, help="use only the first N characters (smoke runs)")
    add_runner_arguments(ap)
    args = parse_runner_args(ap, argv)
    command = args.command
    from callibench.baselines.callimaster.pseudo import build_pseudo_set
    from callibench.baselines.callimaster.train_char import array_hash, load_char_settings, load_mae_encoder, mae_source, split_pseudo
    from callibench.training import code_version, line_logger

    log = line_logger(args.log)
    conf = load_settings(args.config)
    mc = CharConfig.from_dict(conf["model"])
    st = conf["train"]
    cm_conf = load_char_settings(conf["callimaster_config"])
    s4 = cm_conf["stage4"]
    cache = Path(args.pseudo_cache) if args.pseudo_cache else Path.home() / ".cache" / "callibench" / "callimaster"
    t0 = time.time()
    ps = build_pseudo_set(int(s4["n_chars"]), image_px=mc.image_px, g_phi_dir=Path(args.g_phi), seed=args.seed, cache=cache,
                          progress=not args.quiet, appearance=bool(s4.get("appearance", False)))
    chars = list(ps.chars)
    x = np.asarray(ps.x)
    _, va = split_pseudo(len(chars), args.seed)  # Stage IV's held-out characters, before any --max-chars cut
    if args.max_chars is not None:
        chars, x = chars[: args.max_chars], x[: args.max_chars]
        va = va[va < args.max_chars]
    targets = build_targets(chars, mc.T, cache=Path(args.target_cache or args.run_dir), log=log)
    info = {"n": len(chars), "hash": array_hash(x, targets["xy"], targets["width"], targets["pen"]),
            "chars_hash": hashlib.sha256("".join(chars).encode()).hexdigest()[:16],
            "inputs": "CalliMaster Stage IV images: " + str(ps.meta.get("inputs", "")), "pseudo_set_meta_version": ps.meta.get("version"),
            "targets": "hanzi-writer medians (writing order) and mask widths, default 80 mm canvas",
            "synthetic_label": "font stroke data with a synthetic appearance treatment"}
    log(f"baseline data: {len(chars)} characters ({len(va)} held out), hash {info['hash']}, {time.time() - t0:.0f} s")
    mae_dir = CALLIMASTER / "weights" / f"char-mae-{mae_source(cm_conf)}"
    enc = None if args.no_mae else load_mae_encoder(mae_dir, mc)[0]
    res = train_baseline(x, targets, mc, st, Path(args.run_dir) / f"baseline-{args.config}", encoder_state=enc, val_idx=va,
                         seed=args.seed, device=args.device, max_steps=args.max_steps, data_info=info, command=command,
                         log=log, progress=not args.quiet)
    if res.finished:
        out = Path(args.out) / f"baseline-{args.config}"
        save_baseline(out, res.model, {"init": _rel(mae_dir) if enc is not None else None, "data": info,
                                       "val_chars": [chars[i] for i in va], "settings": st, "command": command,
                                       "code_version": code_version(), "steps": res.step, "seed": args.seed,
                                       "parameters": count_parameters(res.model), "train_rows": res.rows,
                                       "train_s": round(time.time() - t0, 1)})
        log(f"baseline weights -> {out} ({res.step} steps, {time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
