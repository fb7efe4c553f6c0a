"""Loading the shipped Enc encoder, embedding images, and the Enc metric itself.

The encoder's files live in ``callibench/assets/enc/``: ``config.json`` (architecture,
version name, the weights' sha256, how it was trained) and ``model.safetensors`` (float32
weights, at most 10 MB). ``scripts/train_enc.py`` writes both. torch is imported only when an
image is embedded, so importing the metric registry stays light.
"""

from __future__ import annotations

import json
import threading
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from .._validate import check_image, check_image_pair
from ...hashing import file_sha256

if TYPE_CHECKING:  # pragma: no cover
    from .model import ViT

__all__ = [
    "ASSET_DIR",
    "CONFIG_FILE",
    "WEIGHTS_FILE",
    "TRAIN_COMMAND",
    "EncWeightsMissing",
    "encoder_config",
    "encoder_version",
    "load_encoder",
    "preprocess",
    "embed",
    "enc",
]

ASSET_DIR = Path(__file__).resolve().parent.parent.parent / "assets" / "enc"
CONFIG_FILE = ASSET_DIR / "config.json"
WEIGHTS_FILE = ASSET_DIR / "model.safetensors"
TRAIN_COMMAND = "python scripts/train_enc.py --config callibench/assets/enc/train_config.json"
DEFINITION_VERSION = "1"  # bump when the metric's definition (preprocessing, cosine) changes

_lock = threading.Lock()


class EncWeightsMissing(FileNotFoundError):
    """The Enc encoder's config or weights file is missing or does not match its config."""


def encoder_config() -> dict[str, Any]:
    """The shipped ``config.json`` as a dict.

    Raises:
        EncWeightsMissing: the file is missing or unreadable; the message names it and the
            command that writes it.
    """
    try:
        return json.loads(CONFIG_FILE.read_text("utf-8"))
    except (OSError, ValueError) as e:
        raise EncWeightsMissing(
            f"Enc encoder config {CONFIG_FILE} is missing or unreadable ({type(e).__name__}); "
            f"it ships with callibench; rebuild it with `{TRAIN_COMMAND}` "
            "(after `callibench data prepare`)"
        ) from None


def encoder_version() -> str:
    """The version string every result row records for Enc:
    ``"<definition>+<encoder name>.<first 12 hex digits of the weights' sha256>"``, or
    ``"<definition>+missing"`` when the config file is absent (Enc then raises when called)."""
    try:
        cfg = encoder_config()
    except EncWeightsMissing:
        return f"{DEFINITION_VERSION}+missing"
    return f"{DEFINITION_VERSION}+{cfg['name']}.{str(cfg['weights_sha256'])[:12]}"


@lru_cache(maxsize=1)
def load_encoder() -> "ViT":
    """The shipped encoder in eval mode (loaded once and cached), on the CPU.

    Raises:
        EncWeightsMissing: config or weights missing, or the weights' sha256 differs from the
            one in the config; the message names the file and the command that makes it.
    """
    from safetensors.torch import load_file

    from .model import ViT, ViTConfig

    cfg = encoder_config()
    if not WEIGHTS_FILE.is_file():
        raise EncWeightsMissing(
            f"Enc encoder weights {WEIGHTS_FILE} are missing; they ship with callibench; "
            f"rebuild them with `{TRAIN_COMMAND}` (after `callibench data prepare`)"
        )
    sha = file_sha256(WEIGHTS_FILE)
    if sha != cfg.get("weights_sha256"):
        raise EncWeightsMissing(
            f"Enc encoder weights {WEIGHTS_FILE} have sha256 {sha[:12]}..., but {CONFIG_FILE} expects "
            f"{str(cfg.get('weights_sha256'))[:12]}...; restore both files or rebuild them with `{TRAIN_COMMAND}`"
        )
    model = ViT(ViTConfig.from_dict(cfg["model"]))
    model.load_state_dict(load_file(str(WEIGHTS_FILE)))
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model


def preprocess(image: np.ndarray, image_px: int) -> np.ndarray:
    """Coverage image (H, W) in [0, 1] -> encoder input (image_px, image_px) float32 in [-1, 1].

    The image is resized to image_px x image_px by area averaging (``cv2.INTER_AREA``; a
    non-square image is stretched) and mapped by ``2 * coverage - 1`` (paper -1, ink +1).
    Nothing is re-centred or re-scaled: Enc sees where the ink is in the cell.
    """
    img = np.asarray(image, dtype=np.float32)
    if img.shape != (image_px, image_px):
        interp = cv2.INTER_AREA if min(img.shape) >= image_px else cv2.INTER_LINEAR
        img = cv2.resize(img, (image_px, image_px), interpolation=interp)
    return (2.0 * np.clip(img, 0.0, 1.0) - 1.0).astype(np.float32)


def embed(images: np.ndarray | list[np.ndarray], *, batch: int = 256) -> np.ndarray:
    """Unit-length Enc embeddings of coverage images.

    Args:
        images: one (H, W) image or a sequence / (B, H, W) stack of floating coverage images in
            [0, 1] (each checked like the image metrics' inputs).
        batch: images per forward pass.

    Returns:
        float64 (B, embed_dim) rows of unit length ((embed_dim,) for a single image).
    """
    import torch

    single = isinstance(images, np.ndarray) and images.ndim == 2
    seq = [images] if single else list(images)
    model = load_encoder()
    s = model.config.image_px
    x = np.stack([preprocess(check_image(f"images[{i}]", im), s) for i, im in enumerate(seq)])[:, None]
    out = []
    with _lock, torch.inference_mode():
        # A forward pass of this small model is a few ms on one thread; on a busy machine
        # more intra-op threads only contend (measured ~400 ms with 2 threads vs 7 ms with 1),
        # so single images run on one thread, and the caller's setting is restored.
        threads = torch.get_num_threads()
        if len(x) <= 8:
            torch.set_num_threads(1)
        try:
            for k in range(0, len(x), batch):
                out.append(model(torch.from_numpy(x[k : k + batch])).double().numpy())
        finally:
            torch.set_num_threads(threads)
    z = np.concatenate(out) if out else np.zeros((0, model.config.embed_dim))
    z = z / np.maximum(np.linalg.norm(z, axis=1, keepdims=True), 1e-12)
    return z[0] if single else z


def enc(pred: np.ndarray, ref: np.ndarray) -> float:
    """Enc: cosine similarity of the encoder embeddings of a prediction and a reference image.

    Each image is embedded on its own (resized to the encoder's input, see :func:`preprocess`)
    by the shipped ViT (``callibench/assets/enc``); Enc = <e_p, e_r> / (|e_p| |e_r|).

    Args:
        pred: (H, W) floating coverage in [0, 1], 1 = ink (the prediction).
        ref: (H, W) same shape as ``pred`` (the reference).

    Returns:
        Enc, dimensionless, in [-1, 1]; higher is better; 1.0 (to float rounding, <= 1e-6) for
        identical images; symmetric in its arguments. Blank images have a defined embedding
        like any other, so no input pair gives NaN.

    Raises:
        ValueError: non-float dtype, NaN/inf, values outside [0, 1], not 2-D, shapes differ.
        EncWeightsMissing: the shipped weights are missing (the message names the file and
            the command that makes it).
    """
    p, r = check_image_pair(pred, ref)
    ep, er = embed(p), embed(r)
    if np.array_equal(ep, er):  # a unit vector against itself: exactly 1, not 1 - ulp
        return 1.0
    return float(np.clip(np.dot(ep, er), -1.0, 1.0))
