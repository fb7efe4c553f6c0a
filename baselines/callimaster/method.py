"""``callimaster``: CalliMaster's whole-character predictor f_theta as a 6-DoF method (scored under /s).

Per image (float32 (H, W) coverage, 1 = ink, on ``canvas``):

1. Checks (each raises ValueError, which the evaluation records as the sample's failure, naming
   the problem and the fix): a 2-D, square, finite image in [0, 1] whose shape is the canvas's;
   **polarity**: ink must be the minority and the border paper. An image whose mean coverage is
   above 0.5 or whose one-pixel border is mostly (> 50 %) ink above 0.5 is refused as inverted
   (ink = 0, paper = 1: invert it with ``1 - image``); **blank**: no pixel reaching the
   binarisation threshold 0.5 after resizing is refused ("no ink").
2. **Size**: any square image is area-resized (OpenCV INTER_AREA) to the config's ``image_px``
   (128 for ``small``) before ``X = [I, S, D]`` is computed; the network's positions are in the
   80 mm cell it was trained on and are scaled by ``canvas.size_mm / 80`` in x and y (heights
   and orientations unchanged).
3. f_theta -> T = 384 points: xyz mm, rotation by Gram–Schmidt of the 6-D output, contact
   probability and duration; the :class:`Trajectory` has t = linspace(0, duration, 384) s,
   quaternions xyzw (``geometry.matrix_to_quat``), contact = probability > 0.5.
4. **No NaN leaves predict**: non-finite network outputs raise ValueError (recorded failure).

Weights: ``weights/char-stage5-<CONFIG_NAME>`` (Stage V); when that folder is absent, Stage IV's
``weights/char-stage4-<CONFIG_NAME>`` and the version says ``stage4-fallback``. ``CONFIG_NAME`` is
``small-anchored`` from method version 2 (session 5: the anchored position head; version 1 was
``small``, whose checkpoints stay committed and loadable with ``weights=``). A checkpoint of another
config than ``config.json``'s ``character.configs.<CONFIG_NAME>.model`` is refused in :meth:`setup`,
naming the differing fields. ``callimaster-stage4`` (:class:`CallimasterStage4Method`) always
loads the Stage IV weights (the stage-by-stage comparison).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from callibench.canvas import Canvas
from callibench.methods import Method
from callibench.trajectory import Trajectory

__all__ = ["CallimasterMethod", "CallimasterStage4Method", "check_image", "CELL_MM"]

HERE = Path(__file__).resolve().parent
CONFIG_NAME = "small-anchored"
CELL_MM = 80.0
METHOD_VERSION = "2"  # 2: config small-anchored (session 5); 1: small


def check_image(image: np.ndarray, canvas: Canvas) -> np.ndarray:
    """The method's input checks (module docstring, step 1); returns the image as float32 (H, W)."""
    img = np.asarray(image)
    if img.ndim != 2 or img.size == 0:
        raise ValueError(f"callimaster: image must be a 2-D (H, W) coverage array, got shape {img.shape}")
    if not np.issubdtype(img.dtype, np.floating):
        raise ValueError(f"callimaster: image must be floating coverage in [0, 1] (1 = ink), got dtype {img.dtype}")
    if img.shape[0] != img.shape[1]:
        raise ValueError(f"callimaster: image must be square (a character cell), got {img.shape}; pad it to a square cell")
    if tuple(img.shape) != tuple(canvas.shape):
        raise ValueError(f"callimaster: image shape {img.shape} differs from the canvas's {canvas.shape}; pass the canvas of this image")
    if not np.all(np.isfinite(img)) or img.min() < 0.0 or img.max() > 1.0:
        raise ValueError("callimaster: image must hold finite coverage values in [0, 1] (1 = ink)")
    border = np.concatenate([img[0], img[-1], img[1:-1, 0], img[1:-1, -1]])
    if float(img.mean()) > 0.5 or float((border > 0.5).mean()) > 0.5:
        raise ValueError(f"callimaster: the image looks inverted (mean coverage {img.mean():.2f}, border ink "
                         f"{(border > 0.5).mean():.0%}); ink must be 1 and paper 0: pass 1 - image")
    return img.astype(np.float32)


def _weights_hash(folder: Path) -> str:
    return hashlib.sha256((folder / "model.safetensors").read_bytes()).hexdigest()[:8]


class CallimasterMethod(Method):
    """f_theta (ConvNeXt V2 + FPN + T = 384 query decoder) -> a 6-DoF trajectory; see the module docstring."""

    name = "callimaster"
    version = METHOD_VERSION
    output = "6dof"
    uses_reference = False
    stage = 5

    def __init__(self, weights: str | Path | None = None) -> None:
        from .train_char import load_char_settings

        self.expect_dict = load_char_settings(CONFIG_NAME)["model"]
        if weights is not None:
            self.weights_path, tag = Path(weights), "custom"
        else:
            self.weights_path, tag = HERE / "weights" / f"char-stage{self.stage}-{CONFIG_NAME}", f"stage{self.stage}"
            if self.stage == 5 and not (self.weights_path / "model.safetensors").is_file():
                self.weights_path, tag = HERE / "weights" / f"char-stage4-{CONFIG_NAME}", "stage4-fallback"
        self.tag = tag
        have = (self.weights_path / "model.safetensors").is_file()
        self.version = f"{METHOD_VERSION}+{tag}.{_weights_hash(self.weights_path) if have else 'missing'}"
        self.net = None
        self.device = "cpu"
        self.last_info: dict = {}

    def setup(self, device: str = "cpu") -> None:
        """Load the weights; refused (CharCheckpointError naming the fields) when of another config."""
        from .character import CharConfig, load_character

        if self.net is None:
            if not (self.weights_path / "model.safetensors").is_file():
                raise FileNotFoundError(f"{self.weights_path}: no trained f_theta weights; train them with "
                                        "python -m callibench.baselines.callimaster.train_char (see baselines/callimaster/README.md)")
            self.net, self.ckpt = load_character(self.weights_path, expect=CharConfig.from_dict(self.expect_dict))
            self.net.to(device)
        self.device = device

    def predict(self, image: np.ndarray, canvas: Canvas, *, sample_id: str) -> Trajectory:
        """Trajectory (t s, pos mm, quat xyzw, contact) of ``image`` (H, W) coverage; see the module docstring."""
        import torch

        from callibench.geometry import matrix_to_quat

        from .character import prepare_input

        img = check_image(image, canvas)
        if self.net is None:
            self.setup(self.device)
        X = prepare_input(img, self.net.config)
        if not X[0].any():
            raise ValueError(f"callimaster: no ink in the image (no pixel reaches coverage 0.5 at {self.net.config.image_px} px)")
        with torch.no_grad():
            out = self.net(torch.from_numpy(X)[None].to(self.device))
            xyz, R, cp, dur = (v[0].double().cpu().numpy() for v in self.net.decode(out))
        if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(R)) and np.all(np.isfinite(cp)) and np.isfinite(dur)):
            raise ValueError("callimaster: the network produced non-finite values (NaN or inf); no prediction is returned")
        dur = float(np.clip(dur, 0.1, 600.0))
        pos = xyz.copy()
        pos[:, :2] *= canvas.size_mm / CELL_MM
        quat = matrix_to_quat(R)
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))):
            raise ValueError("callimaster: non-finite poses after decoding; no prediction is returned")
        t = np.linspace(0.0, dur, len(pos))
        self.last_info = {"duration_s": dur, "contact_fraction": float((cp > 0.5).mean()), "weights": self.tag}
        return Trajectory(t, pos, quat, contact=cp > 0.5)


class CallimasterStage4Method(CallimasterMethod):
    """The same predictor with the Stage IV weights (before Stage V's physics-consistent post-training)."""

    name = "callimaster-stage4"
    stage = 4
