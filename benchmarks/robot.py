"""Robot replay, reference path vs fast path, in one run: per-sample wall time, the IK and
physics stages, and the tracking figures of both.

    .venv/bin/python benchmarks/robot.py [--per-line 1] [--lines GLOB] [--solver CLARABEL]
    .venv/bin/python benchmarks/robot.py --rows leaderboard/results/skeleton__fonts__regular__robot__sim.jsonl --n 5

Inputs: the trajectories the arm executed in the committed Table IV lines
(``leaderboard/results/*robot*.predictions/<sample>.npz``, the first ``--per-line`` samples of
each line in sorted order): real Table IV workloads (same lengths, speeds and tilts as the
targets the rows replayed, on the same 100 Hz grid), with no method or dataset to load.
Each is replayed by ``replay(..., fast=False)`` (cvxpy QP every step, per-step checks: the
code before the fast path) and ``replay(..., fast=True)`` on the same scene, in that order.

Printed per sample: wall s of both paths and their ratio, IK and physics wall s, the tracking
figures (executed tip vs target: position mm and orientation deg, mean and max) of both, the
largest joint difference between the two executions, and how many steps the fast path sent
to cvxpy. Then the per-step cost of one cvxpy re-solve vs the closed-form step on the same
linearisations.

``--rows FILE --n N``: re-runs the first N samples of one committed robot line end to end
(method, conversion, replay, /s render of the executed trajectory, metrics) with both paths and
prints each sample's metric and robot-field differences new - old and new - committed. The
committed rows are not touched (rows go to a temporary folder).
"""

from __future__ import annotations

import argparse
import glob
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from callibench.robot.execute import replay
from callibench.robot.ik import DiffIKQP, IKParams, box_qp_closed_form
from callibench.robot.kinematics import _weighted
from callibench.robot.scene import build_scene
from callibench.trajectory import Trajectory

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "leaderboard" / "results"


def load_executed(path: Path) -> Trajectory:
    """A saved 6-DoF prediction (.npz of a robot line's predictions folder) as a Trajectory."""
    with np.load(path, allow_pickle=False) as z:
        return Trajectory(z["t"], z["pos"], z["quat"], z["contact"] if "contact" in z else None)


def inputs(pattern: str, per_line: int) -> list[tuple[str, Path]]:
    out = []
    for d in sorted(glob.glob(str(RESULTS / pattern))):
        files = sorted(Path(d).glob("*.npz"))[:per_line]
        out += [(Path(d).name.removesuffix(".predictions"), f) for f in files]
    return out


def track(rep: dict) -> tuple[float, float, float, float]:
    t = rep["tracking"]
    return t["position_mm"]["mean"], t["position_mm"]["max"], t["orientation_deg"]["mean"], t["orientation_deg"]["max"]


def bench_replay(args: argparse.Namespace) -> int:
    import cvxpy  # noqa: F401  (imported up front so neither path's time includes cvxpy's ~1 s import)

    params = IKParams(solver=args.solver)
    scene = build_scene("builtin")
    scene.home_q  # solved once per scene, as in a Table IV run
    cases = inputs(args.lines, args.per_line)
    if not cases:
        print(f"no predictions under {RESULTS}/{args.lines}", file=sys.stderr)
        return 2
    print(f"{len(cases)} samples ({args.per_line} per committed robot line), built-in UR5e, {params.solver}, "
          f"100 Hz control, 1 kHz physics")
    hdr = (f"{'line/sample':58s} {'steps':>6s} {'old s':>7s} {'new s':>6s} {'ratio':>6s} | {'IK old':>6s} {'IK new':>6s} "
           f"{'phys old':>8s} {'phys new':>8s} | {'pos mean/max mm (old; new)':>34s} {'ori max deg (old; new)':>22s} "
           f"{'max|dq| rad':>11s} {'cvxpy':>5s}")
    print(hdr)
    rows = []
    first_ik = None
    for line, f in cases:
        tr = load_executed(f)
        t0 = time.perf_counter()
        old = replay(tr, scene, ik_params=params, fast=False)
        t_old = time.perf_counter() - t0
        t0 = time.perf_counter()
        new = replay(tr, scene, ik_params=params, fast=True)
        t_new = time.perf_counter() - t0
        first_ik = first_ik or old.ik
        to, tn = old.report["timing"], new.report["timing"]
        ko, kn = track(old.report), track(new.report)
        dq = float(np.abs(old.q_exec - new.q_exec).max())
        rows.append((t_old, t_new, to["ik_total_wall_s"], tn["ik_total_wall_s"], to["physics_wall_s"], tn["physics_wall_s"],
                     max(abs(a - b) for a, b in zip(ko, kn)), dq))
        print(f"{line[:44] + '/' + f.stem:58s} {len(new.ik.t):6d} {t_old:7.2f} {t_new:6.2f} {t_old / t_new:5.1f}x | "
              f"{to['ik_total_wall_s']:6.2f} {tn['ik_total_wall_s']:6.2f} {to['physics_wall_s']:8.2f} {tn['physics_wall_s']:8.2f} | "
              f"{ko[0]:.4f}/{ko[1]:.4f}; {kn[0]:.4f}/{kn[1]:.4f} {ko[3]:10.4f}; {kn[3]:.4f} {dq:11.1e} "
              f"{new.report['ik']['qp_steps']['cvxpy']:5d}", flush=True)
    a = np.array(rows)
    print(f"\nper-sample replay time new / old: median {np.median(a[:, 1] / a[:, 0]):.3f} "
          f"(old / new {np.median(a[:, 0] / a[:, 1]):.1f}x), total {a[:, 1].sum():.1f} s / {a[:, 0].sum():.1f} s "
          f"= {a[:, 1].sum() / a[:, 0].sum():.3f}")
    print(f"IK (incl. static start): new / old {a[:, 3].sum() / a[:, 2].sum():.3f}; "
          f"physics: new / old {a[:, 5].sum() / a[:, 4].sum():.3f}")
    print(f"tracking figures: largest |new - old| over samples and figures {a[:, 6].max():.2e} (mm or deg); "
          f"largest joint difference {a[:, 7].max():.2e} rad")

    # Per control step: one cvxpy re-solve vs the closed form, on the first sample's linearisations.
    import mujoco

    ik = first_ik
    d = mujoco.MjData(scene.model)
    p_des, R_des = scene.paper_to_world(ik.target.pos, ik.target.quat)
    lin = []
    for k in range(1, min(len(ik.t), args.steps + 1)):
        scene.set_q(ik.q[k - 1], d)
        A, b, _, _ = _weighted(scene, params, d, p_des[k], R_des[k])
        v = params.speed_fraction * scene.vel_limit * (ik.t[k] - ik.t[k - 1])
        lin.append((A, b, np.maximum(scene.lower - ik.q[k - 1], -v), np.minimum(scene.upper - ik.q[k - 1], v)))
    qp = DiffIKQP(scene.arm.n, params.damping, params.solver)
    qp.solve(*lin[0])  # the first solve compiles the DPP problem; time re-solves only
    t0 = time.perf_counter()
    sol_qp = [qp.solve(*c)[0] for c in lin]
    t_qp = (time.perf_counter() - t0) / len(lin)
    t0 = time.perf_counter()
    sol_cf = [box_qp_closed_form(c[0], c[1], params.damping, c[2], c[3]) for c in lin]
    t_cf = (time.perf_counter() - t0) / len(lin)
    inside = [x for x in sol_cf if x is not None]
    diff = max((np.abs(x - y).max() for x, y in zip(sol_cf, sol_qp) if x is not None), default=float("nan"))
    print(f"\nper step, {len(lin)} linearisations: cvxpy DPP re-solve ({params.solver}) {t_qp * 1e3:.3f} ms, "
          f"closed form {t_cf * 1e3:.3f} ms ({t_qp / t_cf:.0f}x); {len(inside)}/{len(lin)} steps had no active bound; "
          f"max |dq_closed - dq_cvxpy| = {diff:.1e} rad")
    return 0


def bench_rows(args: argparse.Namespace) -> int:
    """Re-run the first ``--n`` samples of a committed robot line with both paths and compare."""
    import callibench.robot.replay_eval as re_mod
    from callibench.methods import get_method

    try:
        from callibench.eval.splits import load_split
    except ImportError:  # before the evaluation package move
        from callibench.eval.splits import load_split

    committed = [json.loads(s) for s in Path(args.rows).read_text().splitlines() if s.strip()][: args.n]
    r0 = committed[0]
    method = get_method(r0["method"])
    data = None if r0["dataset"] == "fonts" else args.data
    source = load_split(r0["split"], data)
    protocol = re_mod.RobotProtocol()
    if protocol.settings_hash() != r0.get("protocol_hash"):
        print(f"warning: the default robot settings hash {protocol.settings_hash()} differs from the committed "
              f"{r0.get('protocol_hash')}", file=sys.stderr)
    out_rows = {}
    orig = re_mod.replay
    with tempfile.TemporaryDirectory() as tmp:
        for name, fast in (("old", False), ("new", True)):
            re_mod.replay = lambda *a, _f=fast, **kw: orig(*a, fast=_f, **kw)
            try:
                t0 = time.perf_counter()
                rows = re_mod.replay_evaluate(method, source, Path(tmp) / f"{name}.jsonl", protocol, limit=args.n,
                                              seed=int(r0.get("seed", 0)), progress=False)
                print(f"{name} path: {len(rows)} samples in {time.perf_counter() - t0:.1f} s "
                      f"(replay {sum(r['timings']['replay_s'] or 0 for r in rows):.1f} s)", flush=True)
            finally:
                re_mod.replay = orig
            out_rows[name] = {r["sample_id"]: r for r in rows}
    keys = sorted({k for r in committed for k, v in r["metrics"].items() if isinstance(v, (int, float))})
    rk = ("pos_err_mean_mm", "pos_err_max_mm", "ori_err_mean_deg", "ori_err_max_deg", "reachability",
          "limit_violations", "unreachable_steps")
    print(f"\nper-sample differences on {args.rows} (first {args.n}): new - old | new - committed")
    worst = {"new-old": 0.0, "new-committed": 0.0, "old-committed": 0.0}
    for c in committed:
        sid = c["sample_id"]
        o, n = out_rows["old"][sid], out_rows["new"][sid]
        parts = []
        for k in keys:
            dno = n["metrics"][k] - o["metrics"][k]
            dnc = n["metrics"][k] - c["metrics"][k]
            doc = o["metrics"][k] - c["metrics"][k]
            worst["new-old"] = max(worst["new-old"], abs(dno))
            worst["new-committed"] = max(worst["new-committed"], abs(dnc))
            worst["old-committed"] = max(worst["old-committed"], abs(doc))
            parts.append(f"{k} {dno:+.1e}|{dnc:+.1e}")
        for k in rk:
            parts.append(f"{k} {n['robot'][k] - o['robot'][k]:+.1e}|{n['robot'][k] - c['robot'][k]:+.1e}")
        print(f"{sid}: replay {o['timings']['replay_s']:.2f} -> {n['timings']['replay_s']:.2f} s; " + ", ".join(parts))
    print("largest |difference| over image metrics: " + ", ".join(f"{k} {v:.2e}" for k, v in worst.items()))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", default="*robot*.predictions", help="glob of committed robot predictions folders")
    ap.add_argument("--per-line", type=int, default=1, help="samples per committed line (first in sorted order)")
    ap.add_argument("--steps", type=int, default=300, help="linearisations for the per-step QP timing")
    ap.add_argument("--solver", default="CLARABEL", choices=["CLARABEL", "OSQP"])
    ap.add_argument("--rows", type=Path, default=None, help="a committed robot results file: re-run its first --n samples")
    ap.add_argument("--n", type=int, default=5)
    ap.add_argument("--data", default=None, help="with --rows: the CalliTraj root of a non-font line")
    args = ap.parse_args(argv)
    return bench_rows(args) if args.rows is not None else bench_replay(args)


if __name__ == "__main__":
    sys.exit(main())
