"""Table IV's ink: what the arm executed, written in the CalliTraj-synth v2 world.

The robot protocol (version 2) does not render the executed tip path with the /s particle
simulator (which stays what scores /s): the path is inked by the world that writes the
CalliTraj-synth v2 scans (:func:`callibench.data.synth.world_ink`: the footprint brush with its
lagging tip, the finite ink load with dry-brush stripes, the sheet's fibre spread, bleed,
paper texture and scanner), so a replay is a test of writing with a brush that is not the
evaluator's.

Whose brush and ink (:func:`world_writer`):

* a sample of a CalliTraj-synth v2 root (``synth.json`` of generator ``callibench.synth 2.*``):
  its own calligrapher, with the brush and ink drawn from the root's seed, i.e. the brush its
  scan was written with (whatever the root's ``--world-gap``: the robot always writes in the
  full world);
* every other sample (the script sets, the demo root, own images, real logs): one fixed, named
  world calligrapher, :data:`SCRIPT_SET_CALLIGRAPHER` (``"world-script-sets"``) with seed 0.

The sheet (paper, fibre spread, scanner noise) is a fresh one per sample and seed,
:func:`sheet_seed`. Units: mm, s; images are coverage float32 (H, W) in [0, 1], 1 = ink.
"""

from __future__ import annotations

import json
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..canvas import Canvas
from ..data.synth.world.api import SCRIPT_SET_CALLIGRAPHER
from ..trajectory import Trajectory

__all__ = ["WORLD_INK_VERSION", "SCRIPT_SET_CALLIGRAPHER", "RobotWorld", "root_world_seed", "world_writer",
           "sheet_seed", "ink_executed"]

WORLD_INK_VERSION = "1"  # bump when what the robot's ink is made of changes


@dataclass(frozen=True)
class RobotWorld:
    """How the robot protocol inks an executed path (recorded in its settings).

    Attributes:
        fixed_writer: the world calligrapher of samples that are not from a CalliTraj-synth v2 root.
        fixed_seed: the dataset seed its brush and ink are drawn with.
    """

    fixed_writer: str = SCRIPT_SET_CALLIGRAPHER
    fixed_seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready settings (what the robot rows' ``protocol_settings["ink"]`` holds)."""
        from ..data.synth import GENERATOR_VERSION

        return {
            "model": "CalliTraj-synth v2 world: footprint brush, ink load and dry-brush streaks, fibre spread, "
                     "bleed, paper texture, scanner",
            "version": WORLD_INK_VERSION,
            "generator_version": GENERATOR_VERSION,
            "writer": "the sample's calligrapher on a CalliTraj-synth v2 root (brush and ink drawn with the root's "
                      f"seed); otherwise {self.fixed_writer!r} with seed {self.fixed_seed}",
            "sheet_seed": "crc32('robot-sheet:<seed>:<sample id>')",
        }


def root_world_seed(root: str | Path | None) -> int | None:
    """The dataset seed of a CalliTraj-synth v2 root (its ``synth.json``), None for any other data."""
    if root is None:
        return None
    p = Path(root) / "synth.json"
    try:
        info = json.loads(p.read_text("utf-8"))
    except (OSError, ValueError):
        return None
    gen = str(info.get("generator", ""))
    if not gen.startswith("callibench.synth 2") or not isinstance(info.get("seed"), int):
        return None
    return int(info["seed"])


def world_writer(meta: dict[str, Any], root_seed: int | None, world: RobotWorld = RobotWorld()) -> tuple[str, int]:
    """(calligrapher, dataset seed) whose world brush and ink write a sample (module docstring)."""
    who = meta.get("calligrapher")
    if root_seed is not None and isinstance(who, str) and who:
        return who, int(root_seed)
    return world.fixed_writer, int(world.fixed_seed)


def sheet_seed(seed: int, sample_id: str) -> int:
    """The sheet of one replay: CRC-32 of ``"robot-sheet:<seed>:<sample id>"``."""
    return zlib.crc32(f"robot-sheet:{int(seed)}:{sample_id}".encode("utf-8"))


def ink_executed(executed: Trajectory, meta: dict[str, Any], sample_id: str, canvas: Canvas, seed: int,
                 root_seed: int | None, world: RobotWorld = RobotWorld()) -> tuple[np.ndarray, dict[str, Any]]:
    """The scan of what the arm wrote: ``executed`` (paper frame, mm, s, xyzw, control-rate grid) inked
    in the world. Returns (coverage (H, W) float32, {"world_calligrapher", "world_seed", "sheet_seed"})."""
    from ..data.synth import world_ink

    who, ds = world_writer(meta, root_seed, world)
    sheet = sheet_seed(seed, sample_id)
    img = world_ink(executed, who, canvas, sheet, dataset_seed=ds)
    return img, {"world_calligrapher": who, "world_seed": ds, "sheet_seed": sheet}
