"""Enc: encoder similarity of two coverage images (paper Sec. IV), with the project's own ViT.

``enc(pred, ref)`` is the cosine similarity of the embeddings of a small Vision Transformer
(:mod:`.model`) trained self-supervised on calligraphy renders of the font data with the
appearance treatment, never on the test characters (``scripts/train_enc.py``). Its weights
ship in ``callibench/assets/enc/``. :data:`ENC_VERSION` is recorded in every result row.
See docs/metrics.md, section "Enc".
"""

from __future__ import annotations

from .encoder import (
    CONFIG_FILE,
    DEFINITION_VERSION,
    TRAIN_COMMAND,
    WEIGHTS_FILE,
    EncWeightsMissing,
    embed,
    enc,
    encoder_config,
    encoder_version,
    load_encoder,
    preprocess,
)
from .perturb import erode_image, shift_image

#: Version of the Enc metric and its encoder, e.g. "1+vit64p8.0123456789ab" (definition + weights).
ENC_VERSION: str = encoder_version()

__all__ = [
    "CONFIG_FILE",
    "DEFINITION_VERSION",
    "ENC_VERSION",
    "TRAIN_COMMAND",
    "WEIGHTS_FILE",
    "EncWeightsMissing",
    "embed",
    "enc",
    "encoder_config",
    "encoder_version",
    "erode_image",
    "load_encoder",
    "preprocess",
    "shift_image",
]
