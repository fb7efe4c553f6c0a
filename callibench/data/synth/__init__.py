"""CalliTraj-synth: synthetic calligraphers writing 6-DoF brush trajectories in the CalliTraj
MCAP profile, with scans rendered by a "world" brush and ink model (docs/synth.md).

Public API::

    from callibench.data.synth import CALLIGRAPHERS, SynthConfig, plan_dataset, synth_sample, build_dataset
    sample, stats = synth_sample(SampleSpec(0, "synth-reg01", "永"))
    build_dataset("data/callitraj-synth", n=1000, cfg=SynthConfig(seed=0), workers=2)

Everything it writes carries ``synthetic = true`` and ``generator = "callibench.synth <version>"``.
"""

from .build import (
    DATASET_LABEL,
    GENERATOR,
    GENERATOR_VERSION,
    SampleSpec,
    SynthConfig,
    build_dataset,
    candidate_characters,
    distance_to_polyline,
    measure_widths,
    plan_dataset,
    synth_sample,
    write_character,
)
from .calib import Calibration, calibrate
from .geometry import lean_quat
from .styles import CALLIGRAPHERS, CalligrapherStyle, Dist, Habits, calligrapher, draw_habits
from .world import ScanParams, draw_scan_params, render_scan, world_brush
from .writer import CharacterPlan, StrokeGeometry, centerline_strokes, detect_corners, plan_character, stroke_geometry

__all__ = [
    "DATASET_LABEL", "GENERATOR", "GENERATOR_VERSION", "SampleSpec", "SynthConfig", "build_dataset",
    "candidate_characters", "distance_to_polyline", "measure_widths", "plan_dataset", "synth_sample", "write_character",
    "Calibration", "calibrate", "lean_quat",
    "CALLIGRAPHERS", "CalligrapherStyle", "Dist", "Habits", "calligrapher", "draw_habits",
    "ScanParams", "draw_scan_params", "render_scan", "world_brush",
    "CharacterPlan", "StrokeGeometry", "centerline_strokes", "detect_corners", "plan_character", "stroke_geometry",
]
