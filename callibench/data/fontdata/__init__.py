"""Character data: font characters with stroke masks, centerlines and stroke order
(hanzi-writer-data / Make Me a Hanzi, Arphic Public License), and the Regular, Running,
Cursive and Clerical script test sets (calligraphy fonts from @fontsource, OFL-1.1; Clerical
synthetic). See docs/font-data.md.

Public API::

    data_dir()                       the data directory ($CALLIBENCH_DATA or the user cache)
    prepare(...)                     fetch + verify + extract packages, build the test sets
    load_character(char) -> FontCharacter   masks (S, H, W), Centerline in mm, order
    load_script_set(script) -> [(id, char, image)]
    load_index(script=None) -> pandas.DataFrame
    test_characters() -> set of characters to keep out of training pools
    fit_image(image) / fit_scale_offset(...)  the 85%-of-cell fitting rule
    check_glyph(...)                 blank / tofu detector
    apply_appearance(image, seed)    seeded ink-on-paper appearance treatment (off by default)
    image_features(image) -> X       the predictor input [I, S, D], float32 (3, H, W)
"""

from __future__ import annotations

import os

from .appearance import DEFAULT_APPEARANCE, AppearanceConfig, AppearanceSample, apply_appearance, sample_appearance
from .features import D_NORM_FRACTION, image_features
from .fetch import PINS, FetchError, PackagePin, UnsafeArchiveError, data_dir, ensure_package, prepare_packages
from .fit import FILL, fit_contours_mm, fit_image, fit_scale_offset, ink_bbox_px
from .glyphs import FontSource, GlyphStatus, check_glyph, is_blank, looks_like_box, render_glyph, render_notdef
from .sets import (
    DEFAULT_SCRIPTS,
    DEFAULT_SET_SIZE,
    SetSource,
    build_default_sets,
    build_script_set,
    load_index,
    load_script_set,
    test_characters,
)
from .strokes import FontCharacter, load_character, median_inside_fraction, stroke_data_chars

__all__ = [
    "DEFAULT_APPEARANCE", "AppearanceConfig", "AppearanceSample", "apply_appearance", "sample_appearance",
    "D_NORM_FRACTION", "image_features",
    "PINS", "FetchError", "PackagePin", "UnsafeArchiveError", "data_dir", "ensure_package", "prepare_packages",
    "FILL", "fit_contours_mm", "fit_image", "fit_scale_offset", "ink_bbox_px",
    "FontSource", "GlyphStatus", "check_glyph", "is_blank", "looks_like_box", "render_glyph", "render_notdef",
    "DEFAULT_SCRIPTS", "DEFAULT_SET_SIZE", "SetSource", "build_default_sets", "build_script_set", "load_index",
    "load_script_set", "test_characters",
    "FontCharacter", "load_character", "median_inside_fraction", "stroke_data_chars",
    "prepare",
]


def prepare(
    data: str | os.PathLike[str] | None = None,
    *,
    from_dir: str | os.PathLike[str] | None = None,
    n: int = DEFAULT_SET_SIZE,
    seed: int = 0,
    sets: bool = True,
    progress: bool = True,
) -> dict:
    """Fetch, verify and extract every pinned package, then build the four default script
    sets of ``n`` characters. Idempotent: a second run finds everything in place and does
    nothing. Returns {"packages": {spec: rebuilt}, "sets": {script: metadata}}."""
    pk = prepare_packages(data, from_dir=from_dir, progress=progress)
    st = build_default_sets(n=n, seed=seed, data=data, progress=progress) if sets else {}
    return {"packages": pk, "sets": st}
