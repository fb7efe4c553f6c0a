"""Calibration from a tracking source (ROS bag frame, motion-capture world) to the paper frame.

Convention (all lengths in mm, quaternions xyzw in scipy order):

* The source reports, per frame, the pose of a tracked rigid body B (the handle's
  marker frame, or whatever the bag's PoseStamped describes) in the source frame S:
  a position ``p_src`` (3,) mm and an orientation ``R_src`` that maps vectors in B to S.
* ``paper_from_source`` = (``R_ps``, ``t_ps``) maps points in S to the paper frame P of
  DESIGN.md (origin at the lower-left corner of the character cell, x right, y up,
  z out of the paper): ``x_P = R_ps x_S + t_ps``.
* ``tip_offset_mm`` is the vector from B's origin to the brush tip (the undeformed
  bristle tip), expressed in B's axes.
* ``body_from_brush_xyzw`` (optional, default identity) is the orientation of the brush
  frame (+z from the tip up the handle) expressed in B's axes, for marker bodies whose
  axes are not the brush axes.

Converted pose (the CalliTraj pose is the tip of the undeformed brush in P)::

    R_body  = R_ps R_src                      (B's orientation in P)
    p_tip   = R_ps p_src + t_ps + R_body tip_offset
    R_brush = R_body R_bb                     (R_bb = body_from_brush; identity by default)

Defaults (identity transform, zero tip offset, identity body_from_brush) mean the
source already tracks the brush tip, with brush axes, in the paper frame.

File format (JSON)::

    {"paper_from_source": {"rotation_xyzw": [x, y, z, w], "translation_mm": [x, y, z]},
     "tip_offset_mm": [x, y, z],
     "body_from_brush_xyzw": [x, y, z, w],      # optional
     "comment": "free text"}                    # optional

Every key is optional; unknown keys are rejected so that a typo does not silently fall
back to a default.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ...trajectory import UNIT_QUAT_TOL
from .errors import ConversionError

__all__ = ["Calibration", "IDENTITY_XYZW"]

IDENTITY_XYZW: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

_TOP_KEYS = {"paper_from_source", "tip_offset_mm", "body_from_brush_xyzw", "comment"}
_PFS_KEYS = {"rotation_xyzw", "translation_mm"}


def _vec(v: Any, n: int, where: str, src: str) -> tuple[float, ...]:
    ok = isinstance(v, (list, tuple)) and len(v) == n and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in v)
    if not ok or not all(math.isfinite(float(c)) for c in v):
        raise ConversionError(src, f"calibration field '{where}' is {v!r}", f"Give a list of {n} finite numbers")
    return tuple(float(c) for c in v)


def _unit_quat(v: Any, where: str, src: str) -> tuple[float, float, float, float]:
    q = _vec(v, 4, where, src)
    n = math.sqrt(sum(c * c for c in q))
    if abs(n - 1.0) > UNIT_QUAT_TOL:
        raise ConversionError(
            src, f"calibration field '{where}' is not a unit quaternion (norm {n:.6g})", "Give a unit quaternion in (x, y, z, w) order"
        )
    return tuple(c / n for c in q)  # type: ignore[return-value]


@dataclass(frozen=True)
class Calibration:
    """Rigid transform source -> paper frame plus the tip offset (see the module docstring).

    Attributes:
        rotation_xyzw: R_ps as a unit quaternion (4,) xyzw.
        translation_mm: t_ps (3,) in mm, the source origin expressed in the paper frame.
        tip_offset_mm: (3,) mm, tracked-body origin -> brush tip, in the tracked body's axes.
        body_from_brush_xyzw: (4,) xyzw, the brush frame's orientation in the body's axes.
        source: where it was loaded from ("default" when built in code).
    """

    rotation_xyzw: tuple[float, float, float, float] = IDENTITY_XYZW
    translation_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tip_offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    body_from_brush_xyzw: tuple[float, float, float, float] = IDENTITY_XYZW
    source: str = field(default="default", compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "rotation_xyzw", _unit_quat(list(self.rotation_xyzw), "paper_from_source.rotation_xyzw", self.source))
        object.__setattr__(self, "translation_mm", _vec(list(self.translation_mm), 3, "paper_from_source.translation_mm", self.source))
        object.__setattr__(self, "tip_offset_mm", _vec(list(self.tip_offset_mm), 3, "tip_offset_mm", self.source))
        object.__setattr__(self, "body_from_brush_xyzw", _unit_quat(list(self.body_from_brush_xyzw), "body_from_brush_xyzw", self.source))

    @property
    def is_identity(self) -> bool:
        """True when the calibration changes nothing (the defaults)."""
        return (
            Rotation.from_quat(self.rotation_xyzw).magnitude() == 0.0
            and Rotation.from_quat(self.body_from_brush_xyzw).magnitude() == 0.0
            and not any(self.translation_mm)
            and not any(self.tip_offset_mm)
        )

    @classmethod
    def from_dict(cls, d: Any, source: str = "<dict>") -> "Calibration":
        """Build from the JSON structure of the module docstring; raises ConversionError naming the field."""
        if not isinstance(d, dict):
            raise ConversionError(source, "calibration is not a JSON object", 'Write {"paper_from_source": {...}, "tip_offset_mm": [...]}')
        unknown = sorted(set(d) - _TOP_KEYS)
        if unknown:
            raise ConversionError(source, f"calibration has unknown keys {unknown} (known: {sorted(_TOP_KEYS)})", "Fix the key names")
        pfs = d.get("paper_from_source", {})
        if not isinstance(pfs, dict):
            raise ConversionError(source, "calibration field 'paper_from_source' is not an object", 'Give {"rotation_xyzw": [...], "translation_mm": [...]}')
        unknown = sorted(set(pfs) - _PFS_KEYS)
        if unknown:
            raise ConversionError(
                source, f"calibration field 'paper_from_source' has unknown keys {unknown} (known: {sorted(_PFS_KEYS)})", "Fix the key names"
            )
        return cls(
            rotation_xyzw=tuple(pfs.get("rotation_xyzw", IDENTITY_XYZW)),  # type: ignore[arg-type]
            translation_mm=tuple(pfs.get("translation_mm", (0.0, 0.0, 0.0))),  # type: ignore[arg-type]
            tip_offset_mm=tuple(d.get("tip_offset_mm", (0.0, 0.0, 0.0))),  # type: ignore[arg-type]
            body_from_brush_xyzw=tuple(d.get("body_from_brush_xyzw", IDENTITY_XYZW)),  # type: ignore[arg-type]
            source=source,
        )

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Calibration":
        """Read a calibration JSON file (format in the module docstring)."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ConversionError(path, "calibration file not found", "Check the --calibration path") from None
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise ConversionError(path, f"calibration is not valid JSON (line {e.lineno}: {e.msg})", "Fix the JSON syntax") from None
        return cls.from_dict(d, source=str(path))

    def with_tip_offset(self, tip_offset_mm: tuple[float, float, float] | list[float] | np.ndarray) -> "Calibration":
        """The same calibration with another tip offset (mm, in the tracked body's axes)."""
        return Calibration(
            rotation_xyzw=self.rotation_xyzw,
            translation_mm=self.translation_mm,
            tip_offset_mm=tuple(float(c) for c in np.asarray(tip_offset_mm, dtype=float).reshape(3)),  # type: ignore[arg-type]
            body_from_brush_xyzw=self.body_from_brush_xyzw,
            source=f"{self.source} + tip offset override",
        )

    def to_dict(self) -> dict[str, Any]:
        """The JSON structure (for metadata and for writing a calibration file)."""
        return {
            "paper_from_source": {"rotation_xyzw": list(self.rotation_xyzw), "translation_mm": list(self.translation_mm)},
            "tip_offset_mm": list(self.tip_offset_mm),
            "body_from_brush_xyzw": list(self.body_from_brush_xyzw),
        }

    def apply(self, pos_src_mm: np.ndarray, quat_src_xyzw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Source poses -> paper-frame brush-tip poses.

        Args:
            pos_src_mm: (T, 3) tracked-body origin in the source frame, mm.
            quat_src_xyzw: (T, 4) tracked-body orientation in the source frame, unit xyzw.

        Returns:
            (pos (T, 3) mm of the brush tip in the paper frame, quat (T, 4) xyzw of the brush frame).
        """
        p = np.asarray(pos_src_mm, dtype=np.float64).reshape(-1, 3)
        q = np.asarray(quat_src_xyzw, dtype=np.float64).reshape(-1, 4)
        if self.is_identity:
            # Exact pass-through: no floating-point round trip through rotation matrices.
            return p.copy(), q.copy()
        r_ps = Rotation.from_quat(self.rotation_xyzw)
        r_body = r_ps * Rotation.from_quat(q)
        pos = r_ps.apply(p) + np.asarray(self.translation_mm) + r_body.apply(np.asarray(self.tip_offset_mm))
        quat = (r_body * Rotation.from_quat(self.body_from_brush_xyzw)).as_quat()
        return pos, quat
