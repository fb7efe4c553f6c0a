"""Golden simulator snapshot: a short log's contact states, footprint contours and ink, as the
simulator made them when the snapshot was written (scripts/make_sim_golden.py regenerates it).

Tolerances (the [speed] issue's): ink IoU >= 1 - 0.002 against the stored ink, contours within
1e-3 mm, contact flags identical. A simulator change meant to move the output further bumps
SIM_VERSION and regenerates the snapshot.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from callibench.metrics.image import iou

REPO = Path(__file__).resolve().parents[1]
GOLDEN = REPO / "tests" / "data" / "sim_golden.npz"


def _maker():
    spec = importlib.util.spec_from_file_location("make_sim_golden", REPO / "scripts" / "make_sim_golden.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def now_and_golden():
    with np.load(GOLDEN) as z:
        golden = {k: z[k] for k in z.files}
    return _maker().snapshot(), golden


def test_contact_flags_are_identical(now_and_golden):
    now, golden = now_and_golden
    assert golden["c"].sum() > 10 and (golden["c"] == 0).sum() > 5  # the log touches and leaves the paper
    np.testing.assert_array_equal(now["c"], golden["c"])


def test_contours_and_footprints_within_a_micron(now_and_golden):
    now, golden = now_and_golden
    assert np.array_equal(np.isnan(now["contours"]), np.isnan(golden["contours"]))
    for k in ("contours", "mu", "sigma"):
        ok = ~np.isnan(golden[k])
        assert ok.any()
        np.testing.assert_allclose(now[k][ok], golden[k][ok], rtol=0, atol=1e-3, err_msg=k)


def test_ink_iou_within_0_002(now_and_golden):
    now, golden = now_and_golden
    a, b = now["ink_u8"].astype(np.float32) / 255.0, golden["ink_u8"].astype(np.float32) / 255.0
    assert (b >= 0.5).sum() > 100
    assert iou(a, b) >= 1.0 - 0.002


def test_the_tolerance_can_fail():
    # A one-pixel shift of the stored ink must already break the IoU bound, so the bound is not vacuous.
    with np.load(GOLDEN) as z:
        b = z["ink_u8"].astype(np.float32) / 255.0
    assert iou(np.roll(b, 1, axis=1), b) < 1.0 - 0.002
