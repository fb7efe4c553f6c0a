"""Checks of the Baseline's output format (no trained weights needed).

    python -m callibench.baselines.baseline.checks ceiling --n 50 [--pseudo-cache DIR] [--cache DIR]

``ceiling``: the representation ceiling. The T = 384 path targets (:func:`.model.path_targets`) of
the first ``n`` characters of CalliMaster's Stage IV set (training characters, never a test one),
decoded with :func:`.model.to_centerline` and drawn under /m (:func:`callibench.protocols.render_centerline`),
against the font ink: IoU and clDice at coverage 0.5 with bootstrap intervals; beside it the font's
own dense medians (~0.5 mm spacing) drawn the same way. What a perfect Baseline could reach under /m
on clean font ink, and what the 384-point budget costs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

__all__ = ["ceiling", "main"]


def ceiling(chars: list[str], cache: Path | None = None, T: int = 384) -> dict[str, tuple[tuple[float, float, float], ...]]:
    """{"targets" | "medians": ((IoU mean, low, high), (clDice mean, low, high))} over ``chars``."""
    from callibench.canvas import DEFAULT_CANVAS
    from callibench.data.fontdata import load_character
    from callibench.metrics.image import cldice, iou
    from callibench.protocols import render_centerline
    from callibench.stats import bootstrap_ci

    from .model import to_centerline
    from .train import build_targets

    tg = build_targets(chars, T, cache=cache)
    vals: dict[str, tuple[list[float], list[float]]] = {"targets": ([], []), "medians": ([], [])}
    for i, ch in enumerate(chars):
        fc = load_character(ch, DEFAULT_CANVAS)
        cl = to_centerline(tg["xy"][i], tg["width"][i], tg["pen"][i], DEFAULT_CANVAS.size_mm)
        for name, c in (("targets", cl), ("medians", fc.centerline)):
            r = render_centerline(c, DEFAULT_CANVAS)
            vals[name][0].append(iou(r, fc.ink))
            vals[name][1].append(cldice(r, fc.ink))
    return {k: (bootstrap_ci(a), bootstrap_ci(b)) for k, (a, b) in vals.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m callibench.baselines.baseline.checks", description=__doc__.split("\n")[0])
    ap.add_argument("check", choices=["ceiling"])
    ap.add_argument("--n", type=int, default=50, help="characters (the first n of the Stage IV set)")
    ap.add_argument("--pseudo-cache", default=str(Path.home() / ".cache" / "callibench" / "callimaster"))
    ap.add_argument("--g-phi", default=None, help="g_phi of the cached Stage IV set (default: the committed stage3-small)")
    ap.add_argument("--cache", default=None, help="folder for the cached path targets")
    args = ap.parse_args(argv)
    from callibench.baselines.callimaster.pseudo import build_pseudo_set
    from callibench.baselines.callimaster.train_char import load_char_settings

    from .train import CALLIMASTER

    s4 = load_char_settings("small")["stage4"]
    ps = build_pseudo_set(int(s4["n_chars"]), image_px=128, g_phi_dir=Path(args.g_phi or CALLIMASTER / "weights" / "stage3-small"),
                          seed=0, cache=Path(args.pseudo_cache), progress=False, appearance=bool(s4.get("appearance", False)))
    res = ceiling(list(ps.chars[: args.n]), Path(args.cache) if args.cache else None)
    for name, (a, b) in res.items():
        print(f"{name}: n {args.n}, /m IoU {a[0]:.3f} [{a[1]:.3f}, {a[2]:.3f}], clDice {b[0]:.3f} [{b[1]:.3f}, {b[2]:.3f}]")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
