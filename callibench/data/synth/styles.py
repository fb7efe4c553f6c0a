"""CalliTraj-synth calligraphers: each one a documented distribution over style parameters.

A :class:`CalligrapherStyle` holds one :class:`Dist` (mean, spread, bounds) per habit. For
every character the writer draws one concrete :class:`Habits` from it, so a calligrapher
is consistent across characters but never writes two characters identically. Angles are
given in degrees here because they are habits people describe; :class:`Habits` converts
them to radians for the planner.

Conventions: tilt is the angle between the handle and the paper normal; the tilt azimuth
is the paper-plane direction (from +x, counter-clockwise) toward which the handle's top
leans: a right-handed writer's handle leans toward the lower right, about -45 deg. Twist is
the roll of the brush about its own handle axis.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

__all__ = ["Dist", "CalligrapherStyle", "Habits", "CALLIGRAPHERS", "SCRIPTS", "calligrapher", "draw_habits"]

SCRIPTS = ("regular", "running")


@dataclass(frozen=True)
class Dist:
    """A normal distribution N(mean, sd) truncated to [lo, hi] by clipping.

    Clipping (not rejection) keeps one rng draw per habit, so adding a habit never shifts
    the draws of the others.
    """

    mean: float
    sd: float
    lo: float = -math.inf
    hi: float = math.inf

    def draw(self, rng: np.random.Generator) -> float:
        """One draw, in the units of the habit."""
        return float(np.clip(self.mean + self.sd * rng.standard_normal(), self.lo, self.hi))


@dataclass(frozen=True)
class CalligrapherStyle:
    """The style distribution of one synthetic calligrapher (CalliTraj-synth).

    Attributes (each a Dist over the per-character value; units in brackets):
        name: calligrapher id used in file paths and splits.
        script: "regular" or "running".
        tilt_deg: handle tilt from vertical [deg].
        tilt_azimuth_deg: direction the handle's top leans, from +x [deg].
        azimuth_follow: fraction of the stroke's heading change that the lean direction
            follows (the wrist turning with the stroke) [-].
        twist_gain: roll about the handle per radian of heading change (twirling the
            brush through turns) [-].
        twist_bias_deg: constant roll of the brush about its handle [deg].
        weight: pressure habit, multiplier of the font's stroke width [-].
        speed_mm_s: writing speed along the stroke body [mm/s].
        entry_slow: speed at the stroke entry as a fraction of the body speed [-].
        entry_mm: length of the slow entry zone [mm].
        entry_back_mm: reverse entry: the tip touches down this far behind the stroke start
            and moves forward into it [mm].
        press_in_s: duration of the press-in gesture [s].
        corner_deg: turning angle (over +-1.5 mm of the median) that the writer treats as
            a turn and pauses at [deg].
        pause_s: dwell at a turn [s].
        exit_boost: speed at the stroke end as a multiple of the body speed [-].
        exit_flick_mm: the tip keeps moving this far along the stroke while it lifts [mm].
        lift_s: duration of the lift gesture [s].
        air_height_mm: peak height of the airborne arc between strokes [mm].
        air_speed_mm_s: mean horizontal speed in the air [mm/s].
        join_mm: Running only: strokes whose next start lies within this distance of the
            previous end are written without lifting [mm] (0 for Regular).
        link_depth_mm: Running only: press depth of the hairline link that joins two
            strokes [mm].
        brush_scale: world-brush size (root radius and bristle length) relative to the
            benchmark default [-].
    """

    name: str
    script: str
    tilt_deg: Dist
    tilt_azimuth_deg: Dist
    azimuth_follow: Dist
    twist_gain: Dist
    twist_bias_deg: Dist
    weight: Dist
    speed_mm_s: Dist
    entry_slow: Dist
    entry_mm: Dist
    entry_back_mm: Dist
    press_in_s: Dist
    corner_deg: Dist
    pause_s: Dist
    exit_boost: Dist
    exit_flick_mm: Dist
    lift_s: Dist
    air_height_mm: Dist
    air_speed_mm_s: Dist
    join_mm: Dist
    link_depth_mm: Dist
    brush_scale: Dist

    def __post_init__(self) -> None:
        if self.script not in SCRIPTS:
            raise ValueError(f"CalligrapherStyle.script must be one of {SCRIPTS}, got {self.script!r}")

    def table_row(self) -> dict[str, str]:
        """'mean ± sd' per habit, for the docs table."""
        out = {"name": self.name, "script": self.script}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, Dist):
                out[f.name] = f"{v.mean:g} ± {v.sd:g}"
        return out


@dataclass(frozen=True)
class Habits:
    """One character's concrete style, drawn from a CalligrapherStyle (radians, mm, s)."""

    tilt: float
    tilt_azimuth: float
    azimuth_follow: float
    twist_gain: float
    twist_bias: float
    weight: float
    speed_mm_s: float
    entry_slow: float
    entry_mm: float
    entry_back_mm: float
    press_in_s: float
    corner: float
    pause_s: float
    exit_boost: float
    exit_flick_mm: float
    lift_s: float
    air_height_mm: float
    air_speed_mm_s: float
    join_mm: float
    link_depth_mm: float
    brush_scale: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (radians as stored)."""
        return {k: round(float(v), 6) for k, v in asdict(self).items()}


_DEG = ("tilt_deg", "tilt_azimuth_deg", "twist_bias_deg", "corner_deg")


def draw_habits(style: CalligrapherStyle, rng: np.random.Generator) -> Habits:
    """Draw one character's habits from ``style`` (one rng draw per habit, in field order)."""
    kw: dict[str, float] = {}
    for f in fields(style):
        v = getattr(style, f.name)
        if not isinstance(v, Dist):
            continue
        x = v.draw(rng)
        if f.name in _DEG:
            kw[f.name[: -len("_deg")]] = math.radians(x)
        else:
            kw[f.name] = x
    return Habits(**kw)


def _regular(name: str, *, tilt: float, az: float, follow: float, twist: float, weight: float, speed: float,
             entry_back: float, pause: float, flick: float, air: float, scale: float, corner: float = 40.0) -> CalligrapherStyle:
    return CalligrapherStyle(
        name=name,
        script="regular",
        tilt_deg=Dist(tilt, 3.0, 0.0, 35.0),
        tilt_azimuth_deg=Dist(az, 10.0),
        azimuth_follow=Dist(follow, 0.05, 0.0, 0.8),
        twist_gain=Dist(twist, 0.05, -1.0, 1.0),
        twist_bias_deg=Dist(0.0, 10.0),
        weight=Dist(weight, 0.04, 0.8, 1.2),
        speed_mm_s=Dist(speed, 0.1 * speed, 15.0, 200.0),
        entry_slow=Dist(0.3, 0.05, 0.1, 0.6),
        entry_mm=Dist(3.0, 0.5, 1.0, 6.0),
        entry_back_mm=Dist(entry_back, 0.2, 0.0, 2.0),
        press_in_s=Dist(0.16, 0.03, 0.08, 0.3),
        corner_deg=Dist(corner, 4.0, 25.0, 70.0),
        pause_s=Dist(pause, 0.03, 0.0, 0.4),
        exit_boost=Dist(1.5, 0.15, 1.0, 2.5),
        exit_flick_mm=Dist(flick, 0.3, 0.0, 3.0),
        lift_s=Dist(0.12, 0.02, 0.06, 0.25),
        air_height_mm=Dist(air, 2.0, 10.2, 24.8),  # inside [10, 25] mm even between clock ticks
        air_speed_mm_s=Dist(120.0, 15.0, 60.0, 250.0),
        join_mm=Dist(0.0, 0.0, 0.0, 0.0),
        link_depth_mm=Dist(0.0, 0.0, 0.0, 0.0),
        brush_scale=Dist(scale, 0.02, 0.85, 1.15),
    )


def _running(name: str, *, tilt: float, az: float, follow: float, twist: float, weight: float, speed: float,
             join: float, air: float, scale: float, link: float = 0.5) -> CalligrapherStyle:
    return CalligrapherStyle(
        name=name,
        script="running",
        tilt_deg=Dist(tilt, 4.0, 0.0, 40.0),
        tilt_azimuth_deg=Dist(az, 12.0),
        azimuth_follow=Dist(follow, 0.06, 0.0, 0.9),
        twist_gain=Dist(twist, 0.08, -1.0, 1.0),
        twist_bias_deg=Dist(0.0, 15.0),
        weight=Dist(weight, 0.05, 0.8, 1.2),
        speed_mm_s=Dist(speed, 0.12 * speed, 20.0, 260.0),
        entry_slow=Dist(0.5, 0.08, 0.2, 0.8),
        entry_mm=Dist(2.0, 0.4, 0.8, 4.0),
        entry_back_mm=Dist(0.3, 0.15, 0.0, 1.0),
        press_in_s=Dist(0.1, 0.02, 0.06, 0.2),
        corner_deg=Dist(55.0, 5.0, 30.0, 80.0),
        pause_s=Dist(0.04, 0.02, 0.0, 0.15),
        exit_boost=Dist(1.9, 0.2, 1.2, 3.0),
        exit_flick_mm=Dist(1.2, 0.3, 0.0, 3.0),
        lift_s=Dist(0.08, 0.015, 0.05, 0.15),
        air_height_mm=Dist(air, 1.5, 4.0, 14.0),
        air_speed_mm_s=Dist(160.0, 20.0, 80.0, 300.0),
        join_mm=Dist(join, 2.0, 4.0, 30.0),
        link_depth_mm=Dist(link, 0.1, 0.3, 0.9),
        brush_scale=Dist(scale, 0.02, 0.85, 1.15),
    )


# Twelve-plus writers spanning the habits that matter for the Fig. 1 effect (tilt, lean
# direction, twirl) and for the image (weight, brush size), at speeds reported for brush
# writing (tens of mm/s). Names are ids, not people.
CALLIGRAPHERS: tuple[CalligrapherStyle, ...] = (
    _regular("synth-reg01", tilt=8.0, az=-45.0, follow=0.1, twist=0.1, weight=1.0, speed=45.0,
             entry_back=0.8, pause=0.12, flick=0.8, air=14.0, scale=1.0),
    _regular("synth-reg02", tilt=18.0, az=-60.0, follow=0.3, twist=0.3, weight=1.08, speed=35.0,
             entry_back=1.2, pause=0.2, flick=0.5, air=20.0, scale=1.05),
    _regular("synth-reg03", tilt=4.0, az=-30.0, follow=0.05, twist=0.0, weight=0.95, speed=55.0,
             entry_back=0.4, pause=0.08, flick=1.0, air=12.0, scale=0.95),
    _regular("synth-reg04", tilt=25.0, az=-80.0, follow=0.2, twist=-0.2, weight=1.0, speed=40.0,
             entry_back=1.0, pause=0.15, flick=0.6, air=17.0, scale=1.0, corner=35.0),
    _regular("synth-reg05", tilt=12.0, az=-20.0, follow=0.45, twist=0.5, weight=1.12, speed=30.0,
             entry_back=1.5, pause=0.25, flick=0.4, air=22.0, scale=1.08),
    _regular("synth-reg06", tilt=15.0, az=-110.0, follow=0.15, twist=0.15, weight=0.9, speed=60.0,
             entry_back=0.6, pause=0.1, flick=1.2, air=11.5, scale=0.92),
    _regular("synth-reg07", tilt=20.0, az=-45.0, follow=0.6, twist=0.7, weight=1.04, speed=38.0,
             entry_back=0.9, pause=0.18, flick=0.7, air=16.0, scale=1.02, corner=45.0),
    _running("synth-run01", tilt=14.0, az=-50.0, follow=0.3, twist=0.3, weight=0.95, speed=80.0,
             join=14.0, air=8.0, scale=1.0),
    _running("synth-run02", tilt=22.0, az=-70.0, follow=0.5, twist=0.5, weight=1.0, speed=70.0,
             join=18.0, air=9.0, scale=1.04),
    _running("synth-run03", tilt=8.0, az=-35.0, follow=0.2, twist=0.1, weight=0.9, speed=95.0,
             join=12.0, air=6.5, scale=0.96),
    _running("synth-run04", tilt=28.0, az=-90.0, follow=0.4, twist=-0.3, weight=1.05, speed=65.0,
             join=20.0, air=10.0, scale=1.06, link=0.6),
    _running("synth-run05", tilt=16.0, az=-25.0, follow=0.7, twist=0.8, weight=0.92, speed=110.0,
             join=16.0, air=7.0, scale=0.94, link=0.4),
    _running("synth-run06", tilt=5.0, az=-55.0, follow=0.35, twist=0.4, weight=1.0, speed=55.0,
             join=22.0, air=11.5, scale=1.0),
)

_BY_NAME = {c.name: c for c in CALLIGRAPHERS}


def calligrapher(name: str) -> CalligrapherStyle:
    """The CalliTraj-synth calligrapher called ``name``."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise KeyError(f"no CalliTraj-synth calligrapher {name!r}; known: {sorted(_BY_NAME)}") from None
