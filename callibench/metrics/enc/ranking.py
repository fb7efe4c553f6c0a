"""The Enc ranking check: does Enc score a correct render above three wrong ones?

For a test image ``ref`` (a clean script-set image) of character c:

* correct: ``apply_appearance(ref, seed)``, the same image with an appearance treatment
  (and, for the Running set, the same character from the script's other font, reported
  separately);
* (a) ``shift``: ``ref`` shifted by ``shift_frac`` (10%) of the cell in a seeded random
  direction;
* (b) ``erode``: ``ref`` thinned by grey-level erosion with a disc of ``erode_px`` (3 px on
  the 256 px cell, about 1.9 mm of stroke width lost);
* (c) ``other``: another character's image from the same set.

A character passes a case when Enc(correct, ref) > Enc(wrong, ref). The wrong versions are
clean (no appearance treatment), so they share the reference's look and differ only in
geometry, while the correct one differs only in look: the harder arrangement for an
encoder that keys on texture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...data.fontdata.appearance import apply_appearance
from .encoder import embed
from .perturb import erode_image, shift_image

__all__ = ["RankingCase", "ranking_cases", "SHIFT_FRAC", "ERODE_PX"]

SHIFT_FRAC = 0.10
ERODE_PX = 3  # on a 256 px cell; scaled with the image size


@dataclass(frozen=True)
class RankingCase:
    """Enc values of one test character: correct render and the three wrong ones against ``ref``."""

    char: str
    correct: float
    shift: float
    erode: float
    other: float

    @property
    def passes(self) -> dict[str, bool]:
        """{case: correct > wrong} for 'shift', 'erode', 'other'."""
        return {"shift": self.correct > self.shift, "erode": self.correct > self.erode, "other": self.correct > self.other}


def ranking_cases(
    items: list[tuple[str, np.ndarray]],
    *,
    seed: int = 0,
    shift_frac: float = SHIFT_FRAC,
    erode_px: int = ERODE_PX,
    correct: list[np.ndarray] | None = None,
) -> list[RankingCase]:
    """Enc values of the ranking check for a list of (char, ref image) of one set.

    Args:
        items: (char, image) pairs, images float (H, W) coverage; the "other" character of item
            k is item k + 1 (cyclically), so at least 2 items with different characters.
        seed: seeds the appearance treatment (seed * 100003 + k) and the shift directions.
        shift_frac: shift of case (a) as a fraction of the cell edge.
        erode_px: erosion radius of case (b) in px of a 256 px cell (scaled to the image size).
        correct: correct renders to use instead of the appearance-treated refs (same order).

    Returns:
        one :class:`RankingCase` per item.
    """
    if len(items) < 2:
        raise ValueError("ranking_cases needs at least 2 (char, image) items")
    rng = np.random.default_rng(seed)
    refs = [im for _, im in items]
    H = refs[0].shape[0]
    r = max(1, int(round(erode_px * H / 256)))
    goods = correct if correct is not None else [apply_appearance(im, seed * 100003 + k) for k, im in enumerate(refs)]
    shifts = []
    for im in refs:
        ang = rng.uniform(0, 2 * np.pi)
        shifts.append(shift_image(im, shift_frac * np.cos(ang), shift_frac * np.sin(ang)))
    erodes = [erode_image(im, r) for im in refs]
    z_ref, z_good, z_s, z_e = (embed(x) for x in (refs, goods, shifts, erodes))
    out = []
    n = len(items)
    for k, (ch, _) in enumerate(items):
        o = (k + 1) % n
        out.append(RankingCase(ch, float(z_good[k] @ z_ref[k]), float(z_s[k] @ z_ref[k]),
                               float(z_e[k] @ z_ref[k]), float(z_ref[o] @ z_ref[k])))
    return out
