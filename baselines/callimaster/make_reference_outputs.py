"""Regenerate ``weights/reference_outputs.safetensors``: the committed g_phi checkpoints' outputs on a
fixed input batch, so a refactor that changes their predictions is caught by
``tests/test_callimaster_stroke.py`` (run this only when a change of predictions is intended).

    python -m callibench.baselines.callimaster.make_reference_outputs
"""

from __future__ import annotations

import torch

from .stroke import load_predictor
from .train import HERE

STAGES = ("stage2-small", "stage3-small")
REFERENCE = HERE / "weights" / "reference_outputs.safetensors"


def reference_input() -> torch.Tensor:
    """A fixed batch (3, 96, 96): two seeded random coverage images and one drawn bar."""
    g = torch.Generator().manual_seed(1234)
    x = torch.rand(3, 96, 96, generator=g) ** 8
    x[2] = 0.0
    x[2, 40:46, 20:70] = 1.0
    return x


@torch.no_grad()
def outputs() -> dict[str, torch.Tensor]:
    x = reference_input()
    out = {}
    for name in STAGES:
        model, _ = load_predictor(HERE / "weights" / name)
        o = model(x)
        controls, dur = model.decode(o)
        out[f"{name}.alpha"] = o["alpha"].contiguous()
        out[f"{name}.controls"] = controls.contiguous()
        out[f"{name}.duration"] = dur.contiguous()
    return out


def main() -> int:
    from safetensors.torch import save_file

    tmp = REFERENCE.with_suffix(".tmp")
    save_file(outputs(), str(tmp))
    tmp.replace(REFERENCE)
    print(f"wrote {REFERENCE}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
