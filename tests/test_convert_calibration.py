"""Calibration convention: a hand-derived golden example and the file format."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from callibench.data.convert import Calibration, ConversionError

S = math.sqrt(0.5)
RZ90 = (0.0, 0.0, S, S)  # 90 degrees about z: (x, y, z) -> (-y, x, z)
RX90 = (S, 0.0, 0.0, S)  # 90 degrees about x: (x, y, z) -> (x, -z, y)


def golden() -> Calibration:
    return Calibration(rotation_xyzw=RZ90, translation_mm=(10.0, 20.0, 0.0), tip_offset_mm=(4.0, 0.0, -5.0))


def test_defaults_are_identity_and_pass_through_exactly() -> None:
    c = Calibration()
    assert c.is_identity
    p = np.array([[1.25, -2.5, 3.0]])
    q = np.array([[0.1, 0.2, 0.3, math.sqrt(1 - 0.14)]])
    pp, qq = c.apply(p, q)
    assert np.array_equal(pp, p) and np.array_equal(qq, q)


def test_golden_body_level() -> None:
    # Body level in the source (R_src = I) at p_src = (1, 2, 3) mm.
    # R_ps p_src = (-2, 1, 3); + t_ps -> (8, 21, 3); R_body = Rz90, so the offset (4, 0, -5)
    # becomes (0, 4, -5) in the paper frame -> tip (8, 25, -2); orientation Rz90.
    pos, quat = golden().apply(np.array([[1.0, 2.0, 3.0]]), np.array([[0.0, 0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(pos, [[8.0, 25.0, -2.0]], atol=1e-12)
    np.testing.assert_allclose(np.abs(quat @ np.array(RZ90)), [1.0], atol=1e-12)


def test_golden_body_rotated() -> None:
    # R_src = Rx90. R_body = Rz90 Rx90 = 120 degrees about (1, 1, 1): x -> y, y -> z, z -> x,
    # quaternion (0.5, 0.5, 0.5, 0.5). The offset (4, 0, -5) -> 4 y - 5 x = (-5, 4, 0);
    # tip = (8, 21, 3) + (-5, 4, 0) = (3, 25, 3).
    pos, quat = golden().apply(np.array([[1.0, 2.0, 3.0]]), np.array([RX90]))
    np.testing.assert_allclose(pos, [[3.0, 25.0, 3.0]], atol=1e-12)
    np.testing.assert_allclose(np.abs(quat @ np.full(4, 0.5)), [1.0], atol=1e-12)


def test_body_from_brush_rotates_orientation_not_tip() -> None:
    # A marker body whose z points down the brush: brush frame = body frame turned 180 deg about x.
    c = Calibration(tip_offset_mm=(0.0, 0.0, -150.0), body_from_brush_xyzw=(1.0, 0.0, 0.0, 0.0))
    pos, quat = c.apply(np.array([[0.0, 0.0, 200.0]]), np.array([[1.0, 0.0, 0.0, 0.0]]))
    # Body upside down (Rx180): the body's -z offset points up: tip at z = 200 + 150.
    np.testing.assert_allclose(pos, [[0.0, 0.0, 350.0]], atol=1e-12)
    # Rx180 * Rx180 = identity: the brush is vertical.
    assert Rotation.from_quat(quat[0]).magnitude() < 1e-12


def test_matches_scipy_on_random_poses() -> None:
    rng = np.random.default_rng(0)
    r_ps = Rotation.random(random_state=1)
    c = Calibration(tuple(r_ps.as_quat()), (5.0, -3.0, 2.0), (1.0, 2.0, -100.0))
    p = rng.normal(size=(20, 3)) * 100
    r = Rotation.random(20, random_state=2)
    pos, quat = c.apply(p, r.as_quat())
    want = r_ps.apply(p) + [5.0, -3.0, 2.0] + (r_ps * r).apply([1.0, 2.0, -100.0])
    np.testing.assert_allclose(pos, want, atol=1e-9)
    assert np.all((Rotation.from_quat(quat).inv() * r_ps * r).magnitude() < 1e-9)


def test_load_file_and_round_trip(tmp_path) -> None:
    f = tmp_path / "calib.json"
    f.write_text(json.dumps({"paper_from_source": {"rotation_xyzw": list(RZ90), "translation_mm": [10, 20, 0]}, "tip_offset_mm": [4, 0, -5], "comment": "rig A"}))
    c = Calibration.load(f)
    assert c == golden()
    assert Calibration.from_dict(c.to_dict()) == c
    assert c.with_tip_offset([0, 0, 1]).tip_offset_mm == (0.0, 0.0, 1.0)


@pytest.mark.parametrize(
    "doc, needle",
    [
        ({"tip_offset": [0, 0, 1]}, "unknown keys ['tip_offset']"),
        ({"paper_from_source": {"rotation_xyzw": [0, 0, 0, 2]}}, "not a unit quaternion"),
        ({"paper_from_source": {"translation_mm": [0, 0]}}, "paper_from_source.translation_mm"),
        ({"tip_offset_mm": [0, "a", 1]}, "tip_offset_mm"),
    ],
)
def test_bad_calibration_files(tmp_path, doc, needle) -> None:
    f = tmp_path / "c.json"
    f.write_text(json.dumps(doc))
    with pytest.raises(ConversionError) as e:
        Calibration.load(f)
    assert needle in str(e.value) and str(f) in str(e.value)


def test_invalid_json_names_line(tmp_path) -> None:
    f = tmp_path / "c.json"
    f.write_text('{\n "tip_offset_mm": [0, 0, 1],\n}')
    with pytest.raises(ConversionError, match="line 3"):
        Calibration.load(f)
