"""CalliRewrite's droplet environment (baselines/callirewrite/env.py): gymnasium's checker, the
reward formulas on hand-computed states, the droplet's area in closed form, the step cap."""

from __future__ import annotations

import math

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

from callibench.baselines.callirewrite.coarse import radius_field  # noqa: E402
from callibench.baselines.callirewrite.env import (  # noqa: E402
    OBS_SIZE,
    DropletEnv,
    EnvParams,
    StrokeTask,
    stamp_droplet,
    step_reward,
    tasks_from_image,
    terminal_reward,
    tip_length,
)


def _bar_task(size: int = 128) -> StrokeTask:
    """A horizontal bar 11 px tall (rows 20..30, centre row 25: half-width 5.5 px)."""
    img = np.zeros((size, size), np.float32)
    img[20:31, 10:118] = 1.0
    ink = img >= 0.5
    path = np.column_stack([np.arange(16, 112, 1.0) + 0.5, np.full(96, 25.5)])
    return StrokeTask(path, ink, radius_field(ink), "bar")


def test_check_env_passes():
    env = DropletEnv([_bar_task()])
    check_env(env, skip_render_check=True)
    assert env.observation_space.shape == (OBS_SIZE,)


def test_reward_formulas_hand_values():
    # -0.08 (1/sqrt(r + 1e-4) - 0.5/sqrt(0.064))^1.5, computed by hand (python3 math) for each r.
    assert step_reward(0.01) == pytest.approx(-1.8013583440186884, rel=1e-9)
    assert step_reward(0.064) == pytest.approx(-0.22176475877356946, rel=1e-9)
    assert step_reward(0.0) == pytest.approx(-77.64004939585854, rel=1e-9)
    assert step_reward(0.5) == step_reward(0.064)  # r is clipped to r_max
    # 80 (-(rec^0.4 - 0.5) + 0.2): rec = 0 -> 56, rec = 1 -> -24, rec^0.4 = 0.5 -> 16.
    assert terminal_reward(0.0) == pytest.approx(56.0)
    assert terminal_reward(1.0) == pytest.approx(-24.0)
    assert terminal_reward(0.5**2.5) == pytest.approx(16.0)
    assert tip_length(0.02) == pytest.approx(0.003 + 2.021 * 0.02)


def test_step_on_a_hand_computed_state():
    env = DropletEnv([_bar_task()])
    obs, info = env.reset(seed=0, options={"task": 0})
    r0 = 5.5 / 128  # on the centre row the distance to the contour is the half-width
    assert obs[1] == pytest.approx(r0, rel=1e-6)
    assert obs[2] == pytest.approx(0.003 + 2.021 * r0, rel=1e-6)
    assert obs[0] == 0.0 and obs[3] == pytest.approx(0.0) and obs[6] == pytest.approx(1.0)
    _, rew, term, trunc, _ = env.step(np.array([0.0, 0.0], np.float32))
    assert rew == pytest.approx(-0.3833199592719633, rel=1e-6) and not term and not trunc
    # r' = 1, theta' = 0.5: the point moves 0.022 * 128 = 2.816 px down (+v), so r = 5.5 - 2.816 px.
    obs, rew, _, _, _ = env.step(np.array([1.0, 0.5], np.float32))
    assert obs[1] == pytest.approx(2.684 / 128, rel=1e-4)
    assert rew == pytest.approx(-0.8711749109851656, rel=1e-4)
    assert obs[5] == pytest.approx(1.0)


def test_terminal_reward_uses_the_canvas_error_over_the_target():
    task = _bar_task()
    env = DropletEnv([task])
    env.reset(seed=1, options={"task": 0})
    steps, total_step = 0, 0.0
    while True:
        _, rew, term, trunc, info = env.step(np.zeros(2, np.float32))
        steps += 1
        if term or trunc:
            break
        total_step += rew
    rec = float(((env.canvas - task.target.astype(np.float32)) ** 2).sum() / task.target.sum())
    assert info["rec"] == pytest.approx(rec)
    assert 0.0 < rec < 1.0
    last_r = env.radii[-1] / 128
    assert rew == pytest.approx(step_reward(last_r) + terminal_reward(rec))
    assert len(env.points) == steps


def test_droplet_area_matches_the_convex_hull_in_closed_form():
    # Hull of a disc (radius r) and a point at distance L: kite r sqrt(L^2 - r^2) + sector r^2 (pi - beta).
    r, L = 20.0, 50.0
    canvas = np.zeros((200, 200), np.float32)
    stamp_droplet(canvas, np.array([120.0, 100.0]), r, L, np.array([1.0, 0.0]))
    beta = math.acos(r / L)
    area = r * math.sqrt(L * L - r * r) + r * r * (math.pi - beta)
    assert canvas.sum() == pytest.approx(area, rel=0.01)
    # The tip trails: ink reaches 50 px behind the centre (u = 70), and only r ahead of it.
    cols = np.nonzero(canvas.any(axis=0))[0]
    assert cols.min() == pytest.approx(70, abs=1) and cols.max() == pytest.approx(140, abs=1)


def test_step_cap_ends_every_episode():
    task = _bar_task()
    rng = np.random.default_rng(0)
    long_path = np.column_stack([rng.uniform(12, 116, 3000), rng.uniform(21, 30, 3000)])  # ~100k px long
    env = DropletEnv([StrokeTask(long_path, task.target, task.rad, "long")], EnvParams(max_steps=40))
    env.reset(seed=0)
    for n in range(1, 1000):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            break
    assert n == 40


def test_tasks_from_image_split_the_ink_between_strokes():
    img = np.zeros((96, 96), np.float32)
    img[10:17, 8:88] = 1.0
    img[60:67, 8:88] = 1.0
    tasks, strokes = tasks_from_image(img)
    assert len(tasks) == 2
    ink = img >= 0.5
    union = tasks[0].target | tasks[1].target
    assert (union == ink).all() and not (tasks[0].target & tasks[1].target).any()
    assert tasks[0].target[10:17, 8:88].all() and not tasks[0].target[60:67].any()
