"""CalliTraj-synth v2 world-gap settings: which sources of the sim-to-real gap a build turns on.

=============  ==================  ===========================  ===================
setting        brush               ink and paper                measurement
=============  ==================  ===========================  ===================
``none``       particle (default)  v1 (the simulator's ink)     exact
``brush``      footprint           v1 (union, never runs dry)   exact
``ink``        particle (default)  load, streaks, fibre spread  exact
``measurement`` particle (default) v1                           mocap noise, latency, registration
``all``        footprint           load, streaks, fibre spread  mocap noise, latency, registration
=============  ==================  ===========================  ===================

``none`` is the control: the evaluator's own brush writes the scans. Each of ``brush``,
``ink`` and ``measurement`` adds one source to it.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["WORLD_GAPS", "DEFAULT_WORLD_GAP", "WorldSetup", "world_setup"]

WORLD_GAPS = ("none", "brush", "ink", "measurement", "all")
DEFAULT_WORLD_GAP = "all"


@dataclass(frozen=True)
class WorldSetup:
    """One world-gap setting: ``footprint_brush`` (else the particle control brush),
    ``world_ink`` (load, streaks and fibre spread; else v1 ink), ``measured`` (mocap errors;
    else the recorded trajectory is the true one)."""

    name: str
    footprint_brush: bool
    world_ink: bool
    measured: bool


def world_setup(name: str) -> WorldSetup:
    """The :class:`WorldSetup` of setting ``name``; ValueError naming the choices otherwise."""
    if name not in WORLD_GAPS:
        raise ValueError(f"unknown world gap {name!r}: choose one of {', '.join(WORLD_GAPS)}")
    return WorldSetup(name, footprint_brush=name in ("brush", "all"), world_ink=name in ("ink", "all"),
                      measured=name in ("measurement", "all"))
