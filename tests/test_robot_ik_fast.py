"""The fast replay path against the reference path and against independent references.

* the closed-form step and the parametrised cvxpy problem against a cvxpy problem built
  from constants for each instance (no Parameters, solved from scratch);
* the matrix -> rotation vector conversion against scipy;
* plan() and execute() fast vs reference on fixed trajectories: joint paths, tip residuals,
  step statuses, limit counts (a stroke with a tilt, and a jump that saturates the speed bounds
  so the cvxpy fallback, speed violations and torque saturations are all exercised);
* ik.py and scene.py do not import each other (issue 13).
"""

from __future__ import annotations

import ast
import itertools
from pathlib import Path

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")
cp = pytest.importorskip("cvxpy")

from scipy.spatial.transform import Rotation  # noqa: E402

from callibench.robot.execute import replay  # noqa: E402
from callibench.robot.ik import DiffIKQP, box_qp_closed_form, plan  # noqa: E402
from callibench.robot.kinematics import rotvec_of_matrix  # noqa: E402
from callibench.robot.scene import build_scene  # noqa: E402
from callibench.trajectory import Trajectory  # noqa: E402

ROBOT = Path(__file__).resolve().parents[1] / "callibench" / "robot"

# Clarabel's default tolerances leave up to ~5e-6 rad on the worst-conditioned instance here
# (fresh and parametrised alike, measured against the exact optimum); typical is 1e-9.
QP_TOL_RAD = 1e-5


@pytest.fixture(scope="module")
def scene():
    return build_scene("builtin")


def fresh_qp(A: np.ndarray, b: np.ndarray, damping: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The same QP written with constants and solved from scratch (no Parameters, no warm start)."""
    dq = cp.Variable(A.shape[1])
    prob = cp.Problem(cp.Minimize(cp.sum_squares(A @ dq - b) + damping * cp.sum_squares(dq)), [dq >= lo, dq <= hi])
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    return np.asarray(dq.value)


def exact_box_qp(A: np.ndarray, b: np.ndarray, damping: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The exact optimum by enumerating the 3^n active sets (free / at lo / at hi) and keeping the
    one that satisfies the KKT conditions (unique: the objective is strictly convex)."""
    n = A.shape[1]
    H, g = A.T @ A + damping * np.eye(n), A.T @ b
    for code in itertools.product((0, 1, 2), repeat=n):
        c = np.array(code)
        x = np.where(c == 1, lo, np.where(c == 2, hi, 0.0))
        free = c == 0
        if free.any():
            x[free] = np.linalg.solve(H[np.ix_(free, free)], g[free] - H[np.ix_(free, ~free)] @ x[~free])
        if np.any(x < lo - 1e-12) or np.any(x > hi + 1e-12):
            continue
        grad = H @ x - g  # KKT: zero where free, >= 0 at a lower bound, <= 0 at an upper bound
        scale = 1e-8 * (1.0 + np.abs(g).max())
        if np.all(np.abs(grad[free]) < scale) and np.all(grad[c == 1] >= -scale) and np.all(grad[c == 2] <= scale):
            return x
    raise AssertionError("no active set satisfies KKT")


def instances(seed: int, active: bool) -> list[tuple[np.ndarray, ...]]:
    """Random (A (6, 6) mm/rad, b (6,) mm, lo, hi (6,) rad) of the IK's scale: J singular values
    ~100-800, errors ~1 mm, per-step speed bounds 0.028 rad (tight: bounds active) or 10 rad."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(12):
        U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        A = U @ np.diag(rng.uniform(100, 800, 6)) @ V.T
        b = rng.normal(scale=40.0 if active else 1.0, size=6)
        v = 0.0283 if active else 10.0
        out.append((A, b, -v * np.ones(6), v * np.ones(6)))
    return out


def test_closed_form_equals_qp_when_no_bound_is_active():
    for A, b, lo, hi in instances(0, active=False):
        dq = box_qp_closed_form(A, b, 1.0, lo, hi)
        assert dq is not None
        assert np.abs(dq - exact_box_qp(A, b, 1.0, lo, hi)).max() < 1e-12
        assert np.abs(dq - fresh_qp(A, b, 1.0, lo, hi)).max() < QP_TOL_RAD


def test_closed_form_declines_when_a_bound_is_active():
    n_declined = 0
    for A, b, lo, hi in instances(1, active=True):
        ref = exact_box_qp(A, b, 1.0, lo, hi)
        dq = box_qp_closed_form(A, b, 1.0, lo, hi)
        touches = np.any(np.isclose(ref, lo, atol=1e-12) | np.isclose(ref, hi, atol=1e-12))
        if dq is None:
            n_declined += 1
            assert touches  # the true optimum sits on a bound
        else:
            assert np.abs(dq - ref).max() < 1e-12
    assert n_declined >= 6  # the instances are built to make bounds bind


@pytest.mark.parametrize("solver", ["CLARABEL", "OSQP"])
def test_parametrised_problem_solves_the_same_qp_as_a_fresh_one(solver):
    qp = DiffIKQP(6, 1.0, solver)
    for A, b, lo, hi in instances(2, active=True) + instances(3, active=False):
        dq, status = qp.solve(A, b, lo, hi)  # re-solved: the problem was built once
        assert status in ("optimal", "optimal_inaccurate")
        exact = exact_box_qp(A, b, 1.0, lo, hi)
        fresh = fresh_qp(A, b, 1.0, lo, hi)
        assert np.abs(fresh - exact).max() < QP_TOL_RAD
        assert np.abs(dq - exact).max() < QP_TOL_RAD
        assert np.abs(dq - fresh).max() < 2 * QP_TOL_RAD


def test_rotvec_matches_scipy_small_large_and_near_pi():
    rng = np.random.default_rng(4)
    axes = rng.normal(size=(200, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([10.0 ** rng.uniform(-12, -1, 80), rng.uniform(0.1, 3.0, 80), np.pi - 10.0 ** rng.uniform(-8, -1, 40)])
    for rv in axes * angles[:, None]:
        R = Rotation.from_rotvec(rv).as_matrix()
        ref = Rotation.from_matrix(R).as_rotvec()
        got = rotvec_of_matrix(R)
        # Relative for small angles (the IK's residuals are ~1e-5 rad), absolute near pi.
        assert np.abs(got - ref).max() <= 1e-12 * max(np.linalg.norm(ref), 1e-3) + 1e-14
    assert np.all(rotvec_of_matrix(np.eye(3)) == 0.0)


def stroke(duration: float = 0.5, tilt_deg: float = 30.0, n: int = 51) -> Trajectory:
    """72 mm across the cell, pressing 1 mm, tilting about paper y; smoothstep timing."""
    t = np.linspace(0.0, duration, n)
    u = t / duration
    s = u * u * (3 - 2 * u)
    pos = np.stack([10 + 60 * s, 20 + 40 * s, 0.5 - 1.0 * s], axis=-1)
    rv = np.stack([np.zeros(n), np.radians(tilt_deg) * s, np.zeros(n)], axis=-1)
    return Trajectory(t, pos, Rotation.from_rotvec(rv).as_quat())


def jump() -> Trajectory:
    """60 mm in one 10 ms frame: the speed bounds bind for six steps."""
    t = np.linspace(0.0, 0.2, 21)
    pos = np.tile([40.0, 40.0, 0.0], (21, 1))
    pos[10:, 0] += 60.0
    return Trajectory(t, pos, np.tile([0, 0, 0, 1.0], (21, 1)))


# Stated tolerances of fast vs reference. The QP solutions differ by Clarabel's tolerance
# (~1e-9 rad per step here) and the closed loop does not let that accumulate.
Q_TOL_RAD = 1e-7
TIP_TOL_MM = 1e-5
ROT_TOL_DEG = 1e-5


@pytest.mark.parametrize("make", [stroke, jump], ids=["stroke", "jump"])
def test_fast_plan_agrees_with_reference(scene, make):
    tr = make()
    ref, new = plan(scene, tr, fast=False), plan(scene, tr, fast=True)
    assert np.abs(ref.q - new.q).max() < Q_TOL_RAD
    assert np.abs(ref.pos_err_mm - new.pos_err_mm).max() < TIP_TOL_MM
    assert np.abs(ref.rot_err_deg - new.rot_err_deg).max() < ROT_TOL_DEG
    assert list(ref.status) == list(new.status)
    rep = new.report()
    if make is jump:
        # Where the reference found a bound active, the fast path went to cvxpy too.
        assert rep["too_fast"]["count"] >= 1
        assert rep["qp_steps"]["cvxpy"] >= rep["too_fast"]["count"]
        assert rep["qp_steps"]["closed_form"] >= 1
    else:
        assert rep["qp_steps"] == {"closed_form": len(tr) - 1, "cvxpy": 0}
    assert rep["solver_failures"] == {}


@pytest.mark.parametrize("make", [stroke, jump], ids=["stroke", "jump"])
def test_fast_replay_agrees_with_reference(scene, make):
    tr = make()
    ref, new = replay(tr, scene, fast=False), replay(tr, scene, fast=True)
    assert np.abs(ref.q_exec - new.q_exec).max() < Q_TOL_RAD
    assert np.abs(ref.executed.pos - new.executed.pos).max() < TIP_TOL_MM
    for kind in ("position_mm", "orientation_deg"):
        for stat in ("mean", "max"):
            assert ref.report["tracking"][kind][stat] == pytest.approx(new.report["tracking"][kind][stat], abs=TIP_TOL_MM)
    lr, ln = ref.report["limits"], new.report["limits"]
    for k in ("joint_limit_violations", "velocity_limit_violations", "torque_saturations", "counted_over",
              "plan_joint_limit_violations", "plan_velocity_limit_violations"):
        assert lr[k] == ln[k], k
    assert lr["max_speed_fraction_of_limit"] == pytest.approx(ln["max_speed_fraction_of_limit"], abs=1e-6)
    assert ref.report["min_link_height_m"] == pytest.approx(new.report["min_link_height_m"], abs=1e-9)
    assert ref.report["timing"]["path"] == "reference" and new.report["timing"]["path"] == "fast"
    if make is jump:  # the counts compared above are not trivially zero
        assert ln["velocity_limit_violations"] > 0 and ln["torque_saturations"] > 0


def test_execute_fast_loop_is_the_same_simulation(scene):
    """Same set-points in: the bulk loop and the per-step loop step MuJoCo identically."""
    from callibench.robot.execute import execute

    ik = plan(scene, jump())
    a, b = execute(scene, ik, fast=False), execute(scene, ik, fast=True)
    assert np.array_equal(a.q_exec, b.q_exec)
    assert np.array_equal(a.executed.pos, b.executed.pos)


def _imports(path: Path) -> set[str]:
    """Relative module names imported anywhere in ``path`` (top level or inside functions)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            out.add(node.module or "")
    return out


def test_ik_and_scene_do_not_import_each_other():
    assert "ik" not in _imports(ROBOT / "scene.py")
    kin = _imports(ROBOT / "kinematics.py")
    assert "ik" not in kin and "scene" not in kin
