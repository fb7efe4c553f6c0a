"""Train g_phi: Stage II (L_act on CalliTraj-synth strokes) then Stage III (L_weak on font strokes).

    python -m callibench.baselines.callimaster.train --config small --root ROOT \\
        --out baselines/callimaster/weights --run-dir RUNS [--stage 2|3|all] [--device cpu|cuda]

Each stage trains with :func:`callibench.training.fit` (seeded, resumable from
``RUN_DIR/stage<k>/last.safetensors`` after a kill, progress bar, ``--device``, torchrun DDP);
its final weights go to ``OUT/stage2-<config>/`` and ``OUT/stage3-<config>/`` as
``model.safetensors`` + ``config.json``, which records the data each stage saw (root, split,
log hash, font characters and their hash), the settings, the command and the code version.
Stage III starts from the Stage II weights and never sees a test character: the font pool is
the stroke data minus every script test set, and its held-out part (for evaluation) is
disjoint from the training part. Settings per config are in ``config.json`` next to this file.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from callibench.canvas import Canvas
from callibench.training import add_runner_arguments, parse_runner_args

from .data import FontStrokeSet, StrokeSet, build_font_strokes, build_synth_strokes, font_character_pools
from .stroke import PoseNorm, StrokeConfig, StrokePredictor, action_loss, load_predictor, save_predictor
from .weak import weak_loss

__all__ = ["load_settings", "SynthStrokeData", "FontStrokeData", "stage2_loss", "make_stage3_loss", "main"]

HERE = Path(__file__).resolve().parent
SETTINGS_FILE = HERE / "config.json"
CELL_MM = 80.0


def load_settings(name: str, path: Path = SETTINGS_FILE) -> dict[str, Any]:
    """The named config of ``config.json``: {"model": {...}, "stage2": {...}, "stage3": {...}}."""
    allc = json.loads(path.read_text("utf-8"))
    if name not in allc["configs"]:
        raise ValueError(f"{path}: no config {name!r}; have {sorted(allc['configs'])}")
    return allc["configs"][name]


class SynthStrokeData:
    """Stage II batches (an IndexedData for the training loop).

    Augmentation: each sample is shifted by a whole number of input pixels (up to
    ``shift_px`` per axis, drawn from (seed, epoch, index)) and its target positions by the
    same amount in mm, so the network sees the stroke at more places in the cell.
    """

    def __init__(self, s: StrokeSet, norm: PoseNorm, *, shift_px: int = 0, seed: int = 0) -> None:
        from callibench.geometry import dct2_basis

        self.images, self.controls, self.durations = s.images, s.controls, s.durations
        self.norm, self.shift_px, self.seed = norm, shift_px, seed
        self.px = s.images.shape[-1]
        self.phi = dct2_basis(s.controls.shape[1], 32)

    def __len__(self) -> int:
        return len(self.images)

    def batch(self, indices: np.ndarray, epoch: int) -> dict[str, torch.Tensor]:
        imgs, ctr = [], []
        mm = CELL_MM / self.px
        for i in indices:
            im = self.images[i].astype(np.float32) / 255.0
            c = self.controls[i].copy()
            if self.shift_px > 0:
                dx, dy = np.random.default_rng([self.seed, epoch, int(i)]).integers(-self.shift_px, self.shift_px + 1, 2)
                im = _shift(im, int(dx), int(dy))
                c[:, 0] += dx * mm
                c[:, 1] -= dy * mm  # image rows run down, y up
            imgs.append(im)
            ctr.append(c)
        cn = self.norm.normalize(np.stack(ctr))
        alpha = np.einsum("mk,bmc->bkc", self.phi, cn)
        ld = (np.log(self.durations[indices]) - self.norm.log_dur_mean) / self.norm.log_dur_std
        f = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
        return {"image": f(np.stack(imgs)), "alpha": f(alpha), "controls_n": f(cn), "log_dur_n": f(ld)}


def _shift(im: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """Translate an image by (dx right, dy down) pixels, paper (0) filling the gap."""
    out = np.zeros_like(im)
    H, W = im.shape
    ys, yd = (slice(0, H - dy), slice(dy, H)) if dy >= 0 else (slice(-dy, H), slice(0, H + dy))
    xs, xd = (slice(0, W - dx), slice(dx, W)) if dx >= 0 else (slice(-dx, W), slice(0, W + dx))
    out[yd, xd] = im[ys, xs]
    return out


class FontStrokeData:
    """Stage III batches: input image, clean target at the render resolution, median points."""

    def __init__(self, s: FontStrokeSet) -> None:
        self.s = s

    def __len__(self) -> int:
        return len(self.s)

    def batch(self, indices: np.ndarray, epoch: int) -> dict[str, torch.Tensor]:
        f = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
        return {
            "image": f(self.s.images[indices] / 255.0),
            "target": f(self.s.targets[indices] / 255.0),
            "medians": f(self.s.medians[indices]),
        }


def stage2_loss(model: torch.nn.Module, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """L_act (eq. 8) of one batch."""
    return action_loss(model(batch["image"]), batch["alpha"], batch["controls_n"], batch["log_dur_n"])


def make_stage3_loss(surrogate: torch.nn.Module, render_px: int, lambda_mid: float, max_frames: int = 480):
    """L_weak (eq. 9) of one batch, through the frozen ``surrogate`` and the renderer at ``render_px``."""
    canvas = Canvas(CELL_MM, render_px)

    def loss(model: torch.nn.Module, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out = model(batch["image"])
        core = getattr(model, "module", model)
        controls, dur = core.decode(out)
        r = weak_loss(controls, dur, surrogate, batch["target"], batch["medians"], canvas,
                      lambda_mid=lambda_mid, max_frames=max_frames)
        return {"loss": r["loss"], "img": r["img"], "mid": r["mid"], "contact": r["contact"].mean()}

    return loss


def _fit(*args: Any, **kw: Any):
    from callibench.training import fit

    return fit(*args, **kw)


def _loop_config(st: dict[str, Any], device: str, seed: int, max_steps: int | None, progress: bool = True):
    from callibench.training import LoopConfig

    return LoopConfig(epochs=int(st["epochs"]), batch_size=int(st["batch_size"]), lr=float(st["lr"]),
                      weight_decay=float(st.get("weight_decay", 0.0)), seed=seed, device=device,
                      checkpoint_every=int(st.get("checkpoint_every", 50)), max_steps=max_steps, progress=progress)


def _code_version() -> str:
    from callibench.training import code_version

    return code_version()


def run_stage2(args: argparse.Namespace, conf: dict[str, Any], log) -> Path:
    st = conf["stage2"]
    mc = StrokeConfig.from_dict(conf["model"])
    data = build_synth_strokes(args.root, st.get("split", "train"), image_px=mc.image_px, max_logs=st.get("max_logs"),
                               max_strokes=st.get("max_strokes"), planned_n=args.planned_n, cache=args.cache,
                               progress=not args.quiet, log=log)
    log(f"stage II data: {len(data)} strokes from {data.sources['n_logs']} logs of {args.root} "
        f"split {data.sources['split']}; skipped {dict(data.skipped)}")
    if len(data) == 0:
        raise SystemExit(f"{args.root}: no usable strokes in split {st.get('split', 'train')!r}")
    norm = PoseNorm.fit(data.controls, data.durations)
    torch.manual_seed(args.seed)
    model = StrokePredictor(mc, norm)
    src = SynthStrokeData(data, norm, shift_px=int(st.get("shift_px", 0)), seed=args.seed)
    run_info = {"stage": 2, "model": mc.to_dict(), "normalization": norm.to_dict(), "settings": st, "data": data.sources}
    res = _fit(model, stage2_loss, src, _loop_config(st, args.device, args.seed, args.max_steps, not args.quiet), Path(args.run_dir) / f"stage2-{mc.name}",
               run_info=run_info, data_hash=data.sources["logs_hash"], command=args.command, log=log, log_every=1)
    out = Path(args.out) / f"stage2-{mc.name}"
    if res.finished:
        info = {"stage": 2, "data": data.sources, "skipped": dict(data.skipped), "settings": st, "command": args.command,
                "code_version": _code_version(), "steps": res.step, "train_rows": res.rows[-3:], "seed": args.seed}
        save_predictor(out, res.model, info)
        log(f"stage II weights -> {out}")
    return out


def run_stage3(args: argparse.Namespace, conf: dict[str, Any], log) -> Path:
    from callibench.forward.surrogate import load_checkpoint

    st = conf["stage3"]
    mc = StrokeConfig.from_dict(conf["model"])
    init = Path(args.init) if args.init else Path(args.out) / f"stage2-{mc.name}"
    model, init_cfg = load_predictor(init, expect=mc)
    model.train()
    surrogate_dir = Path(args.surrogate)
    surrogate, scfg = load_checkpoint(surrogate_dir)
    for p in surrogate.parameters():
        p.requires_grad_(False)
    surrogate.eval()
    train_chars, held_chars = font_character_pools(int(st["n_train_chars"]), int(st["n_held_chars"]), seed=int(st.get("pool_seed", 0)))
    data = build_font_strokes(train_chars, image_px=mc.image_px, render_px=int(st["render_px"]), seed=args.seed,
                              max_strokes=st.get("max_strokes"), pool_name="train")
    log(f"stage III data: {len(data)} font strokes of {len(train_chars)} non-test characters; skipped {dict(data.skipped)}")
    sources = dict(data.sources, chars="".join(train_chars), held_out_chars_hash=_hash("".join(held_chars)))
    run_info = {"stage": 3, "model": mc.to_dict(), "init": _rel(init), "surrogate": scfg.get("data_hash", ""),
                "settings": st, "data": {k: v for k, v in sources.items() if k != "chars"}}
    loss = make_stage3_loss(surrogate, int(st["render_px"]), float(st["lambda_mid"]), int(st.get("max_frames", 480)))
    torch.manual_seed(args.seed)
    res = _fit(model, loss, FontStrokeData(data), _loop_config(st, args.device, args.seed, args.max_steps, not args.quiet),
               Path(args.run_dir) / f"stage3-{mc.name}", run_info=run_info, data_hash=data.sources["chars_hash"],
               command=args.command, log=log, log_every=1)
    out = Path(args.out) / f"stage3-{mc.name}"
    if res.finished:
        info = {"stage": 3, "init": {"path": _rel(init), "data": init_cfg.get("data")}, "data": sources,
                "skipped": dict(data.skipped), "settings": st, "surrogate": {"path": _rel(surrogate_dir), "data_hash": scfg.get("data_hash")},
                "command": args.command, "code_version": _code_version(), "steps": res.step, "train_rows": res.rows[-3:], "seed": args.seed}
        save_predictor(out, res.model, info)
        log(f"stage III weights -> {out}")
    return out


def _rel(p: Path) -> str:
    """A path relative to the repository when it lies inside it (so committed configs hold no machine paths)."""
    repo = HERE.parent.parent
    try:
        return Path(p).resolve().relative_to(repo).as_posix()
    except ValueError:
        return str(p)


def _hash(s: str) -> str:
    import hashlib

    return hashlib.sha256(s.encode()).hexdigest()[:16]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m callibench.baselines.callimaster.train", description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="small", help="named config of baselines/callimaster/config.json (small | paper)")
    ap.add_argument("--stage", default="all", choices=["2", "3", "all"])
    ap.add_argument("--root", help="CalliTraj dataset root for Stage II (its train split)")
    ap.add_argument("--out", default=str(HERE / "weights"), help="folder of the final stage2-<config>/ and stage3-<config>/")
    ap.add_argument("--init", help="Stage III: start from this g_phi folder (default OUT/stage2-<config>)")
    ap.add_argument("--surrogate", default=None, help="frozen contact surrogate folder (default: the committed small one)")
    ap.add_argument("--cache", default=None, help="stroke render cache (default ~/.cache/callibench/callimaster)")
    ap.add_argument("--planned-n", type=int, default=None,
                    help="for a CalliTraj-synth root still being built: its --n, so the split is computed from the plan")
    add_runner_arguments(ap, max_steps_help="stop each stage after this many steps (resumable)")
    args = parse_runner_args(ap, argv)
    if args.surrogate is None:
        import callibench

        args.surrogate = str(Path(callibench.__file__).resolve().parent / "assets" / "surrogate" / "small")
    conf = load_settings(args.config)
    from callibench.training import line_logger

    log = line_logger(args.log)

    t0 = time.time()
    if args.stage in ("2", "all"):
        if not args.root:
            ap.error("--root is required for Stage II")
        run_stage2(args, conf, log)
        log(f"stage II done at {time.time() - t0:.0f} s")
    if args.stage in ("3", "all"):
        run_stage3(args, conf, log)
        log(f"stage III done at {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
