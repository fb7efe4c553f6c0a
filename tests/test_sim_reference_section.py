"""The frozen reference cross-section (``callibench.sim.reference_section``) against today's
fast section path.

The reference engine computes footprints with a frozen copy of the code of the issue-15
start, so that section speed-ups no longer speed up the benchmarks' "old" path. The copy
must give the same bits as today's path (the fast outline resampled frame by frame), share
no code with it, and be what ``engine="reference"`` runs.
"""

from __future__ import annotations

import ast
import inspect

import numpy as np
import pytest

from callibench.contact import canonicalize_contour, canonicalize_contours
from callibench.sim import BrushParams, kernels, make_brush, prepare_poses, reference_section, simulate
from callibench.sim.reference import run_particles_reference
from callibench.sim.section import footprint_contours, footprint_outline

from test_sim_fast import CANVAS, MEDIUM, SCENES
from test_sim_kernels import _polygons

PRM = BrushParams()


def _clouds() -> list[np.ndarray]:
    """Random contact clouds: blobs, two pieces (hull or larger piece), one or two cells, and a
    wide footprint (the coarser grid beyond 400 cells)."""
    rng = np.random.default_rng(7)
    xys = []
    for i in range(48):
        n = int(rng.integers(1, 500))
        kind = i % 4
        if kind == 0:
            xy = rng.normal(0, 1.5, (n, 2)) + rng.uniform(-50, 50, 2)
        elif kind == 1:
            xy = np.concatenate([rng.normal(0, 0.5, (n, 2)), rng.normal(rng.uniform(1, 4), 0.5, (n, 2))])
        elif kind == 2:
            xy = rng.uniform(0, 0.05, (n, 2))
        else:
            xy = rng.uniform(0, 40.0, (n, 2))
        xys.append(xy.astype(np.float32))
    return xys


def _scene_clouds(scene: str, prm: BrushParams) -> list[np.ndarray]:
    """The contact particles (n, 2) float32 of every frame with a footprint, from the reference loop."""
    tr = SCENES[scene]()
    geo = make_brush(prm, 3)
    pos, R, _, vhat = prepare_poses(tr, prm)
    _, xy, _, _ = run_particles_reference(geo, pos[None], R[None], vhat[None], np.array([len(tr) - 1]), False)
    return [c for c in xy[0] if len(c) >= prm.min_contact_particles]


def test_the_frozen_module_shares_no_code_with_the_fast_path() -> None:
    tree = ast.parse(inspect.getsource(reference_section))
    imported = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            imported += [(node.module, a.name) for a in node.names]
        elif isinstance(node, ast.Import):
            imported += [(a.name, None) for a in node.names]
    mods = {m for m, _ in imported}
    assert "section" not in mods and "kernels" not in mods and "numba" not in mods
    # From the contact layout only the constant; the layout itself is the frozen copy.
    assert [n for m, n in imported if m == "contact"] == ["N_POINTS"]
    assert reference_section.canonicalize_contour is not canonicalize_contour


@pytest.mark.parametrize("compiled", [True, False], ids=["numba", "numpy"])
def test_frozen_contours_are_the_fast_outlines_resampled_bit_for_bit(compiled: bool, monkeypatch) -> None:
    if compiled and not kernels.AVAILABLE:
        pytest.skip("numba not installed (or CALLIBENCH_NUMBA=0)")
    monkeypatch.setattr(kernels, "AVAILABLE", compiled)
    xys = _clouds() + _scene_clouds("deep_tilted", MEDIUM)[::4] + _scene_clouds("press", MEDIUM)[::8]
    frozen = np.stack([reference_section.footprint_contour(x, PRM) for x in xys])
    today = np.stack([canonicalize_contour(footprint_outline(x, PRM)) for x in xys])
    assert frozen.tobytes() == today.tobytes()
    # The fast engine's layout of all frames at once: the same contours to float rounding.
    assert np.abs(footprint_contours(xys, PRM) - frozen).max() < 1e-9


def test_frozen_layout_is_the_contact_modules_layout() -> None:
    # The compiled layout's polygons (test_sim_kernels): both orientations, self-intersecting ones,
    # repeated vertices, a point, two points, zero perimeter, C shapes.
    polys = _polygons()
    for p in polys:
        assert reference_section.canonicalize_contour(p).tobytes() == canonicalize_contour(p).tobytes()
    with pytest.raises(ValueError, match="non-finite"):
        reference_section.canonicalize_contour(np.array([[0.0, 0.0], [np.nan, 1.0], [1.0, 0.0]]))
    with pytest.raises(ValueError, match="n >= 1"):
        reference_section.footprint_contour(np.zeros((0, 2)), PRM)
    assert np.abs(canonicalize_contours(polys) - np.stack([canonicalize_contour(p) for p in polys])).max() < 1e-9


@pytest.mark.parametrize("scene", ["deep_tilted", "long_air", "press"])
def test_the_reference_engine_runs_the_frozen_sections_with_todays_bits(scene: str, monkeypatch) -> None:
    tr = SCENES[scene]()
    calls = []
    frozen = reference_section.footprint_contour

    def spy(xy, params):
        calls.append(len(xy))
        return frozen(xy, params)

    monkeypatch.setattr(reference_section, "footprint_contour", spy)
    ref = simulate(tr, MEDIUM, CANVAS, seed=3, engine="reference")
    assert len(calls) == int(ref.in_contact.sum()) > 0
    # Today's section path frame by frame in its place: the same contours and ink, bit for bit.
    monkeypatch.setattr(reference_section, "footprint_contour",
                        lambda xy, params: canonicalize_contour(footprint_outline(xy, params)))
    today = simulate(tr, MEDIUM, CANVAS, seed=3, engine="reference")
    assert np.array_equal(ref.contours, today.contours, equal_nan=True)
    assert ref.ink.tobytes() == today.ink.tobytes()
    # And the fast engine's batched sections and ink on its own (full-air) particles agree with
    # the reference to float noise (tests/test_sim_fast.py bounds the particle differences).
    fast = simulate(tr, MEDIUM, CANVAS, seed=3, air="full")
    assert np.array_equal(fast.in_contact, ref.in_contact)
    assert np.abs(fast.ink - ref.ink).max() < 0.05 and np.abs(fast.ink - ref.ink).mean() < 1e-4
