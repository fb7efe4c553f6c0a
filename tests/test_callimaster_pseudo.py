"""Stage IV pseudo-actions and the unlabeled image set of CalliMaster (baselines/callimaster/pseudo.py, unlabeled.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from callibench.baselines.callimaster import pseudo as P
from callibench.baselines.callimaster import unlabeled as U

REPO = Path(__file__).resolve().parents[1]
G_PHI = REPO / "baselines" / "callimaster" / "weights" / "stage3-small"


@pytest.fixture(scope="module")
def g_phi():
    from callibench.baselines.callimaster.stroke import load_predictor

    model, _ = load_predictor(G_PHI)
    return model


def test_rot6d_round_trip_and_numpy_torch_agree():
    from scipy.spatial.transform import Rotation

    from callibench.geometry import rot6d_to_matrix

    R = Rotation.random(50, random_state=0).as_matrix()
    r6 = P.matrix_to_rot6d(R)
    assert r6.shape == (50, 6)
    np.testing.assert_allclose(r6[:, :3], R[:, :, 0])  # first column first, as rot6d_to_matrix reads it
    np.testing.assert_allclose(rot6d_to_matrix(r6), R, atol=1e-12)
    Rt = torch.tensor(R, requires_grad=True)
    r6t = P.matrix_to_rot6d(Rt)
    np.testing.assert_array_equal(r6t.detach().numpy(), r6)
    r6t.sum().backward()
    assert Rt.grad is not None and torch.all(Rt.grad[:, :, 2] == 0) and torch.all(Rt.grad[:, :, :2] == 1)
    with pytest.raises(ValueError, match="3, 3"):
        P.matrix_to_rot6d(np.zeros((4, 3)))


def test_phase_labels_by_hand():
    # air, descending below hover, contact, rising, air again; then a brief break between two contacts
    z = np.array([10, 5, 1.0, 0.5, -1, -2, -1, 0.3, 1.0, 2.0, 8, 1.0, -1, 0.2, 0.6, 0.1, -1, 0.5, 3.0])
    c = z < 0
    got = "".join(P.PHASES[k][0] for k in P.phase_labels(z, c))
    # 13-15: a non-contact run between two contacts is split at its highest point (0.6 at 14)
    assert got == "aappwwwllaapwllpwla", got
    assert np.all((P.phase_labels(z, c) == 2) == c)
    # a dip below hover that touches nothing is air
    assert list(P.phase_labels(np.array([5.0, 1.0, 0.5, 1.0, 5.0]), np.zeros(5, bool))) == [0] * 5


@pytest.mark.usefixtures("prepared_font_data")
def test_pseudo_action_structure_and_duration(g_phi):
    from callibench.baselines.callimaster.data import build_font_strokes
    from callibench.geometry import rot6d_to_matrix

    ch = P.pseudo_characters(1)[0]
    tr = P.Transitions()
    pa = P.pseudo_action(ch, g_phi, T=384, rate_hz=120.0)
    assert pa.u.shape == (384, 9) and pa.u.dtype == np.float32
    assert pa.contact.shape == (384,) and pa.phase.shape == (384,) and pa.phase.dtype == np.int64
    assert np.all(np.isfinite(pa.u))
    R = rot6d_to_matrix(pa.u[:, 3:].astype(np.float64))
    np.testing.assert_allclose(R[:, :, 0], pa.u[:, 3:6], atol=1e-5)  # r6 columns are already orthonormal
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-5)
    np.testing.assert_array_equal(pa.contact, (pa.u[:, 2] < 0).astype(np.float32))
    np.testing.assert_array_equal(pa.phase == 2, pa.contact == 1)
    # starts and ends at the clearance height, never above it
    assert pa.u[0, 2] == pytest.approx(tr.clearance_mm) and pa.u[-1, 2] == pytest.approx(tr.clearance_mm)
    assert pa.u[:, 2].max() <= tr.clearance_mm + 1e-4
    # duration = strokes + moves + first descent + last rise, each rounded to the 120 Hz grid
    fs = build_font_strokes([ch], image_px=g_phi.config.image_px, seed=0)
    with torch.no_grad():
        controls, dur = g_phi.decode(g_phi(torch.from_numpy(fs.images / 255.0).float()))
    assert pa.n_strokes == len(fs)
    moves = 0.0
    for k in range(len(fs) - 1):
        a = controls[k, -1, :2].numpy()
        b = controls[k + 1, 0, :2].numpy()
        moves += tr.move_s(float(np.linalg.norm(b - a)))
    want = float(dur.sum()) + moves + tr.start_s + tr.end_s
    assert pa.duration_s == pytest.approx(want, abs=(2 * len(fs) + 2) / 120.0)
    # the first stroke's first control pose is where the first descent ends
    i = int(round(tr.start_s / pa.duration_s * 383))
    assert np.linalg.norm(pa.u[i, :3] - controls[0, 0, :3].numpy()) < 1.0
    # each stroke writes: at least one contact run per stroke, on average
    runs = int(np.sum(np.diff(np.r_[0, pa.contact]) == 1))
    assert runs >= 1 and runs <= 3 * len(fs)


@pytest.mark.usefixtures("prepared_font_data")
def test_pseudo_action_refuses_a_test_character(g_phi):
    from callibench.data.fontdata import test_characters

    ch = sorted(test_characters())[0]
    with pytest.raises(ValueError, match="test characters"):
        P.pseudo_action(ch, g_phi)


@pytest.mark.usefixtures("prepared_font_data")
def test_pseudo_set_build_resume_and_round_trip(tmp_path, monkeypatch):
    from callibench.data.fontdata import test_characters

    monkeypatch.setattr(P, "CHUNK", 1)
    s = P.build_pseudo_set(2, image_px=64, g_phi_dir=G_PHI, cache=tmp_path, progress=False, T=96)
    assert len(s) == 2 and s.x.shape == (2, 3, 64, 64) and s.u.shape == (2, 96, 9) and s.phase.dtype == np.int64
    assert s.meta["synthetic"] is True and s.meta["g_phi"]["hash"] == P.file_hash(G_PHI / "model.safetensors")
    assert not set(s.chars) & test_characters()
    assert s.chars == P.pseudo_characters(2)
    assert np.all(s.skeleton_len_mm > 10) and np.all(s.duration > 0)
    # X channels: I binary, S inside I, D >= 0
    assert set(np.unique(s.x[:, 0])) <= {0.0, 1.0} and np.all(s.x[:, 1] <= s.x[:, 0]) and np.all(s.x[:, 2] >= 0)
    final = next(tmp_path.glob("pseudo-*.npz"))
    parts = sorted(next(tmp_path.glob("pseudo-*.parts")).iterdir())
    assert len(parts) == 2
    # kill after the first chunk: remove the final file and the second chunk, rebuild, same arrays
    final.unlink()
    parts[1].unlink()
    s2 = P.build_pseudo_set(2, image_px=64, g_phi_dir=G_PHI, cache=tmp_path, progress=False, T=96)
    for k in ("x", "u", "contact", "phase", "duration", "skeleton_len_mm"):
        np.testing.assert_array_equal(getattr(s2, k), getattr(s, k))
    s3 = P.PseudoSet.load(final)
    assert s3.chars == s.chars and np.array_equal(s3.u, s.u)
    # the appearance-treated inputs: same labels and characters, other X, cached beside the clean set
    sa = P.build_pseudo_set(2, image_px=64, g_phi_dir=G_PHI, cache=tmp_path, progress=False, T=96, appearance=True)
    assert sa.chars == s.chars and np.array_equal(sa.u, s.u) and np.array_equal(sa.phase, s.phase)
    assert sa.x.shape == s.x.shape and not np.array_equal(sa.x, s.x) and sa.meta["inputs"] != s.meta["inputs"] == "clean"
    assert set(np.unique(sa.x[:, 0])) <= {0.0, 1.0}
    assert len(list(tmp_path.glob("pseudo-*-appearance.npz"))) == 1
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"nope")
    with pytest.raises(ValueError, match="bad.npz"):
        P.PseudoSet.load(bad)


def test_skeleton_length_of_lines_and_a_circle():
    import cv2

    from callibench.baselines.callimaster.priors import skeleton_length_mm

    img = np.zeros((256, 256), np.float32)
    img[126:131, 40:201] = 1.0  # a 5 px thick horizontal bar, 161 px long
    L = skeleton_length_mm(img, 80.0)
    # the skeleton of a bar stops about half a width short of each end: 161 - 5 +- 2 px
    assert abs(L / (80 / 256) - 156) <= 3
    img = np.zeros((256, 256), np.uint8)
    cv2.circle(img, (128, 128), 80, 1, thickness=5)
    L = skeleton_length_mm(img.astype(np.float32), 80.0)
    assert L == pytest.approx(2 * np.pi * 80 * 80 / 256, rel=0.06)
    img = np.zeros((256, 256), np.uint8)
    cv2.line(img, (30, 30), (200, 200), 1, thickness=5)
    L = skeleton_length_mm(img.astype(np.float32), 80.0) / (80 / 256)
    assert abs(L - 170 * np.sqrt(2)) < 8


@pytest.mark.usefixtures("prepared_font_data")
def test_unlabeled_set_sources_no_test_chars_train_scans_only(tmp_path, monkeypatch, demo_root):
    from callibench.data.dataset import load_splits
    from callibench.data.fontdata import test_characters

    monkeypatch.setattr(U, "CHUNK", 4)
    s = U.build_unlabeled_set(8, synth_root=demo_root, image_px=64, cache=tmp_path, progress=False)
    train = load_splits(demo_root)["splits"]["train"]
    assert len(s) == 8 + len(train)
    assert s.x.shape == (len(s), 3, 64, 64) and s.target_ink.shape == (len(s), 64, 64)
    assert not set(s.chars) & test_characters()
    assert s.ids[8:] == sorted(train)
    others = set().union(*(load_splits(demo_root)["splits"][k] for k in ("collected", "val", "test")))
    assert not set(s.ids) & others
    srcs = [x.split(":")[1].split(" ")[0] for x in s.source[:8]]
    assert srcs[:6] == list(U.FONT_SOURCES) and all("synthetic" in x for x in s.source[8:])
    np.testing.assert_array_equal(s.x[:, 0], (s.target_ink >= 0.5).astype(np.float16))
    assert np.all(s.skeleton_len_mm > 0)
    # Omega_len's reference for a font render is the clean render's skeleton, not the treated image's
    from callibench.baselines.callimaster.priors import skeleton_length_mm
    from callibench.data.fontdata import fit_image, load_character

    assert s.ids[0].startswith("hanzi-writer/")
    assert s.skeleton_len_mm[0] == pytest.approx(skeleton_length_mm(fit_image(load_character(s.chars[0]).ink)))
    # resumes from its chunks with the same images
    next(tmp_path.glob("unlabeled-*.npz")).unlink()
    s2 = U.build_unlabeled_set(8, synth_root=demo_root, image_px=64, cache=tmp_path, progress=False)
    np.testing.assert_array_equal(s2.x, s.x)
    assert s2.ids == s.ids


@pytest.mark.usefixtures("prepared_font_data")
def test_unlabeled_refuses_overlapping_splits_and_test_characters(tmp_path, demo_root):
    import shutil

    from callibench.data.fontdata import test_characters

    root = tmp_path / "root"
    shutil.copytree(demo_root, root)
    sp = json.loads((root / "splits.json").read_text("utf-8"))
    sp["splits"]["test"].append(sp["splits"]["train"][0])
    (root / "splits.json").write_text(json.dumps(sp), "utf-8")
    with pytest.raises(ValueError, match="both 'train' and 'test'"):
        U.synth_train_rows(root)
    with pytest.raises(ValueError, match="test characters"):
        U.check_no_test_leak(["x", sorted(test_characters())[0]])
