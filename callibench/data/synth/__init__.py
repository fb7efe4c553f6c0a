"""CalliTraj-synth: synthetic calligraphers writing 6-DoF brush trajectories in the CalliTraj
MCAP profile, with scans rendered by a "world" brush and ink model (docs/synth.md).

Public API::

    from callibench.data.synth import CALLIGRAPHERS, SynthConfig, plan_dataset, synth_sample, build_dataset
    sample, stats = synth_sample(SampleSpec(0, "synth-reg01", "永"))
    build_dataset("data/callitraj-synth", n=1000, cfg=SynthConfig(seed=0, world_gap="all"), workers=2)
    true = read_true_trajectory("ROOT/logs/synth-reg01/....mcap")   # v2 only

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
    synth_log,
    synth_sample,
    world_for,
    dataset_version,
    SynthLog,
    TRUE_POSE_TOPIC,
    WorldRender,
    WorldSim,
    write_character,
)
from .calib import Calibration, calibrate
from .geometry import lean_quat
from .styles import CALLIGRAPHERS, CalligrapherStyle, Dist, Habits, calligrapher, draw_habits
from .truth import read_measurement, read_true_trajectory
from .world import (
    DEFAULT_WORLD_GAP,
    WORLD_GAPS,
    FootprintBrush,
    ScanParams,
    draw_footprint_brush,
    draw_scan_params,
    footprints,
    render_scan,
    world_brush,
    world_setup,
)
from .world.api import world_ink
from .writer import CharacterPlan, StrokeGeometry, centerline_strokes, detect_corners, plan_character, stroke_geometry

__all__ = [
    "DATASET_LABEL", "GENERATOR", "GENERATOR_VERSION", "SampleSpec", "SynthConfig", "build_dataset",
    "candidate_characters", "distance_to_polyline", "measure_widths", "plan_dataset", "synth_sample", "write_character",
    "synth_log", "world_for", "dataset_version", "SynthLog", "TRUE_POSE_TOPIC", "WorldRender", "WorldSim",
    "read_measurement", "read_true_trajectory", "world_ink",
    "DEFAULT_WORLD_GAP", "WORLD_GAPS", "FootprintBrush", "draw_footprint_brush", "footprints", "world_setup",
    "Calibration", "calibrate", "lean_quat",
    "CALLIGRAPHERS", "CalligrapherStyle", "Dist", "Habits", "calligrapher", "draw_habits",
    "ScanParams", "draw_scan_params", "render_scan", "world_brush",
    "CharacterPlan", "StrokeGeometry", "centerline_strokes", "detect_corners", "plan_character", "stroke_geometry",
]
