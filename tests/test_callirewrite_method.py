"""CalliRewrite's inference (baselines/callirewrite/method.py) and its committed policy file."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("gymnasium")  # the `callirewrite` extra

from callibench.baselines.callirewrite.coarse import CoarseError, radius_field, sample_field  # noqa: E402
from callibench.baselines.callirewrite.env import OBS_SIZE, EnvParams  # noqa: E402
from callibench.baselines.callirewrite.method import CONFIG, HERE, CalliRewriteMethod  # noqa: E402
from callibench.baselines.callirewrite.policy import PolicyFileError, load_actor  # noqa: E402
from callibench.canvas import Canvas  # noqa: E402
from callibench.methods import check_prediction, get_method  # noqa: E402

POLICY = HERE / CONFIG["policy"]
CANVAS = Canvas(80.0, 128)


def _two_strokes() -> np.ndarray:
    img = np.zeros((128, 128), np.float32)
    img[30:39, 15:110] = 1.0
    img[20:110, 60:68] = 1.0
    img[100:106, 10:40] = 1.0
    return img


def test_committed_actor_reproduces_sb3_on_its_reference_batch():
    from safetensors.numpy import load_file

    ref = load_file(str(POLICY.with_name("policy_reference.safetensors")))
    actor = load_actor(POLICY)
    assert actor.obs_size == OBS_SIZE
    np.testing.assert_allclose(actor(ref["obs"]), ref["act"], atol=1e-5)


def test_policy_of_another_observation_size_is_refused_by_name(tmp_path: Path):
    from safetensors.numpy import save_file

    bad = tmp_path / "five.safetensors"
    rng = np.random.default_rng(0)
    save_file({"actor.latent_pi.0.weight": rng.normal(size=(16, 5)).astype(np.float32),
               "actor.latent_pi.0.bias": np.zeros(16, np.float32),
               "actor.latent_pi.2.weight": rng.normal(size=(16, 16)).astype(np.float32),
               "actor.latent_pi.2.bias": np.zeros(16, np.float32),
               "actor.mu.weight": rng.normal(size=(2, 16)).astype(np.float32),
               "actor.mu.bias": np.zeros(2, np.float32)}, str(bad))
    with pytest.raises(PolicyFileError, match=r"five\.safetensors.*size 5"):
        load_actor(bad)
    with pytest.raises(PolicyFileError, match="not found"):
        CalliRewriteMethod(tmp_path / "none.safetensors").setup()
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a tensor file")
    with pytest.raises(PolicyFileError, match="junk.safetensors"):
        load_actor(junk)


def test_sb3_zip_of_another_observation_size_is_refused_by_name(tmp_path: Path):
    gym = pytest.importorskip("gymnasium")
    sb3 = pytest.importorskip("stable_baselines3")

    class Five(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (5,), np.float32)
        action_space = gym.spaces.Box(-1, 1, (2,), np.float32)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return np.zeros(5, np.float32), {}

        def step(self, a):
            return np.zeros(5, np.float32), 0.0, True, False, {}

    path = tmp_path / "five.zip"
    sb3.SAC("MlpPolicy", Five(), policy_kwargs={"net_arch": [8, 8]}, device="cpu").save(str(path))
    with pytest.raises(PolicyFileError, match=r"five\.zip.*\(5,\)"):
        load_actor(path)


def test_registered_and_predicts_a_centerline_with_widths_2r():
    m = get_method("callirewrite")
    assert isinstance(m, CalliRewriteMethod) and m.output == "centerline"
    m.setup("cpu")
    img = _two_strokes()
    cl = check_prediction(m.predict(img, CANVAS, sample_id="t"), "centerline")
    assert len(cl) >= 3
    rad = radius_field(img >= 0.5)
    r_max = EnvParams().r_max * 128
    for pts, w in cl:
        uv = CANVAS.mm_to_px(pts)
        assert ((uv >= 0) & (uv <= 128)).all()
        # Invariant of the droplet tool: the width is twice the distance to the contour at the stamp.
        r = np.clip(sample_field(rad, uv), 0.0, r_max)
        np.testing.assert_allclose(w, 2.0 * r * CANVAS.mm_per_px, atol=1e-9)
    cost = m.last_cost
    cap = int(CONFIG["inference"]["max_episodes_per_stroke"]) + int(bool(CONFIG["inference"]["keep_coarse"]))
    assert 1 <= cost["episodes"] <= cap * cost["refined"]
    assert cost["steps"] <= cost["episodes"] * EnvParams().max_steps


def test_coarse_only_mode_is_the_zero_action():
    from callibench.baselines.callirewrite.coarse import coarse_strokes
    from callibench.baselines.callirewrite.env import resample_path

    img = _two_strokes()
    m = CalliRewriteMethod(refine=False)
    coarse = m.predict(img, CANVAS, sample_id="t")
    assert m.last_cost["episodes"] == m.last_cost["refined"]  # one episode per stroke
    p = EnvParams()
    strokes = coarse_strokes(img)
    assert len(coarse) == len(strokes)
    for st, pts in zip(strokes, coarse.strokes):
        # Zero action: every stamp sits on the coarse path, resampled at the env's spacing.
        want = resample_path(st.points, p.step_spacing * 128, p.max_steps)
        np.testing.assert_allclose(CANVAS.mm_to_px(pts), want, atol=1e-9)
    refined = CalliRewriteMethod().predict(img, CANVAS, sample_id="t")
    assert len(refined) == len(coarse)


def test_keep_coarse_never_ends_worse_than_the_coarse_path_by_rec():
    from callibench.baselines.callirewrite.env import tasks_from_image
    from callibench.baselines.callirewrite.method import refine_tasks

    tasks, _ = tasks_from_image(_two_strokes())
    actor = load_actor(POLICY)
    coarse, _ = refine_tasks(tasks, None, episodes=1)
    plain, _ = refine_tasks(tasks, actor, episodes=3)
    kept, cost = refine_tasks(tasks, actor, episodes=3, keep_coarse=True)
    assert cost["episodes"] == 4 * len(tasks)
    # On this image each side wins somewhere, so both branches of the choice are exercised.
    assert any(c[2] < p[2] for c, p in zip(coarse, plain)) and any(p[2] < c[2] for c, p in zip(coarse, plain))
    for c, p, k in zip(coarse, plain, kept):
        # The choice is over {coarse path} + the policy's chained episodes, by rec (ties keep coarse).
        want = c if c[2] <= p[2] else p
        assert k[2] == min(c[2], p[2])
        np.testing.assert_array_equal(k[0], want[0])
        np.testing.assert_array_equal(k[1], want[1])


def test_ring_dot_and_empty_images():
    ring = np.zeros((128, 128), np.uint8)
    cv2.circle(ring, (64, 64), 40, 1, 9)
    cl = CalliRewriteMethod().predict(ring.astype(np.float32), CANVAS, sample_id="ring")
    assert len(cl) == 1 and np.isfinite(cl.strokes[0]).all()
    dot = np.zeros((128, 128), np.uint8)
    cv2.circle(dot, (64, 64), 2, 1, -1)
    with pytest.raises(CoarseError, match="isolated dots"):
        CalliRewriteMethod().predict(dot.astype(np.float32), CANVAS, sample_id="dot")
    with pytest.raises(CoarseError, match="no ink"):
        CalliRewriteMethod().predict(np.zeros((128, 128), np.float32), CANVAS, sample_id="empty")


def test_paired_bootstrap_against_scipy():
    from scipy.stats import bootstrap

    from callibench.baselines.callirewrite.evaluate_refinement import paired_bootstrap

    rng = np.random.default_rng(3)
    a = rng.uniform(0.6, 0.9, 200)
    b = a + rng.normal(0.01, 0.02, 200)
    out = paired_bootstrap(a, b)
    ref = bootstrap((b - a,), np.mean, method="percentile", n_resamples=10_000, random_state=0).confidence_interval
    assert out["mean_diff"] == pytest.approx(float(np.mean(b - a)))
    assert out["ci95"][0] == pytest.approx(ref.low, abs=1e-3) and out["ci95"][1] == pytest.approx(ref.high, abs=1e-3)
    assert out["wins"] + out["ties"] + out["losses"] == 200
