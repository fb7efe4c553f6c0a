"""Evaluate g_phi per stage on held-out strokes: Stage II alone against Stage II + III.

    python -m callibench.baselines.callimaster.eval_stroke --root ROOT \\
        [--stage2 W/stage2-small --stage3 W/stage3-small] [--n-synth 60 --n-font 60] \\
        [--out baselines/callimaster/results]

Held-out sets:

* **synth**: strokes of the root's ``collected`` split (CalliTraj-synth, synthetic; no
  training stage sees it), input = the particle simulator's ink of the stroke alone.
* **font**: strokes of the held-out font pool (non-test characters, disjoint from Stage III's
  training characters; same pool seed and sizes as the Stage III config).

Metrics per stroke:

* pose RMSE (mm): root mean square distance between predicted and true control positions
  at the M = 48 control times (time-aligned, no rigid alignment); orientation error (deg):
  mean geodesic angle between predicted and true control orientations. Synth only (font
  strokes have no poses).
* /s ink IoU and clDice: the predicted stroke trajectory (B-spline at 120 Hz over the
  predicted duration) rendered as the /s protocol does (resampled to 240 Hz with 0.3 mm
  substeps, particle simulator, default brush, seed 0) against the target ink: the /s
  rendering of the true stroke (synth) or the clean stroke mask (font).

Reported: mean and 95 % percentile-bootstrap interval per stage and set, and the paired
difference Stage III - Stage II (bootstrap of the per-stroke differences, wins / ties /
losses). Writes ``OUT/stroke_eval.json`` (with every stroke's values under ``per_stroke``),
``OUT/stroke_eval.md`` and ``OUT/stroke_eval.png``. ``--against OTHER/stroke_eval.json`` adds the paired
difference of this run's Stage III minus that run's Stage III on the same strokes (e.g. Stage III
trained through another surrogate); the two runs must have evaluated the same strokes.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from callibench.atomic import atomic_write_text
from callibench.canvas import DEFAULT_CANVAS
from callibench.geometry import quat_angle_between
from callibench.leaderboard import bootstrap_ci
from callibench.metrics.image import cldice, iou
from callibench.protocols import ProtocolS, resample_for_simulation
from callibench.trajectory import Trajectory

from .data import build_font_strokes, build_synth_strokes, font_character_pools
from .stroke import StrokePredictor, controls_to_trajectory, load_predictor
from .train import HERE, load_settings

__all__ = ["predict_strokes", "render_s", "pose_errors", "summarize", "main"]


@torch.no_grad()
def predict_strokes(model: StrokePredictor, images_u8: np.ndarray, batch: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Predicted control poses (N, M, 7) and durations (N,) s for uint8 input images (N, px, px)."""
    model.eval()
    cs, ds = [], []
    for i in range(0, len(images_u8), batch):
        x = torch.from_numpy(images_u8[i : i + batch].astype(np.float32) / 255.0)
        c, d = model.decode(model(x))
        cs.append(c.double().numpy())
        ds.append(d.double().numpy())
    return np.concatenate(cs), np.concatenate(ds)


def render_s(trajs: Sequence[Trajectory], protocol: ProtocolS = ProtocolS(), group: int = 8) -> list[np.ndarray]:
    """/s ink (256 x 256 coverage) of each stroke trajectory, as :func:`callibench.protocols.render`
    does, simulated in groups (identical to one at a time: same brush, same seed)."""
    from callibench.sim import simulate_batch

    prepared = [resample_for_simulation(t, protocol.rate_hz, protocol.max_step_mm) for t in trajs]
    out: list[np.ndarray] = []
    for i in range(0, len(prepared), group):
        out += [r.ink for r in simulate_batch(prepared[i : i + group], protocol.brush, DEFAULT_CANVAS, 0)]
    return out


def pose_errors(pred: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-stroke (RMSE mm, mean orientation error deg) of control poses (N, M, 7)."""
    rmse = np.sqrt(np.mean(np.sum((pred[..., :3] - true[..., :3]) ** 2, axis=-1), axis=-1))
    ang = np.degrees(quat_angle_between(pred[..., 3:], true[..., 3:])).mean(axis=-1)
    return rmse, ang


def _ci(v: Sequence[float]) -> dict[str, float]:
    m, lo, hi = bootstrap_ci(list(v), n_boot=2000, seed=0)
    return {"mean": m, "lo": lo, "hi": hi, "n": len(v)}


def _paired(d: np.ndarray) -> dict[str, Any]:
    """Bootstrap mean / interval of per-stroke differences ``d`` and the strokes above / at / below 0 (1e-9)."""
    return dict(_ci(d), wins=int((d > 1e-9).sum()), ties=int((np.abs(d) <= 1e-9).sum()), losses=int((d < -1e-9).sum()))


def summarize(per: dict[str, dict[str, np.ndarray]]) -> dict[str, Any]:
    """per[stage][metric] -> per-stroke values; adds paired stage3 - stage2 differences."""
    out: dict[str, Any] = {s: {k: _ci(v) for k, v in m.items()} for s, m in per.items()}
    if "stage2" in per and "stage3" in per:
        diff = {}
        for k in per["stage2"]:
            # "wins" = Stage III higher (better for IoU / clDice, worse for the error metrics)
            diff[k] = _paired(np.asarray(per["stage3"][k]) - np.asarray(per["stage2"][k]))
        out["stage3_minus_stage2"] = diff
    return out


def paired_against(per: dict[str, dict[str, dict[str, np.ndarray]]], other: dict[str, Any],
                   data: dict[str, Any]) -> dict[str, Any]:
    """Per set, this run's Stage III minus ``other``'s (a stroke_eval.json with ``per_stroke``) on the
    same strokes: bootstrap mean / interval and wins (this run higher) / ties / losses per metric.
    Raises ValueError when the other run evaluated different strokes or has no per-stroke values."""
    if "per_stroke" not in other:
        raise ValueError("--against: that stroke_eval.json has no per_stroke values (made before they were saved); rerun it")
    if other.get("data") != data:
        raise ValueError("--against: the two runs evaluated different strokes (their 'data' records differ)")
    out: dict[str, Any] = {}
    for name in per:
        diff = {}
        for k, v in per[name]["stage3"].items():
            diff[k] = _paired(np.asarray(v) - np.asarray(other["per_stroke"][name]["stage3"][k]))
        out[name] = diff
    return out


def _figure(path: Path, rows: list[tuple[str, list[np.ndarray]]], cols: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(rows), len(cols), figsize=(1.9 * len(cols), 1.9 * len(rows)), squeeze=False)
    for r, (label, imgs) in enumerate(rows):
        for c, img in enumerate(imgs):
            ax = axes[r][c]
            ax.imshow(1.0 - img, cmap="gray", vmin=0, vmax=1)
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(cols[c], fontsize=8)
            if c == 0:
                ax.set_ylabel(label, fontsize=7)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(path)


def _crop(img: np.ndarray, ref: np.ndarray, pad: int = 12) -> np.ndarray:
    ys, xs = np.nonzero(ref >= 0.5)
    if len(ys) == 0:
        return img
    y0, y1 = max(0, ys.min() - pad), min(img.shape[0], ys.max() + pad)
    x0, x1 = max(0, xs.min() - pad), min(img.shape[1], xs.max() + pad)
    s = max(y1 - y0, x1 - x0)
    return img[y0 : y0 + s, x0 : x0 + s]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m callibench.baselines.callimaster.eval_stroke", description=__doc__.split("\n")[0])
    ap.add_argument("--root", required=True, help="CalliTraj dataset root (its 'collected' split is evaluated)")
    ap.add_argument("--split", default="collected")
    ap.add_argument("--config", default="small")
    ap.add_argument("--weights", default=str(HERE / "weights"), help="folder of stage2-<config>/ and stage3-<config>/")
    ap.add_argument("--n-synth", type=int, default=60)
    ap.add_argument("--n-font", type=int, default=60)
    ap.add_argument("--cache", default=None)
    ap.add_argument("--planned-n", type=int, default=None, help="see train.py --planned-n")
    ap.add_argument("--out", default=str(HERE / "results"))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--against", default=None, help="another run's stroke_eval.json: add this Stage III minus its Stage III, paired")
    args = ap.parse_args(argv)
    torch.set_num_threads(max(1, args.threads))
    command = "python -m callibench.baselines.callimaster.eval_stroke " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    conf = load_settings(args.config)
    t0 = time.time()
    models = {}
    for stage in ("stage2", "stage3"):
        models[stage], _ = load_predictor(Path(args.weights) / f"{stage}-{args.config}")
    px = models["stage2"].config.image_px

    synth = build_synth_strokes(args.root, args.split, image_px=px, max_strokes=args.n_synth, keep_trajectories=True,
                                planned_n=args.planned_n, cache=args.cache, progress=False)
    st3 = conf["stage3"]
    _, held = font_character_pools(int(st3["n_train_chars"]), int(st3["n_held_chars"]), seed=int(st3.get("pool_seed", 0)))
    font = build_font_strokes(held, image_px=px, render_px=int(st3["render_px"]), keep_full=True, max_strokes=args.n_font,
                              seed=10_000, pool_name="held-out")
    print(f"[{time.time() - t0:.0f} s] {len(synth)} synth strokes ({args.split}), {len(font)} held-out font strokes", flush=True)

    synth_target = render_s(synth.trajectories)
    font_target = [m.astype(np.float32) / 255.0 for m in font.targets_full]
    per: dict[str, dict[str, dict[str, np.ndarray]]] = {"synth": {}, "font": {}}
    inks: dict[str, dict[str, list[np.ndarray]]] = {"synth": {}, "font": {}}
    for stage, model in models.items():
        for name, s, targets in (("synth", synth, synth_target), ("font", font, font_target)):
            c, d = predict_strokes(model, s.images)
            trajs = [controls_to_trajectory(c[i], float(d[i])) for i in range(len(c))]
            ink = render_s(trajs)
            inks[name][stage] = ink
            m = {"ink_iou": np.array([iou(a, b) for a, b in zip(ink, targets)]),
                 "ink_cldice": np.array([cldice(a, b) for a, b in zip(ink, targets)])}
            if name == "synth":
                m["pose_rmse_mm"], m["orient_err_deg"] = pose_errors(c, synth.controls)
                m["duration_abs_err_s"] = np.abs(d - synth.durations)
            per[name][stage] = m
            print(f"[{time.time() - t0:.0f} s] {stage} {name}: " + ", ".join(f"{k} {v.mean():.4f}" for k, v in m.items()), flush=True)

    result = {
        "about": "g_phi per stage on held-out strokes (CalliTraj-synth is synthetic); see eval_stroke.py",
        "command": command,
        "root": str(args.root),
        "split": args.split,
        "synth": summarize(per["synth"]),
        "font": summarize(per["font"]),
        "data": {"synth": synth.sources, "font": dict(font.sources, chars="".join(held))},
        "skipped": {"synth": dict(synth.skipped), "font": dict(font.skipped)},
        "time_s": round(time.time() - t0, 1),
        "per_stroke": {name: {st: {k: [float(x) for x in v] for k, v in m.items()} for st, m in d.items()}
                       for name, d in per.items()},
    }
    if args.against:
        result["against"] = {"file": str(args.against),
                             "stage3_minus_their_stage3": paired_against(per, json.loads(Path(args.against).read_text("utf-8")), result["data"])}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "stroke_eval.json", json.dumps(result, indent=1, ensure_ascii=False) + "\n")
    atomic_write_text(out / "stroke_eval.md", _markdown(result))
    rows = []
    for name, s, targets in (("font", font, font_target), ("synth", synth, synth_target)):
        for i in range(min(4, len(s))):
            t = targets[i]
            key = s.keys[i] if name == "synth" else f"U+{ord(s.keys[i][0]):04X}{s.keys[i][1:]}"
            rows.append((f"{name} {key}", [_crop(x, t) for x in (t, inks[name]["stage2"][i], inks[name]["stage3"][i])]))
    _figure(out / "stroke_eval.png", rows, ["target ink", "Stage II (/s)", "Stage II+III (/s)"])
    print(_markdown(result))
    return 0


def _fmt(d: dict[str, float], nd: int = 3) -> str:
    return f"{d['mean']:.{nd}f} [{d['lo']:.{nd}f}, {d['hi']:.{nd}f}]"


def _markdown(r: dict[str, Any]) -> str:
    lines = [
        "# g_phi per stage on held-out strokes",
        "",
        f"Command: `{r['command']}`",
        "",
        "Means with 95 % bootstrap intervals (2000 resamples). synth = CalliTraj-synth (synthetic) "
        f"`{r['split']}` strokes; font = held-out non-test font strokes. Pose metrics at the 48 control times.",
        "",
        "| set | stage | n | pose RMSE (mm) | orient. err (deg) | /s ink IoU | /s clDice |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in ("synth", "font"):
        for stage in ("stage2", "stage3"):
            m = r[name][stage]
            pose = _fmt(m["pose_rmse_mm"], 2) if "pose_rmse_mm" in m else "-"
            ori = _fmt(m["orient_err_deg"], 2) if "orient_err_deg" in m else "-"
            label = "II" if stage == "stage2" else "II + III"
            lines.append(f"| {name} | {label} | {m['ink_iou']['n']} | {pose} | {ori} | {_fmt(m['ink_iou'])} | {_fmt(m['ink_cldice'])} |")
    lines += ["", "Paired difference, Stage II + III minus Stage II (bootstrap of the per-stroke differences; "
              "strokes where Stage II + III is higher / equal / lower; higher is better for IoU and clDice, worse for the errors):", ""]
    lines += ["| set | metric | difference | higher / equal / lower |", "|---|---|---|---|"]
    for name in ("synth", "font"):
        for k, d in r[name]["stage3_minus_stage2"].items():
            lines.append(f"| {name} | {k} | {_fmt(d)} | {d['wins']} / {d['ties']} / {d['losses']} |")
    if "against" in r:
        lines += ["", f"Paired difference, this run's Stage II + III minus that of `{r['against']['file']}` on the same strokes:", "",
                  "| set | metric | difference | higher / equal / lower |", "|---|---|---|---|"]
        for name, diff in r["against"]["stage3_minus_their_stage3"].items():
            for k, d in diff.items():
                lines.append(f"| {name} | {k} | {_fmt(d)} | {d['wins']} / {d['ties']} / {d['losses']} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
