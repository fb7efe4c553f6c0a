"""Regenerate ``weights/<config>_reference.json``: the committed weights' decoded visit sequences
on three synthetic shapes (a cross, an L, a ring), so a refactor that changes predictions is seen
(``tests/test_ghtr.py`` compares with them).

    python -m callibench.baselines.ghtr.reference
"""

from __future__ import annotations

import json

import numpy as np

from callibench.atomic import atomic_write_text

from .graph import build_graph
from .method import CONFIG, HERE, GHTRMethod
from .model import decode_greedy

__all__ = ["reference_shapes", "reference_outputs", "main"]


def reference_shapes() -> dict[str, np.ndarray]:
    """Synthetic (labelled so) 256 px coverage images: cross, L and ring."""
    H = W = 256
    cross = np.zeros((H, W), np.float32)
    cross[120:136, 40:216] = 1
    cross[40:216, 120:136] = 1
    L = np.zeros((H, W), np.float32)
    L[40:200, 60:76] = 1
    L[184:200, 60:200] = 1
    yy, xx = np.mgrid[:H, :W]
    r = np.hypot(yy - 127.5, xx - 127.5)
    ring = ((r < 80) & (r > 64)).astype(np.float32)
    return {"synthetic-cross": cross, "synthetic-L": L, "synthetic-ring": ring}


def reference_outputs(method: GHTRMethod) -> dict[str, dict]:
    """{shape: {"nodes": [...], "widths_px": [...], "penup": [...], "capped": bool}}."""
    method.setup()
    out = {}
    for name, im in reference_shapes().items():
        n, w, p, capped = decode_greedy(method.net, build_graph(im, method.gcfg))
        out[name] = {"nodes": n.tolist(), "widths_px": [round(float(x), 6) for x in w], "penup": p.tolist(), "capped": capped}
    return out


def main() -> int:
    m = GHTRMethod()
    path = HERE / "weights" / f"{CONFIG['config']}_reference.json"
    atomic_write_text(path, json.dumps({"weights": CONFIG["weights"], "outputs": reference_outputs(m)}, indent=1) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
