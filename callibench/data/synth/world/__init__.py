"""CalliTraj-synth's world: what writes the scans and what the rig records.

v2 (``callibench.synth 2.0``):

* :mod:`.footprint`: the world brush, a footprint-level deformable teardrop (not particles);
* :mod:`.ink`: finite ink load, dry-brush streaks;
* :mod:`.scan`: fibre spread, then v1's bleed, paper texture and scanner;
* :mod:`.measure`: motion-capture noise, latency and registration error;
* :mod:`.gap`: the ``--world-gap`` settings;
* :mod:`.particle`: the control, the evaluator's particle brush (the only module here that
  runs ``callibench.sim``), and v1's jittered brush;
* :mod:`.api`: :func:`world_ink` for callers outside the builder (robot replay).
"""

from .footprint import FootprintBrush, Footprints, draw_footprint_brush, footprints
from .gap import DEFAULT_WORLD_GAP, WORLD_GAPS, WorldSetup, world_setup
from .ink import InkParams, deposit, draw_ink_params
from .measure import MeasurementParams, draw_measurement_params, exact_measurement, record
from .particle import WORLD_BRISTLES, WORLD_PARTICLES, control_brush, world_brush
from .scan import SUPERSAMPLE, PaperParams, ScanParams, diffuse_along_fibres, draw_paper_params, draw_scan_params, render_scan

__all__ = [
    "FootprintBrush", "Footprints", "draw_footprint_brush", "footprints",
    "DEFAULT_WORLD_GAP", "WORLD_GAPS", "WorldSetup", "world_setup",
    "InkParams", "deposit", "draw_ink_params",
    "MeasurementParams", "draw_measurement_params", "exact_measurement", "record",
    "WORLD_BRISTLES", "WORLD_PARTICLES", "control_brush", "world_brush",
    "SUPERSAMPLE", "PaperParams", "ScanParams", "diffuse_along_fibres", "draw_paper_params", "draw_scan_params", "render_scan",
]
