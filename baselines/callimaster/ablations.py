"""CalliMaster's Table V ablations: one ingredient removed at a time, same code, budget and seeds.

Registered names (``callibench.methods.BASELINES``, ``"callimaster:ablations:<Class>"``):

* ``callimaster-nopt`` (:class:`CallimasterNoPTMethod`, "w/o post-training"): no Stage V. This is
  exactly ``callimaster-stage4`` (:class:`.method.CallimasterStage4Method`, the committed
  ``weights/char-stage4-<CONFIG_NAME>``) under the Table V name: nothing is retrained, its predictions are
  ``callimaster-stage4``'s. Missing Stage IV weights raise FileNotFoundError (no fallback).
* ``callimaster-nomi`` (:class:`CallimasterNoMIMethod`, "w/o multi-input"): the registered config
  (``CONFIG_NAME`` of method.py: ``small-anchored`` from method version 2)
  with ``inputs = "i"`` (ink channel only, no skeleton S and distance field D), MAE, Stage IV and
  Stage V all retrained with that switch (config name ``<CONFIG_NAME>-nomi``). A 6-DoF method.
* ``callimaster-no6dof`` (:class:`CallimasterNo6DoFMethod`, "w/o 6-DoF"): the registered config with
  ``output = "centerline"``: f_theta's u head predicts the 3 position channels only (x, y and the
  tip height z; no orientation, the brush is upright), trained through Stage IV and Stage V like
  ``callimaster`` (config ``<CONFIG_NAME>-no6dof``; its MAE encoder is the base's, the committed ``char-mae-small``,
  since MAE pretraining does not involve the output head). It is a **centerline method**: the
  runs of contact probability > 0.5 become strokes in order, xy scaled from the 80 mm cell to the
  canvas, and the width at each point is the ``sim`` calibration read backwards at the predicted
  height (:func:`depth_to_width`: the width whose calibrated press depth is z; heights above the
  first-contact knot give the first knot's width). Under /s the protocol turns the widths back
  into depths through the calibration it is run with, so with ``sim`` the brush presses about as
  deep as the network said (exactly, inside the map's strictly monotone range); with
  ``callirewrite`` it presses as that map says for those widths. The pseudo-action labels carry
  no widths, which is why the width comes from the predicted depth rather than its own head.

A variant whose weights are absent fails in ``setup`` with FileNotFoundError naming the
training command (:func:`train_command`), never falling back to other weights.

Training (CLI, resumable like ``train_char``; the stages are ``train_char``'s own functions):

    python -m callibench.baselines.callimaster.ablations --variant nomi --stage all \\
        --synth-root /work/data/callitraj-synth-n1000-seed0-v2.0 --run-dir RUNS [--cache DIR]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from callibench.canvas import Canvas
from callibench.trajectory import Centerline

from .method import CELL_MM, CONFIG_NAME, METHOD_VERSION, CallimasterMethod, CallimasterStage4Method, _weights_hash, check_image

__all__ = [
    "VARIANTS",
    "variant_settings",
    "train_command",
    "depth_to_width",
    "CallimasterNoPTMethod",
    "CallimasterNoMIMethod",
    "CallimasterNo6DoFMethod",
    "main",
]

HERE = Path(__file__).resolve().parent
# variant -> CharConfig fields changed from the small config (the one ingredient removed)
VARIANTS: dict[str, dict[str, str]] = {"nomi": {"inputs": "i"}, "no6dof": {"output": "centerline"}}


def variant_settings(variant: str, base: str = CONFIG_NAME) -> dict[str, Any]:
    """``train_char``'s settings of config ``base`` with the variant's model switch and the name
    ``<base>-<variant>`` (everything else, budgets and seeds included, unchanged). ``"mae_from"``
    names the MAE the variant starts from: ``base``'s (its own ``mae_from`` or ``base``) when the
    variant keeps the encoder's inputs; when it changes them there is none: the variant's own MAE
    is trained (``char-mae-<base>-<variant>``)."""
    from .train_char import load_char_settings, mae_source

    if variant not in VARIANTS:
        raise ValueError(f"unknown ablation variant {variant!r}; have {sorted(VARIANTS)}")
    conf = {k: (dict(v) if isinstance(v, dict) else v) for k, v in load_char_settings(base).items()}
    same_inputs = "inputs" not in VARIANTS[variant]
    src = mae_source(conf)
    conf["model"] = {**conf["model"], **VARIANTS[variant], "name": f"{base}-{variant}"}
    conf.pop("mae_from", None)
    if same_inputs:
        conf["mae_from"] = src
    return conf


def train_command(variant: str) -> str:
    """The command that trains ``variant``'s small checkpoints (MAE -> Stage IV -> Stage V)."""
    return (f"python -m callibench.baselines.callimaster.ablations --variant {variant} --stage all "
            "--synth-root /work/data/callitraj-synth-n1000-seed0-v2.0 --run-dir RUN_DIR (see baselines/callimaster/ablations.py)")


class CallimasterNoPTMethod(CallimasterStage4Method):
    """Table V "w/o post-training": the Stage IV weights (= ``callimaster-stage4``) under the Table V name."""

    name = "callimaster-nopt"


class _Variant(CallimasterMethod):
    """A retrained small-config variant (``variant``): Stage V weights of ``char-stage5-small-<variant>``, no fallback."""

    variant = ""

    def __init__(self, weights: str | Path | None = None) -> None:
        conf = variant_settings(self.variant)
        self.expect_dict = conf["model"]
        name = conf["model"]["name"]
        if weights is not None:
            self.weights_path, self.tag = Path(weights), "custom"
        else:
            self.weights_path, self.tag = HERE / "weights" / f"char-stage5-{name}", f"stage5-{self.variant}"
        have = (self.weights_path / "model.safetensors").is_file()
        self.version = f"{METHOD_VERSION}+{self.tag}.{_weights_hash(self.weights_path) if have else 'missing'}"
        self.net = None
        self.device = "cpu"
        self.last_info = {}

    def setup(self, device: str = "cpu") -> None:
        """Load the variant's weights; FileNotFoundError naming the training command when absent."""
        if self.net is None and not (self.weights_path / "model.safetensors").is_file():
            raise FileNotFoundError(f"{self.name}: no trained weights at {self.weights_path}; train them with "
                                    f"{train_command(self.variant)}")
        super().setup(device)


class CallimasterNoMIMethod(_Variant):
    """Table V "w/o multi-input": X = I only (``inputs = "i"``), a 6-DoF trajectory as ``callimaster``."""

    name = "callimaster-nomi"
    variant = "nomi"


def depth_to_width(z_mm: np.ndarray, calibration: str = "sim") -> np.ndarray:
    """The calibration read backwards: for tip heights z (mm, < 0 pressed), the width (mm) whose
    calibrated height is z (piecewise-linear between the knots; above the highest knot the first
    width, below the deepest the last). Any shape."""
    from callibench.protocols import load_calibration

    cal = load_calibration(calibration)
    w, z = np.asarray(cal.width_mm, float), np.asarray(cal.z_mm, float)
    return np.interp(np.asarray(z_mm, float), z[::-1], w[::-1])


class CallimasterNo6DoFMethod(_Variant):
    """Table V "w/o 6-DoF": positions only (``output = "centerline"``) -> a Centerline (module docstring)."""

    name = "callimaster-no6dof"
    variant = "no6dof"
    output = "centerline"

    def predict(self, image: np.ndarray, canvas: Canvas, *, sample_id: str) -> Centerline:
        """Centerline (mm, widths mm) of ``image`` (H, W) coverage; ValueError (a recorded failure) on bad
        input, no ink, non-finite outputs or no contact point."""
        import torch

        from .character import prepare_input

        img = check_image(image, canvas)
        if self.net is None:
            self.setup(self.device)
        X = prepare_input(img, self.net.config)
        if not X[0].any():
            raise ValueError(f"{self.name}: no ink in the image (no pixel reaches coverage 0.5 at {self.net.config.image_px} px)")
        with torch.no_grad():
            xyz, _, cp, _ = (v[0].double().cpu().numpy() for v in self.net.decode(self.net(torch.from_numpy(X)[None].to(self.device))))
        if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(cp))):
            raise ValueError(f"{self.name}: the network produced non-finite values (NaN or inf); no prediction is returned")
        down = np.concatenate([[False], cp > 0.5, [False]])
        edges = np.flatnonzero(np.diff(down.astype(np.int8)))
        width = depth_to_width(xyz[:, 2])
        s = canvas.size_mm / CELL_MM
        strokes = [xyz[a:b, :2] * s for a, b in zip(edges[::2], edges[1::2])]
        widths = [width[a:b] * s for a, b in zip(edges[::2], edges[1::2])]
        if not strokes:
            raise ValueError(f"{self.name}: the network predicts no contact anywhere (no stroke); no prediction is returned")
        self.last_info = {"contact_fraction": float((cp > 0.5).mean()), "weights": self.tag}
        return Centerline(strokes, widths)


# --------------------------------------------------------------------------- training CLI


def main(argv: list[str] | None = None) -> int:
    """Train a variant's stages with ``train_char``'s functions and the variant's settings (see module docstring)."""
    from callibench.training import add_runner_arguments, line_logger, parse_runner_args

    from .character import CharConfig
    from .train_char import run_mae, run_stages_iv_v

    ap = argparse.ArgumentParser(prog="python -m callibench.baselines.callimaster.ablations", description=__doc__.split("\n")[0])
    ap.add_argument("--variant", required=True, choices=sorted(VARIANTS))
    ap.add_argument("--base", default=CONFIG_NAME, help=f"character config the variant removes one ingredient from (default {CONFIG_NAME}, the registered callimaster's)")
    ap.add_argument("--stage", default="all", choices=["mae", "4", "5", "all"])
    ap.add_argument("--synth-root", default=None, help="CalliTraj-synth root whose train scans join the unlabeled set")
    ap.add_argument("--out", default=str(HERE / "weights"), help="folder of char-{mae,stage4,stage5}-small-<variant>/")
    ap.add_argument("--cache", default=None, help="folder of the cached unlabeled / pseudo-action sets (default ~/.cache/callibench/callimaster)")
    ap.add_argument("--g-phi", default=str(HERE / "weights" / "stage3-small"), help="g_phi checkpoint for the pseudo-actions")
    ap.add_argument("--surrogate", default=None, help="frozen contact surrogate folder (default: the committed small one)")
    add_runner_arguments(ap, max_steps_help="stop each stage after this many steps (resumable)")
    args = parse_runner_args(ap, argv)
    args.no_mae = False
    if args.cache is None:
        args.cache = str(Path.home() / ".cache" / "callibench" / "callimaster")
    if args.surrogate is None:
        import callibench

        args.surrogate = str(Path(callibench.__file__).resolve().parent / "assets" / "surrogate" / "small")
    conf = variant_settings(args.variant, args.base)
    mc = CharConfig.from_dict(conf["model"])
    log = line_logger(args.log)
    t0 = time.time()
    if args.stage in ("mae", "all"):
        if conf.get("mae_from"):  # MAE never sees the output head: Stage IV starts from the base config's MAE
            src = Path(args.out) / f"char-mae-{conf['mae_from']}"
            if not (src / "model.safetensors").is_file():
                raise FileNotFoundError(f"{src}: this MAE encoder is needed first (train_char --stage mae)")
            log(f"MAE: reusing {src} (MAE does not involve the decoder or output heads)")
        else:
            run_mae(args, conf, log)
        log(f"MAE done at {time.time() - t0:.0f} s")
    run_stages_iv_v(args, conf, log, t0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
