"""The one training loop (callibench.training): seeded, resumable after a real kill, refusing a
mismatched checkpoint, progress bar, Stage I on it, and DDP under torchrun equal to one process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from callibench.training import CheckpointMismatch, LoopConfig, TensorData, fit, lr_factor

REPO = Path(__file__).resolve().parents[1]

# A tiny regression learner, float64 so that the comparisons below are about the loop, not rounding.
LEARNER = textwrap.dedent(
    """
    import numpy as np, torch
    from callibench.training import LoopConfig, TensorData, fit

    def make(n=29, seed=0):
        g = torch.Generator().manual_seed(123)
        x = torch.randn(n, 3, generator=g, dtype=torch.float64)
        y = torch.sin(x @ torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64))[:, None]
        torch.manual_seed(seed)
        model = torch.nn.Sequential(torch.nn.Linear(3, 16), torch.nn.Tanh(), torch.nn.Linear(16, 1)).double()
        return model, TensorData(x, y)

    def loss(model, batch):
        x, y = batch
        err = ((model(x) - y) ** 2).mean()
        return {"loss": err, "mae": (model(x) - y).abs().mean()}
    """
)


def _learner():
    ns: dict = {}
    exec(LEARNER, ns)
    return ns["make"], ns["loss"]


def _params(model):
    return torch.cat([p.detach().reshape(-1) for p in model.parameters()])


def test_lr_schedule_warmup_then_cosine_to_floor():
    assert lr_factor(0, 100) == pytest.approx(1 / 11)
    assert lr_factor(10, 100) == pytest.approx(1.0)
    assert lr_factor(99, 100, floor=0.05) == pytest.approx(0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * 88 / 89)))
    f = [lr_factor(s, 100) for s in range(11, 100)]
    assert all(a >= b for a, b in zip(f, f[1:]))


def test_seeded_runs_are_identical_and_seeds_differ(tmp_path):
    make, loss = _learner()
    cfg = LoopConfig(epochs=3, batch_size=5, lr=1e-2, progress=False)
    m1, data = make()
    r1 = fit(m1, loss, data, cfg, tmp_path / "a", resume=False, log=lambda s: None)
    m2, data = make()
    fit(m2, loss, data, cfg, tmp_path / "b", resume=False, log=lambda s: None)
    assert torch.equal(_params(m1), _params(m2))
    m3, data = make()
    fit(m3, loss, data, LoopConfig(epochs=3, batch_size=5, lr=1e-2, seed=1, progress=False), tmp_path / "c", log=lambda s: None)
    assert not torch.equal(_params(m1), _params(m3))
    assert r1.step == 3 * 6 and r1.finished and len(r1.rows) == 3
    assert r1.rows[-1]["train_loss"] < r1.rows[0]["train_loss"]
    logged = [json.loads(line) for line in (tmp_path / "a" / "train_log.jsonl").read_text().splitlines()]
    assert logged == json.loads(json.dumps(r1.rows))
    ck = json.loads((tmp_path / "a" / "last.json").read_text())
    assert ck["step"] == 18 and ck["run_config"]["data_hash"] == "" and "callibench" in ck["code_version"]


KILLED = LEARNER + textwrap.dedent(
    """
    import os, signal, sys
    out, kill_at = sys.argv[1], int(sys.argv[2])
    model, data = make()
    calls = [0]
    def dying_loss(m, b):
        calls[0] += 1
        if calls[0] == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)  # a real kill: no cleanup, no final checkpoint
        return loss(m, b)
    fit(model, dying_loss, data, LoopConfig(epochs=4, batch_size=6, lr=1e-2, checkpoint_every=4, progress=False), out,
        run_info={"width": 16}, data_hash="h", command="test")
    """
)


def test_resume_after_kill_gives_the_uninterrupted_parameters(tmp_path):
    script = tmp_path / "killed.py"
    script.write_text(KILLED)
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, str(script), str(out), "11"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == -9, p.stderr
    assert json.loads((out / "last.json").read_text())["step"] == 8  # last checkpoint before the kill at step 11
    make, loss = _learner()
    cfg = LoopConfig(epochs=4, batch_size=6, lr=1e-2, checkpoint_every=4, progress=False)
    resumed, data = make()
    msgs: list[str] = []
    res = fit(resumed, loss, data, cfg, out, run_info={"width": 16}, data_hash="h", command="test", log=msgs.append)
    assert res.resumed_from == 8 and any("resuming" in m for m in msgs)
    whole, data = make()
    ref = fit(whole, loss, data, cfg, tmp_path / "whole", run_info={"width": 16}, data_hash="h", log=lambda s: None)
    assert torch.equal(_params(resumed), _params(whole))
    assert [r["train_loss"] for r in res.rows] == pytest.approx([r["train_loss"] for r in ref.rows], rel=1e-12)
    # max_steps splits a run into sessions the same way.
    split, data = make()
    fit(split, loss, data, LoopConfig(epochs=4, batch_size=6, lr=1e-2, max_steps=7, progress=False), tmp_path / "s",
        run_info={"width": 16}, data_hash="h", log=lambda s: None)
    split, data = make()
    r = fit(split, loss, data, cfg, tmp_path / "s", run_info={"width": 16}, data_hash="h", log=lambda s: None)
    assert r.resumed_from == 7 and torch.equal(_params(split), _params(whole))


def test_mismatched_checkpoint_is_refused_naming_the_fields(tmp_path):
    make, loss = _learner()
    m, data = make()
    fit(m, loss, data, LoopConfig(epochs=1, batch_size=5, progress=False), tmp_path, run_info={"width": 16},
        data_hash="aaa", log=lambda s: None)
    m, data = make()
    with pytest.raises(CheckpointMismatch) as e:
        fit(m, loss, data, LoopConfig(epochs=1, batch_size=5, lr=2e-3, progress=False), tmp_path, run_info={"width": 32},
            data_hash="bbb", log=lambda s: None)
    msg = str(e.value)
    assert "loop.lr: checkpoint 0.001, now 0.002" in msg and "run.width" in msg and "data_hash" in msg
    other = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1)).double()
    with pytest.raises(CheckpointMismatch, match=r"parameters\.0\.weight: checkpoint \[16, 3\], now \[8, 3\]"):
        fit(other, loss, data, LoopConfig(epochs=1, batch_size=5, progress=False), tmp_path, run_info={"width": 16},
            data_hash="aaa", log=lambda s: None)
    # Settings that do not change the result may differ (device, checkpoint spacing, max_steps, progress).
    m, data = make()
    fit(m, loss, data, LoopConfig(epochs=1, batch_size=5, checkpoint_every=2, progress=False), tmp_path,
        run_info={"width": 16}, data_hash="aaa", log=lambda s: None)


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="device"):
        LoopConfig(device="tpu")
    with pytest.raises(ValueError, match="batch_size"):
        LoopConfig(batch_size=0)
    make, loss = _learner()
    m, _ = make()
    with pytest.raises(ValueError, match="no samples"):
        fit(m, loss, TensorData(torch.zeros(0, 3)), LoopConfig(progress=False), "unused", resume=False)


def test_progress_bar_shows_loss_and_rate(tmp_path, capsys):
    make, loss = _learner()
    m, data = make()
    fit(m, loss, data, LoopConfig(epochs=2, batch_size=5), tmp_path, log=lambda s: None)
    err = capsys.readouterr().err
    assert "loss=" in err and "samples_s=" in err and "12/12" in err


def test_stage1_on_the_loop_equals_a_plain_training_loop():
    """Stage I through fit() gives the weights of the loop it had before (written out plainly here):
    torch.manual_seed, per-epoch numpy permutations, AdamW, LambdaLR warm-up + cosine, clip."""
    import dataclasses
    import math

    from callibench.contact import STATE_DIM
    from callibench.forward.stage1 import TeacherData, TrainSettings, train_surrogate
    from callibench.forward.surrogate import CONFIGS, ContactSurrogate, Normalization, surrogate_loss

    torch.set_num_threads(1)
    tiny = dataclasses.replace(CONFIGS["small"], d_model=16, n_blocks=1, d_state=4)
    rng = np.random.default_rng(0)
    N, T = 7, 20
    pos = (np.cumsum(rng.normal(0, 0.3, (N, T, 3)), 1) + [40, 40, 0]).astype(np.float32)
    quat = np.tile([0, 0, 0, 1.0], (N, T, 1)).astype(np.float32)
    quat[..., 0] += rng.normal(0, 0.05, (N, T)).astype(np.float32)
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    states = rng.normal(0, 0.3, (N, T, STATE_DIM)).astype(np.float32)
    states[..., 0] = rng.random((N, T)) > 0.5
    states[..., 3] = np.abs(states[..., 3]) + 1
    lengths = rng.integers(10, T + 1, N)
    lengths[0] = T
    data = TeacherData(pos, quat, states, lengths, np.array([f"s{i}" for i in range(N)]), {})
    data.states[~data.mask] = 0
    st = TrainSettings(epochs=3, batch_size=3, seed=0)
    model, rows = train_surrogate(data, tiny, st, log=lambda s: None)

    torch.manual_seed(0)
    ref = ContactSurrogate(tiny, Normalization.fit(data.pos.astype(np.float64), data.mask))
    opt = torch.optim.AdamW(ref.parameters(), lr=st.lr, weight_decay=st.weight_decay)
    spe = math.ceil(N / st.batch_size)
    total = st.epochs * spe
    warm = min(20, total // 10 + 1)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: (s + 1) / warm if s < warm else 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * (s - warm) / max(1, total - warm))))
    prng = np.random.default_rng(0)
    P, Q, S, M = (torch.from_numpy(a) for a in (data.pos, data.quat, data.states, data.mask))
    for _ in range(st.epochs):
        perm = prng.permutation(N)
        for s in range(spe):
            idx = torch.from_numpy(perm[s * st.batch_size : (s + 1) * st.batch_size])
            Tb = int(data.lengths[idx.numpy()].max())
            loss = surrogate_loss(ref(P[idx, :Tb], Q[idx, :Tb]), S[idx, :Tb], M[idx, :Tb])["loss"]
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(ref.parameters(), st.grad_clip)
            opt.step()
            sched.step()
    for (k, a), b in zip(model.state_dict().items(), ref.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-7, msg=k)
    assert len(rows) == 3


DDP = LEARNER + textwrap.dedent(
    """
    import os, sys
    model, data = make(n=40)
    res = fit(model, loss, data, LoopConfig(epochs=2, batch_size=8, lr=1e-2, progress=False), sys.argv[1],
              log=lambda s: None)
    if int(os.environ.get("RANK", 0)) == 0:
        torch.save(torch.cat([p.detach().reshape(-1) for p in model.parameters()]), sys.argv[2])
    """
)

PROBE = textwrap.dedent(
    """
    import torch, torch.distributed as dist
    dist.init_process_group("gloo")
    t = torch.ones(1)
    dist.all_reduce(t)
    assert t.item() == dist.get_world_size()
    dist.destroy_process_group()
    """
)


def _torchrun(script: Path, *args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", str(script), *args]
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout, env=env)


def test_ddp_two_cpu_processes_equal_one_process_with_the_doubled_batch(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text(PROBE)
    try:
        p = _torchrun(probe, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as e:
        pytest.skip(f"torchrun cannot start 2 gloo processes here: {e}")
    if p.returncode != 0:
        pytest.skip("torchrun cannot start 2 gloo processes here: " + (p.stderr.strip().splitlines() or ["?"])[-1])
    script = tmp_path / "ddp.py"
    script.write_text(DDP)
    p = _torchrun(script, str(tmp_path / "ddp"), str(tmp_path / "ddp.pt"))
    assert p.returncode == 0, p.stderr[-3000:]
    one = subprocess.run([sys.executable, str(script), str(tmp_path / "one"), str(tmp_path / "one.pt")], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert one.returncode == 0, one.stderr[-3000:]
    a, b = torch.load(tmp_path / "ddp.pt"), torch.load(tmp_path / "one.pt")
    torch.testing.assert_close(a, b, rtol=0, atol=1e-5)
    start, _ = _learner()[0](n=40)
    assert (a - _params(start)).abs().max() > 1e-2  # it trained
    # The checkpoint records the world size it was written with.
    assert json.loads((tmp_path / "ddp" / "last.json").read_text())["world_size"] == 2


def test_runner_arguments_record_the_quoted_command_and_set_threads() -> None:
    """The shared CLI flags of every training runner: the command is the prog plus the shell-quoted
    argv (so it can be pasted back), --threads reaches torch, --run-dir is required."""
    import argparse
    import shlex

    from callibench.training import add_runner_arguments, parse_runner_args

    ap = argparse.ArgumentParser(prog="python -m some.runner")
    ap.add_argument("--config", default="small")
    add_runner_arguments(ap)
    before = torch.get_num_threads()
    try:
        args = parse_runner_args(ap, ["--run-dir", "runs/a b", "--threads", "1", "--max-steps", "7", "--config", "paper"])
        assert args.command == "python -m some.runner --run-dir 'runs/a b' --threads 1 --max-steps 7 --config paper"
        assert shlex.split(args.command)[3:5] == ["--run-dir", "runs/a b"]
        assert (args.run_dir, args.max_steps, args.device, args.seed, args.quiet) == ("runs/a b", 7, "cpu", 0, False)
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
    with pytest.raises(SystemExit):
        parse_runner_args(ap, ["--config", "small"])  # no --run-dir
