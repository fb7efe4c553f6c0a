"""`callibench simulate LOG.mcap --out ink.png` (registered by cli.py).

The command reads logs through :mod:`callibench.data`, so it lives in the CLI layer: the
simulator package (:mod:`callibench.sim`) imports nothing from callibench.data or the evaluation.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    """Add the top-level ``simulate`` subcommand."""
    p = groups["root"].add_parser(
        "simulate",
        help="render a CalliTraj log through the particle bristle simulator",
        description="Run the particle bristle simulator on the trajectory of a CalliTraj MCAP log and "
        "write the deposited ink as an 8-bit grayscale PNG (dark ink on light paper). The brush is "
        "the log's recorded BrushParams where it has them, else the default brush; the canvas is the log's.",
    )
    p.add_argument("log", type=Path, help="CalliTraj log (.mcap)")
    p.add_argument("--out", type=Path, required=True, help="output PNG of the simulated ink")
    p.add_argument("--seed", type=int, default=0, help="bristle-root sampling seed (default 0)")
    p.add_argument(
        "--brush",
        choices=("log", "default"),
        default="log",
        help="brush parameters: the log's metadata (falls back to the default brush if absent) or the default",
    )
    p.add_argument("--states", type=Path, default=None, help="also write contact states, chi and contours to this .npz")
    p.set_defaults(func=_simulate)


def _simulate(args: argparse.Namespace) -> int:
    import numpy as np
    from PIL import Image

    from .canvas import from_coverage
    from .data.mcap_io import read_sample
    from .sim.params import BrushParams
    from .sim.simulator import simulate

    if not args.log.exists():
        raise FileNotFoundError(f"{args.log}: no such log")
    sample = read_sample(args.log)
    params = BrushParams()
    if args.brush == "log" and sample.meta.brush:
        try:
            params = BrushParams.from_dict(sample.meta.brush)
        except (ValueError, TypeError) as e:
            print(f"callibench simulate: the log's brush is not a BrushParams ({e}); using the default brush", file=sys.stderr)
    t0 = time.perf_counter()
    res = simulate(sample.trajectory, params, sample.meta.canvas, seed=args.seed)
    elapsed = time.perf_counter() - t0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(from_coverage(res.ink), mode="L").save(args.out, format="PNG")
    if args.states is not None:
        np.savez_compressed(
            args.states,
            states=res.contact.to_array(),
            chi=res.chi,
            contours=res.contours,
            clamped=res.clamped,
            brush=str(params.to_dict()),
        )
    print(
        f"{args.log}: {len(sample.trajectory)} frames, {int(res.in_contact.sum())} in contact, "
        f"{res.n_clamped} clamped, {elapsed:.2f} s -> {args.out}"
    )
    return 0
