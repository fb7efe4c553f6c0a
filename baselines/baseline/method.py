"""``baseline``: the paper's Baseline, a centerline method (scored under /m and /s).

Per image (float32 (H, W) coverage, 1 = ink, on ``canvas``):

1. CalliMaster's input checks (:func:`callibench.baselines.callimaster.method.check_image`: 2-D,
   square, the canvas's shape, finite in [0, 1], not inverted); each failure raises ValueError,
   which the evaluation records as the sample's failure with the message.
2. The image is area-resized to the config's ``image_px`` and turned into X = [I, S, D]
   (:func:`callibench.baselines.callimaster.character.prepare_input`). **Blank**: no pixel
   reaching coverage 0.5 after resizing is refused ("no ink").
3. The network (:class:`.model.BaselinePredictor`) gives T = 384 points with xy, width and pen
   probability; :func:`.model.to_centerline` turns the runs of pen-down points into strokes in
   order, scaled from the 80 mm training cell to ``canvas.size_mm``.
4. **No NaN leaves predict**: non-finite outputs raise ValueError (a recorded failure). A
   prediction with no pen-down point is refused the same way ("no stroke").

Weights: ``weights/baseline-<CONFIG_NAME>``, ``CONFIG_NAME`` = ``small-anchored`` from method
version 2 (session 5: the anchored xy head; version 1 was ``small``, whose checkpoint stays committed
and loads with ``config="small"``); a checkpoint of another config than ``config.json``'s
``configs.<CONFIG_NAME>.model`` is refused in :meth:`setup`, naming the differing fields; missing weights
raise FileNotFoundError naming the training command.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from callibench.canvas import Canvas
from callibench.methods import Method
from callibench.trajectory import Centerline

__all__ = ["BaselineMethod", "CELL_MM"]

HERE = Path(__file__).resolve().parent
CONFIG_NAME = "small-anchored"
CELL_MM = 80.0  # side of the training cell (the default canvas the font targets were made on), mm
CONFIG_VERSIONS = {"small": "1", "small-anchored": "2"}  # method version of each config's checkpoint (v1: session 4)
METHOD_VERSION = CONFIG_VERSIONS[CONFIG_NAME]


class BaselineMethod(Method):
    """CalliMaster's f_theta trunk -> xy / width / pen-down per query -> a Centerline (module docstring)."""

    name = "baseline"
    version = METHOD_VERSION
    output = "centerline"
    uses_reference = False

    def __init__(self, weights: str | Path | None = None, config: str = CONFIG_NAME) -> None:
        from .train import load_settings

        self.expect_dict = load_settings(config)["model"]
        self.weights_path = Path(weights) if weights is not None else HERE / "weights" / f"baseline-{config}"
        f = self.weights_path / "model.safetensors"
        self.version = f"{CONFIG_VERSIONS.get(config, METHOD_VERSION)}+{hashlib.sha256(f.read_bytes()).hexdigest()[:8] if f.is_file() else 'missing'}"
        self.net = None
        self.device = "cpu"

    def setup(self, device: str = "cpu") -> None:
        """Load the weights (FileNotFoundError naming the training command when absent;
        BaselineCheckpointError naming the fields when of another config)."""
        from callibench.baselines.callimaster.character import CharConfig

        from .model import load_baseline

        if self.net is None:
            self.net, self.ckpt = load_baseline(self.weights_path, expect=CharConfig.from_dict(self.expect_dict))
            self.net.to(device)
        self.device = device

    def predict(self, image: np.ndarray, canvas: Canvas, *, sample_id: str) -> Centerline:
        """Centerline (mm, paper frame, widths mm) of ``image`` (H, W) coverage; see the module docstring."""
        import torch

        from callibench.baselines.callimaster.character import prepare_input
        from callibench.baselines.callimaster.method import check_image

        from .model import to_centerline

        try:
            img = check_image(image, canvas)
        except ValueError as e:
            raise ValueError(str(e).replace("callimaster:", "baseline:", 1)) from None
        if self.net is None:
            self.setup(self.device)
        X = prepare_input(img, self.net.config)
        if not (X[0] >= 0.5).any():
            raise ValueError(f"baseline: no ink in the image (no pixel reaches coverage 0.5 at {self.net.config.image_px} px)")
        with torch.no_grad():
            out = self.net(torch.from_numpy(X)[None].to(self.device))
        xy, w, p = (v[0].double().cpu().numpy() for v in (out["xy"], out["width"], torch.sigmoid(out["pen_logit"])))
        cl = to_centerline(xy, w, p, canvas.size_mm, CELL_MM)
        if len(cl) == 0:
            raise ValueError("baseline: the network put the pen down nowhere (no stroke); no prediction is returned")
        return cl
