"""Forward-model speed: the neural surrogate + soft renderer against the particle simulator,
on the same trajectories, batched the same way, on this CPU.

Per trajectory (wall time of the batch / batch size), both sides at batch B and at batch 1:

* contact states: ``simulate_batch(..., ink=False)`` vs S_psi's forward;
* states + 256 x 256 ink: ``simulate_batch(..., ink=True)`` vs S_psi + ``render_states``;
* forward + backward: S_psi + renderer + eq. (6) image loss, backward to the trajectory
  (positions and quaternions) with the surrogate frozen (the simulator has no backward), with
  the renderer of the reference implementation (``RasterSettings(backend="torch")``, the chunked
  torch renderer this benchmark timed before the native window kernel) and with the default
  renderer at each training resolution (``--train-px``, default 256 and 128: rendered on
  :func:`training_canvas` against the target area-averaged to it). The reference renderer runs
  with the loss as it was (``image_loss(backend="torch")``, the autograd expression), the default
  renderer with the default (native) loss; both compute the target's boundary weights inside the
  step, as a training step does. ``speedup_fwd_bwd_<px>`` is the
  torch renderer's time over the default renderer's (both with the surrogate's default scan), and
  ``speedup_fwd_bwd_<px>_vs_before`` the time of the forward model as it was before the native
  kernels (torch renderer and the chunked torch scan, ``scan="sequential"``) over the default one,
  at the same batch in the same run.

Trajectories: the train split of ``--data`` (default: a fresh demo root), each resampled
uniformly in time to the surrogate's rate (120 Hz) and cut to a window of T frames starting
10 frames before its first pressed frame (z < 0), so both sides see real writing at the
rate the surrogate works at (a log shorter than T is resampled to T frames over its whole
duration instead); cycled up to B. Ratios are simulator time / surrogate time from the same
run. Threads: ``--threads`` for torch; the simulator runs its own (numpy) code.

    .venv/bin/python benchmarks/forward.py --batch 32 --frames 384 [--data ROOT] [--checkpoint DIR] [--threads 1]
        [--train-px 256 128] [--skip-batch1]
    .venv/bin/python benchmarks/forward.py --step-cost --batch 4 --frames 1600 --repeat 3   # Stage I step cost
"""

from __future__ import annotations

import argparse
import contextlib
import json
import tempfile
from pathlib import Path

import numpy as np
import torch

from _timing import best_seconds


@contextlib.contextmanager
def _scan(model, method: str):
    """Temporarily run every Mamba block of ``model`` with scan ``method``."""
    from callibench.forward.mamba import Mamba

    blocks = [m for m in model.modules() if isinstance(m, Mamba)]
    old = [m.scan for m in blocks]
    for m in blocks:
        m.scan = method
    try:
        yield
    finally:
        for m, o in zip(blocks, old):
            m.scan = o


def _window(traj, rate_hz: float, T: int):
    """``traj`` at ``rate_hz``, frames [s, s + T) with s 10 frames before the first pressed one;
    a trajectory shorter than T frames at that rate is resampled to T frames over its duration."""
    from callibench.trajectory import Trajectory

    tr = traj.resample_time(rate_hz)
    if len(tr) < T:
        return traj.resample_time(n=T)
    down = np.nonzero(tr.pos[:, 2] < 0)[0]
    s = min(max(0, int(down[0]) - 10) if len(down) else 0, len(tr) - T)
    return Trajectory(tr.t[s : s + T], tr.pos[s : s + T], tr.quat[s : s + T])


def step_cost(batch: int, frames: int, repeat: int) -> None:
    """Cost of one Stage I optimiser step (forward + eq. 4 + backward + AdamW) for each built-in config,
    with the native scan and with the chunked torch scan, on a synthetic batch (batch x frames poses)."""
    from callibench.contact import STATE_DIM
    from callibench.forward.surrogate import CONFIGS, ContactSurrogate, surrogate_loss

    g = torch.Generator().manual_seed(0)
    pos = torch.cumsum(torch.randn(batch, frames, 3, generator=g) * 0.2, 1) + torch.tensor([40.0, 40, 0])
    quat = torch.nn.functional.normalize(torch.tensor([0.1, 0, 0, 1.0]) + 0.02 * torch.randn(batch, frames, 4, generator=g), dim=-1)
    st = torch.zeros(batch, frames, STATE_DIM)
    st[..., 0] = (torch.rand(batch, frames, generator=g) > 0.4).float()
    st[..., 3] = 1.0
    rows = {}
    for name, cfg in CONFIGS.items():
        for scan in ("auto", "sequential"):
            torch.manual_seed(0)
            model = ContactSurrogate(cfg)
            opt = torch.optim.AdamW(model.parameters(), lr=1e-3)

            def one():
                loss = surrogate_loss(model(pos, quat), st)["loss"]
                opt.zero_grad()
                loss.backward()
                opt.step()

            with _scan(model, scan):
                t = best_seconds(one, repeat)
            rows[f"{name}_{scan}"] = t
            print(f"Stage I step, {name} ({cfg.n_blocks} blocks, width {cfg.d_model}), scan {scan}: {t:.3f} s "
                  f"(batch {batch} x {frames} frames)", flush=True)
    print(json.dumps(rows, sort_keys=True))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--frames", type=int, default=384)
    ap.add_argument("--checkpoint", type=Path, default=Path(__file__).resolve().parents[1] / "callibench/assets/surrogate/small")
    ap.add_argument("--config", choices=["checkpoint", "small", "paper"], default="checkpoint",
                    help="time the checkpoint's model or an untrained model of a built-in config")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=1, help="repeats of the surrogate timings (best of)")
    ap.add_argument("--data", type=Path, default=None, help="dataset root (default: a fresh demo root)")
    ap.add_argument("--train-px", type=int, nargs="+", default=[256, 128], help="training resolutions timed (px)")
    ap.add_argument("--skip-batch1", action="store_true", help="time batch B only (not also batch 1)")
    ap.add_argument("--step-cost", action="store_true",
                    help="only time one Stage I step per config and scan (batch --batch x --frames poses), then exit")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.step_cost:
        step_cost(args.batch, args.frames, max(args.repeat, 1))
        return

    from callibench.canvas import DEFAULT_CANVAS
    from callibench.data.dataset import CalliTrajDataset
    from callibench.data.demo import write_demo_root
    from callibench.forward.raster import RasterSettings, downsample_coverage, image_loss, render_states, training_canvas
    from callibench.forward.surrogate import CONFIGS, ContactSurrogate, load_checkpoint
    from callibench.sim import BrushParams, simulate_batch

    root = args.data or write_demo_root(Path(tempfile.mkdtemp()) / "demo")
    base = [s.trajectory for s in CalliTrajDataset(root, "train")]
    if args.config == "checkpoint":
        model, _ = load_checkpoint(args.checkpoint)
    else:
        torch.manual_seed(0)
        model = ContactSurrogate(CONFIGS[args.config]).eval()
    windows = [_window(tr, model.config.rate_hz, args.frames) for tr in base]
    trajs = [windows[i % len(windows)] for i in range(args.batch)]
    for p in model.parameters():
        p.requires_grad_(False)
    canvas = DEFAULT_CANVAS
    params = BrushParams()

    pos_all = torch.tensor(np.stack([t.pos for t in trajs]), dtype=torch.float32)
    quat_all = torch.tensor(np.stack([t.quat for t in trajs]), dtype=torch.float32)
    with torch.no_grad():
        target = render_states(*[model(pos_all, quat_all)[k] for k in ("c", "mu", "sigma", "F")], canvas)
    target = (target > 0.5).float().roll(3, dims=-1)  # some ink image to fit against

    # One untimed call of each surrogate path first: lazy imports and allocator warm-up.
    with torch.no_grad():
        o = model(pos_all[:1], quat_all[:1])
        render_states(o["c"], o["mu"], o["sigma"], o["F"], canvas)
    p0 = pos_all[:1].clone().requires_grad_()
    o = model(p0, quat_all[:1])
    image_loss(render_states(o["c"], o["mu"], o["sigma"], o["F"], canvas), target[:1])["loss"].backward()

    reference = RasterSettings(backend="torch")
    targets = {px: downsample_coverage(target, px) for px in args.train_px}
    rows = {}
    for B in ((args.batch,) if args.skip_batch1 else (args.batch, 1)):
        sl = slice(0, B)
        pos, quat, tgt = pos_all[sl], quat_all[sl], target[sl]

        def sur_states():
            with torch.no_grad():
                model(pos, quat)

        def sur_ink():
            with torch.no_grad():
                o = model(pos, quat)
                render_states(o["c"], o["mu"], o["sigma"], o["F"], canvas)

        def sur_fb(settings=RasterSettings(), px=canvas.px):
            p = pos.clone().requires_grad_()
            q = quat.clone().requires_grad_()
            o = model(p, q)
            ink = render_states(o["c"], o["mu"], o["sigma"], o["F"], training_canvas(canvas, px), settings)
            # The reference renderer with the loss as it was (the autograd expression); the default with
            # the default (native) loss.
            loss_backend = "torch" if settings.backend == "torch" else "auto"
            tg = targets[px][sl] if px in targets else downsample_coverage(tgt, px)
            image_loss(ink, tg, backend=loss_backend)["loss"].backward()

        def sur_ink_ref():
            with torch.no_grad():
                o = model(pos, quat)
                render_states(o["c"], o["mu"], o["sigma"], o["F"], canvas, reference)

        t_sim_states = best_seconds(lambda: simulate_batch(trajs[sl], params, canvas, 0, ink=False), 1)
        t_sim_ink = best_seconds(lambda: simulate_batch(trajs[sl], params, canvas, 0, ink=True), 1)
        t_s = best_seconds(sur_states, args.repeat)
        t_i = best_seconds(sur_ink, args.repeat)
        t_i_ref = best_seconds(sur_ink_ref, args.repeat)
        t_fb_ref = best_seconds(lambda: sur_fb(reference), args.repeat)
        # Today's forward model before the native kernels: torch renderer and the chunked torch scan.
        with _scan(model, "sequential"):
            t_fb_old = best_seconds(lambda: sur_fb(reference), args.repeat)
        t_fb = {px: best_seconds(lambda: sur_fb(RasterSettings(), px), args.repeat) for px in args.train_px}
        r = {
            "sim_states_s": t_sim_states / B, "sur_states_s": t_s / B, "ratio_states": t_sim_states / t_s,
            "sim_ink_s": t_sim_ink / B, "sur_ink_s": t_i / B, "ratio_ink": t_sim_ink / t_i,
            "sur_ink_reference_s": t_i_ref / B, "ratio_ink_reference": t_sim_ink / t_i_ref,
            "sur_fwd_bwd_reference_s": t_fb_ref / B,
        }
        r["sur_fwd_bwd_before_s"] = t_fb_old / B
        for px, t in t_fb.items():
            r[f"sur_fwd_bwd_{px}_s"] = t / B
            r[f"speedup_fwd_bwd_{px}"] = t_fb_ref / t
            r[f"speedup_fwd_bwd_{px}_vs_before"] = t_fb_old / t
        rows[f"batch{B}"] = r
        print(f"batch {B} x {args.frames} frames, per trajectory (s), torch threads {args.threads}, model {model.config.name}:")
        print(f"  contact states : simulator {r['sim_states_s']:.4f}  surrogate {r['sur_states_s']:.4f}  ratio {r['ratio_states']:.1f}x")
        print(f"  states + ink   : simulator {r['sim_ink_s']:.4f}  surrogate+renderer {r['sur_ink_s']:.4f}  ratio {r['ratio_ink']:.1f}x"
              f"  (reference renderer {r['sur_ink_reference_s']:.4f}, ratio {r['ratio_ink_reference']:.1f}x)")
        print(f"  fwd + bwd      : surrogate+renderer+loss at {canvas.px} px, torch renderer + torch scan (before) "
              f"{r['sur_fwd_bwd_before_s']:.4f}, torch renderer {r['sur_fwd_bwd_reference_s']:.4f}")
        for px in t_fb:
            print(f"                   default renderer at {px} px {r[f'sur_fwd_bwd_{px}_s']:.4f}  speedup "
                  f"{r[f'speedup_fwd_bwd_{px}']:.1f}x over the torch renderer, {r[f'speedup_fwd_bwd_{px}_vs_before']:.1f}x over before")
    print(json.dumps(rows, sort_keys=True))


if __name__ == "__main__":
    main()
