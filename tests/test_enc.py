"""Enc: the encoder-similarity metric (callibench.metrics.enc) and its shipped ViT."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from callibench.metrics import METRICS, get_metric
from callibench.metrics import enc as enc_fn
from callibench.metrics.enc import ENC_VERSION, WEIGHTS_FILE, encoder, erode_image, shift_image

N_RANK = 8  # characters per set in the ranking test


def _random_image(seed: int, px: int = 256) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.zeros((px, px), np.float32)
    for _ in range(6):
        r0, c0 = rng.integers(px // 10, px // 2, 2)
        img[r0 : r0 + rng.integers(px // 32, px // 6), c0 : c0 + rng.integers(px // 32, px // 6)] = 1.0
    return img


@pytest.fixture(scope="module")
def font_data(tmp_path_factory) -> Path | None:
    """A font-data directory with built script sets: the prepared cache when it has them, else a
    small one built here the way tests/test_fontdata.py builds it (npm pack + 12-character sets)."""
    from callibench.data.fontdata import build_default_sets, data_dir, load_index, prepare_packages

    try:
        load_index(None)
        return data_dir()
    except FileNotFoundError:
        pass
    root = tmp_path_factory.mktemp("callibench-data-enc")
    prepare_packages(root, progress=False)
    build_default_sets(n=12, data=root, progress=False)
    return root


def test_registered_with_version() -> None:
    spec = get_metric("enc")
    assert spec is METRICS["enc"] and spec.fn is enc_fn
    assert spec.kind == "image" and spec.higher_is_better and spec.range == (-1.0, 1.0)
    assert spec.version == ENC_VERSION and ENC_VERSION.startswith("1+") and "missing" not in ENC_VERSION
    cfg = encoder.encoder_config()
    assert cfg["weights_sha256"][:12] in ENC_VERSION


def test_evaluation_records_the_encoder_version() -> None:
    from callibench.eval.results import encoder_version

    assert encoder_version() == ENC_VERSION


def test_weights_file_is_at_most_10_mb() -> None:
    assert WEIGHTS_FILE.is_file()
    assert WEIGHTS_FILE.stat().st_size <= 10 * 1024 * 1024


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_identical_images_give_one(seed: int) -> None:
    a = _random_image(seed)
    assert enc_fn(a, a.copy()) == pytest.approx(1.0, abs=1e-5)
    assert enc_fn(np.zeros_like(a), np.zeros_like(a)) == pytest.approx(1.0, abs=1e-5)


def test_symmetric_and_in_range() -> None:
    for seed in range(3):
        a, b = _random_image(seed), _random_image(seed + 10)
        v = enc_fn(a, b)
        assert -1.0 <= v <= 1.0 and np.isfinite(v)
        assert v == pytest.approx(enc_fn(b, a), abs=1e-9)
        assert v < 1.0 - 1e-4
    z, o = np.zeros((64, 64), np.float32), np.ones((64, 64), np.float32)
    assert -1.0 <= enc_fn(z, o) <= 1.0


def test_any_floating_dtype_and_size() -> None:
    a = _random_image(3)
    assert enc_fn(a.astype(np.float64), a.astype(np.float16)) == pytest.approx(1.0, abs=1e-3)
    small = _random_image(4, px=64)
    assert -1.0 <= enc_fn(small, small[::-1].copy()) <= 1.0


@pytest.mark.parametrize(
    "pred, ref, match",
    [
        (np.zeros((8, 8), np.uint8), np.zeros((8, 8), np.float32), "pred must have a floating dtype"),
        (np.zeros((8, 8), np.float32), np.zeros((8, 8), bool), "ref must have a floating dtype"),
        (np.full((8, 8), np.nan, np.float32), np.zeros((8, 8), np.float32), "pred has a non-finite"),
        (np.zeros((8, 8), np.float32), np.full((8, 8), 2.0, np.float32), r"ref must lie in \[0, 1\]"),
        (np.zeros((8, 8, 1), np.float32), np.zeros((8, 8), np.float32), r"pred must have shape \(H, W\)"),
        (np.zeros((8, 8), np.float32), np.zeros((8, 9), np.float32), "same shape"),
        ([[0.0]], np.zeros((1, 1), np.float32), "pred must be a numpy array"),
    ],
)
def test_bad_input_raises_value_error(pred, ref, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        enc_fn(pred, ref)


def test_missing_weights_give_a_clear_error(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(encoder, "WEIGHTS_FILE", tmp_path / "model.safetensors")
    encoder.load_encoder.cache_clear()
    try:
        with pytest.raises(encoder.EncWeightsMissing, match=r"model\.safetensors.*scripts/train_enc\.py"):
            enc_fn(np.zeros((8, 8), np.float32), np.zeros((8, 8), np.float32))
        monkeypatch.setattr(encoder, "CONFIG_FILE", tmp_path / "config.json")
        with pytest.raises(encoder.EncWeightsMissing, match=r"config\.json.*scripts/train_enc\.py"):
            encoder.load_encoder()
        assert encoder.encoder_version().endswith("+missing")
    finally:
        encoder.load_encoder.cache_clear()


def test_corrupt_weights_are_refused(tmp_path: Path, monkeypatch) -> None:
    bad = tmp_path / "model.safetensors"
    bad.write_bytes(WEIGHTS_FILE.read_bytes()[:-8] + b"\0" * 8)
    monkeypatch.setattr(encoder, "WEIGHTS_FILE", bad)
    encoder.load_encoder.cache_clear()
    try:
        with pytest.raises(encoder.EncWeightsMissing, match="sha256"):
            encoder.load_encoder()
    finally:
        encoder.load_encoder.cache_clear()


def test_perturbations() -> None:
    img = np.zeros((100, 100), np.float32)
    img[40:60, 40:60] = 1.0
    s = shift_image(img, 0.1, -0.1)
    assert s[30:50, 50:70].min() == 1.0 and s.sum() == pytest.approx(img.sum(), rel=1e-5)
    e = erode_image(img, 3)
    assert e[43:57, 43:57].min() == 1.0 and e.sum() == pytest.approx(14 * 14, abs=1e-6)


@pytest.mark.parametrize("script", ["Regular", "Running", "Cursive", "Clerical"])
def test_ranking_on_a_handful_of_test_characters(font_data: Path, script: str) -> None:
    from callibench.data.fontdata import load_script_set
    from callibench.metrics.enc.ranking import ranking_cases

    items = load_script_set(script, font_data)[:N_RANK]
    cases = ranking_cases([(c, im) for _, c, im in items])
    for case in ("shift", "erode", "other"):
        frac = np.mean([c.passes[case] for c in cases])
        assert frac >= 0.75, f"{script}: correct render ranked above {case} for only {frac:.0%} of {len(cases)} characters"


def test_training_characters_exclude_the_test_characters(font_data: Path) -> None:
    from callibench.data.fontdata import test_characters

    pool = encoder.encoder_config()["pool"]
    train_chars = set(pool["chars"])
    assert len(train_chars) == pool["n_chars"] > 0
    assert not train_chars & test_characters(font_data)
