"""``callibench data show``: a figure of characters with their stroke data.

One row per character, three panels in paper-frame mm (y up):
ink (from the chosen script's set or font, or the stroke data), the stroke masks coloured by
writing order with numbered starts, and the medians drawn with their local widths over the
faint ink.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ...canvas import DEFAULT_CANVAS, Canvas

__all__ = ["script_image", "show_characters"]


def script_image(char: str, script: str | None, canvas: Canvas = DEFAULT_CANVAS,
                 data: str | os.PathLike[str] | None = None) -> tuple[np.ndarray, str]:
    """The ink image (H, W) of ``char`` in ``script`` and a label: from the built set if the
    character is in it, else rendered from the script's default source; the stroke data's
    own ink when ``script`` is None."""
    from .clerical import render_clerical
    from .fetch import ensure_package
    from .glyphs import FontSource, render_glyph
    from .sets import DEFAULT_SCRIPTS, load_script_set
    from .strokes import load_character

    if script is None:
        return load_character(char, canvas, data).ink, "stroke data (Kaiti)"
    key = {s.lower(): s for s in DEFAULT_SCRIPTS}.get(script.lower(), script)
    try:
        for sid, ch, im in load_script_set(key, data):
            if ch == char and im.shape == canvas.shape:
                return im, f"{key} set {sid}"
    except FileNotFoundError:
        pass
    if key not in DEFAULT_SCRIPTS:
        raise ValueError(f"unknown script {script!r}; choose one of {', '.join(DEFAULT_SCRIPTS)}")
    for src in DEFAULT_SCRIPTS[key]:
        if src.kind == "clerical":
            return render_clerical(char, canvas, data=data), f"{key} (synthetic)"
        pkg, _ = ensure_package(src.pin, data, verify=False)
        font = FontSource.from_fontsource(pkg)
        im = render_glyph(font, char, canvas)
        if im is not None:
            return im, f"{key} ({font.name})"
    raise ValueError(f"no {key} font has {char!r}")


def _width_band(s: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Closed polygon (2N, 2) of a polyline (N, 2) widened by its full widths (N,) (same units)."""
    t = np.gradient(s, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    n = np.stack([-t[:, 1], t[:, 0]], axis=1)
    return np.vstack([s + n * w[:, None] / 2, (s - n * w[:, None] / 2)[::-1]])


def show_characters(chars: list[str], out: str | os.PathLike[str], *, script: str | None = None,
                    canvas: Canvas = DEFAULT_CANVAS, data: str | os.PathLike[str] | None = None,
                    dpi: int = 72) -> Path:
    """Write the figure for ``chars`` to ``out`` (PNG); returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    from .strokes import load_character

    if not chars:
        raise ValueError("give at least one character to show")
    ext = [0.0, canvas.size_mm, 0.0, canvas.size_mm]  # paper frame: imshow rows run down, y up
    fig, axes = plt.subplots(len(chars), 3, figsize=(7.5, 2.6 * len(chars)), squeeze=False)
    cmap = plt.get_cmap("turbo")
    for row, ch in zip(axes, chars):
        fc = load_character(ch, canvas, data)
        ink, label = script_image(ch, script, canvas, data)
        row[0].imshow(1 - ink, cmap="gray", vmin=0, vmax=1, extent=ext)
        row[0].set_title(f"U+{ord(ch):04X}: {label}", fontsize=8)  # DejaVu has no CJK glyphs
        S = len(fc.masks)
        rgb = np.ones(canvas.shape + (3,))
        for k in range(S):
            col = np.array(cmap(k / max(S - 1, 1))[:3])
            a = fc.masks[k][..., None]
            rgb = rgb * (1 - a) + col * a
        row[1].imshow(rgb, extent=ext)
        for k, (s, _) in enumerate(fc.centerline):
            row[1].annotate(str(k + 1), s[0], fontsize=7, color="k", ha="center", va="center",
                            bbox=dict(boxstyle="circle,pad=0.15", fc="white", ec=cmap(k / max(S - 1, 1)), lw=0.8))
        row[1].set_title(f"{S} stroke masks by order", fontsize=8)
        row[2].imshow(1 - 0.25 * fc.ink, cmap="gray", vmin=0, vmax=1, extent=ext)
        for k, (s, w) in enumerate(fc.centerline):
            col = cmap(k / max(S - 1, 1))
            row[2].add_patch(Polygon(_width_band(s, w), closed=True, fc=col, ec="none", alpha=0.35))
            row[2].plot(s[:, 0], s[:, 1], "-", color=col, lw=1.2)
        widths = np.concatenate(fc.centerline.widths)
        row[2].set_title(f"medians, widths {np.median(widths):.1f} mm median", fontsize=8)
        for ax in row:
            ax.set_xlim(0, canvas.size_mm)
            ax.set_ylim(0, canvas.size_mm)
            ax.set_aspect("equal")
            ax.tick_params(labelsize=6)
        row[0].set_ylabel("y (mm)", fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("x (mm)", fontsize=7)
    fig.tight_layout()
    import io

    from ...atomic import atomic_write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format="png")
    plt.close(fig)
    out = Path(out)
    atomic_write_bytes(out, buf.getvalue())
    return out
