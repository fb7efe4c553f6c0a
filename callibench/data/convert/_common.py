"""What every converter shares: metadata options, scan normalisation, the final checked write."""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ...canvas import DEFAULT_CANVAS, Canvas
from ...trajectory import Trajectory
from ..mcap_io import Sample, SampleMeta, write_sample
from ..bounds import DEFAULT_LIMITS, Limits
from .calibration import Calibration
from .errors import ConversionError

__all__ = ["MetaOptions", "ConversionResult", "scan_to_png", "write_converted"]

SCRIPTS = ("", "regular", "running", "cursive", "clerical")


@dataclass
class MetaOptions:
    """The ``callitraj`` metadata a converter cannot read from its source.

    Attributes:
        sample_id: id of the written character; None means the input's file name without suffix.
        character: the character written ('' if unknown).
        script: one of "regular", "running", "cursive", "clerical", or '' if unknown.
        calligrapher: id of the writer; "unknown" when not given.
        canvas: the character cell (size in mm, pixels) the scan covers.
        brush: a JSON-able description of the real brush.
    """

    sample_id: str | None = None
    character: str = ""
    script: str = ""
    calligrapher: str = "unknown"
    canvas: Canvas = DEFAULT_CANVAS
    brush: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from ..bounds import check_sample_id

        if self.sample_id is not None and check_sample_id(self.sample_id):
            raise ConversionError("--sample-id", str(check_sample_id(self.sample_id)), "A sample id becomes a file name: no '/', '..' or control characters")
        if check_sample_id(self.calligrapher) and self.calligrapher:
            raise ConversionError("--calligrapher", str(check_sample_id(self.calligrapher)), "It becomes a folder name: no '/', '..' or control characters")
        if self.script not in SCRIPTS:
            raise ValueError(f"script must be one of {[s for s in SCRIPTS if s]} or empty, got {self.script!r}")
        if not self.calligrapher:
            raise ValueError("calligrapher must not be empty; use 'unknown' when the writer is not known")


@dataclass
class ConversionResult:
    """What a conversion wrote.

    Attributes:
        path: the CalliTraj log written.
        n_poses: number of poses in it.
        n_dropped: input rows or messages dropped (non-finite rows with ``drop_nonfinite``).
        notes: human-readable notes on what was changed (unit conversion, scan re-encoding, ...).
        warnings: plausible but odd values (a dark scan border, a tiny trajectory, an odd frame rate).
    """

    path: Path
    n_poses: int
    n_dropped: int = 0
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def scan_to_png(data: bytes, where: str) -> tuple[bytes, str | None]:
    """Image bytes of any format PIL reads -> 8-bit grayscale PNG bytes, and a note when converted.

    An 8-bit grayscale PNG is kept byte for byte (note None). Anything else (JPEG, colour,
    16-bit, palette, alpha) is converted to 8-bit grayscale ('L', ITU-R 601 luma for colour;
    16-bit scaled by 1/257) and re-encoded as PNG; the note says what it was.
    """
    import warnings

    from PIL import Image, UnidentifiedImageError

    from ..bounds import CANVAS_PX

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            im = Image.open(io.BytesIO(bytes(data)))
            w, h = im.size
            if w * h > CANVAS_PX[1] ** 2:
                raise ConversionError(where, f"image is {w}x{h} px, more than the bound of {CANVAS_PX[1]}^2 pixels", "Scans are at most 8192 x 8192 px; rescale it")
            im.load()
    except Image.DecompressionBombError as e:
        raise ConversionError(where, f"image is too large to decode ({e})", "Scans are at most 8192 x 8192 px; rescale it") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, EOFError) as e:
        raise ConversionError(where, f"image data is not a decodable image ({e})", "Record the scan as PNG or JPEG, or pass --no-image") from None
    fmt = im.format or "unknown"
    if fmt == "PNG" and im.mode == "L":
        return bytes(data), None
    mode = im.mode
    if mode.startswith("I;16") or mode == "I":
        # 16-bit grayscale: PIL's convert('L') clips instead of scaling, so scale explicitly.
        a = np.asarray(im, dtype=np.float64)
        gray = Image.fromarray(np.clip(np.round(a / 257.0), 0, 255).astype(np.uint8), mode="L")
    else:
        gray = im.convert("L")
    buf = io.BytesIO()
    gray.save(buf, format="PNG")
    return buf.getvalue(), f"scan converted from {fmt} mode {mode} to 8-bit grayscale PNG"


def write_converted(
    out: str | os.PathLike,
    *,
    source: str,
    t_ns: np.ndarray,
    pos_src_mm: np.ndarray,
    quat_src: np.ndarray,
    calibration: Calibration,
    meta: MetaOptions,
    generator: str,
    extra: dict[str, Any],
    scan_png: bytes | None = None,
    overwrite: bool = False,
    limits: Limits = DEFAULT_LIMITS,
) -> tuple[Path, list[str]]:
    """Apply the calibration, check, and write one CalliTraj log atomically.

    Args:
        out: output ``.mcap`` path.
        source: the input file (for error messages).
        t_ns: (T,) int64 timestamps in ns, strictly increasing.
        pos_src_mm: (T, 3) tracked-body positions in the source frame, mm.
        quat_src: (T, 4) tracked-body orientations in the source frame, unit xyzw.
        calibration: source -> paper transform and tip offset.
        meta: metadata options; ``sample_id`` must be resolved by the caller.
        generator: the metadata ``generator`` field.
        extra: JSON-able provenance stored under the metadata ``extra`` field.
        scan_png: 8-bit grayscale PNG of the finished character, or None.
        overwrite: replace an existing ``out``.
        limits: resource bounds (duration, frames); positions must lie in the cell plus its margin.

    Returns:
        (the path written, warnings about plausible but odd values).
    """
    from ..bounds import check_canvas, check_positions, check_sample_id, check_scan_header, check_times, scan_polarity_warning

    out = Path(out)
    why = check_sample_id(str(meta.sample_id))
    if why:
        raise ConversionError(source, why, "Give --sample-id a plain name: it becomes the output file name")
    errs = check_canvas(meta.canvas.size_mm, meta.canvas.px)
    if errs:
        raise ConversionError(source, errs[0][0], "Pass --canvas-size-mm and --canvas-px within the documented bounds")
    if out.exists() and not overwrite:
        raise ConversionError(out, "output file exists already", "Pass --overwrite to replace it, or choose another --output")
    t_ns = np.asarray(t_ns, dtype=np.int64)
    pos, quat = calibration.apply(pos_src_mm, quat_src)
    warns: list[str] = []
    for e, w in (check_times(t_ns, limits), check_positions(pos, meta.canvas.size_mm, limits)):
        if e:
            raise ConversionError(source, e[0][0], e[0][1])
        warns += w
    if scan_png is not None:
        from ..mcap_io import _open_png

        try:
            im = _open_png(scan_png, "scan")
        except ValueError as ex:
            raise ConversionError(source, str(ex), "Record the scan as an 8-bit grayscale PNG") from None
        e = check_scan_header(im.format, im.mode, im.size, meta.canvas.px)
        if e:
            raise ConversionError(source, e[0][0], "Pass --canvas-px equal to the scan's size, or record the scan of the cell")
        w = scan_polarity_warning(np.asarray(im, dtype=np.uint8))
        if w:
            warns.append(w)
    t0 = int(t_ns[0])
    try:
        traj = Trajectory(t=(t_ns - t0).astype(np.float64) / 1e9, pos=pos, quat=quat)
    except ValueError as e:
        raise ConversionError(source, f"converted trajectory is invalid ({e})", "Check the input and the calibration") from None
    extra = dict(extra)
    extra["calibration"] = calibration.to_dict()
    extra["calibration_source"] = calibration.source
    if t0 < 0:
        # The profile's log times are unsigned; keep the source's origin in the provenance.
        extra["source_time_origin_ns"] = t0
    sample_meta = SampleMeta(
        sample_id=str(meta.sample_id),
        character=meta.character,
        script=meta.script,
        calligrapher=meta.calligrapher,
        synthetic=False,
        brush=dict(meta.brush),
        canvas=meta.canvas,
        generator=generator,
        start_time_ns=max(t0, 0),
        extra=extra,
    )
    try:
        return write_sample(out, Sample(trajectory=traj, meta=sample_meta, scan_png=scan_png)), warns
    except ValueError as e:
        raise ConversionError(source, f"cannot write the log ({e})", "Check the input timestamps and values") from None
