"""The Method interface and the method registry.

A method turns one ink image into a prediction::

    class MyMethod(Method):
        name = "my-method"
        version = "1"
        output = "centerline"          # or "6dof"

        def predict(self, image, canvas, *, sample_id):
            ...                        # -> Centerline (mm) or Trajectory (mm, s, xyzw)

``image`` is float32 (H, W) coverage in [0, 1] with 1 = ink on ``canvas`` (DESIGN.md).
A method never sees the reference. A *reference* (``uses_reference = True``, e.g. the
built-in ``oracle``) is passed the sample as ``reference=`` and its result rows are
marked as a reference, not a method.

Methods are found by name: built-ins are listed here as ``"module:attr"`` strings and
imported only when used; third-party packages add theirs through the entry-point group
``callibench.methods`` (``[project.entry-points."callibench.methods"]`` in their
pyproject, value ``"package.module:ClassOrFactory"``). See ``docs/adding-a-method.md``.
"""

from __future__ import annotations

import difflib
import importlib
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np

from .canvas import Canvas
from .trajectory import Centerline, Trajectory

if TYPE_CHECKING:  # pragma: no cover
    from .evaluate import EvalSample

__all__ = [
    "Method",
    "MethodEntry",
    "OutputKind",
    "OUTPUT_KINDS",
    "ENTRY_POINT_GROUP",
    "BUILTIN_METHODS",
    "UnknownMethodError",
    "available_methods",
    "get_method",
    "check_prediction",
]

OutputKind = Literal["6dof", "centerline"]
OUTPUT_KINDS: tuple[str, ...] = ("6dof", "centerline")
ENTRY_POINT_GROUP = "callibench.methods"

# Built-in methods, imported on first use only (keeps `callibench --help` fast).
BUILTIN_METHODS: dict[str, str] = {
    "oracle": "callibench.methods_builtin.oracle:OracleMethod",
    "skeleton": "callibench.methods_builtin.skeleton:SkeletonMethod",
}


class Method:
    """Base class of a method (subclassing is optional: any object with these attributes works).

    Attributes:
        name: registry name, also written into every result row.
        version: the method's own version string; bump it when its predictions change.
        output: ``"6dof"`` (returns a :class:`Trajectory`) or ``"centerline"``
            (returns a :class:`Centerline`).
        uses_reference: True only for references such as ``oracle``; the harness then
            calls ``predict(..., reference=sample)`` and marks the rows as references.
    """

    name: ClassVar[str] = ""
    version: ClassVar[str] = "0"
    output: ClassVar[str] = "centerline"
    uses_reference: ClassVar[bool] = False

    def setup(self, device: str = "cpu") -> None:
        """Load weights or move models to ``device`` ("cpu", "cuda", ...); called once before predicting."""

    def predict(self, image: np.ndarray, canvas: Canvas, *, sample_id: str) -> Trajectory | Centerline:
        """Predict from ``image`` float32 (H, W) coverage (1 = ink) on ``canvas``.

        Returns a :class:`Centerline` (strokes in mm, writing order, full widths in mm) or a
        :class:`Trajectory` (t s, pos mm, quat xyzw), as declared by ``output``.
        """
        raise NotImplementedError(f"{type(self).__name__}.predict is not implemented")


class UnknownMethodError(ValueError):
    """No method is registered under the requested name (the message suggests close names)."""


@dataclass(frozen=True)
class MethodEntry:
    """Where a registered method comes from.

    Attributes:
        name: registry name.
        target: ``"module:attr"`` import string.
        source: ``"builtin"`` or ``"entry-point:<distribution>"``.
    """

    name: str
    target: str
    source: str


def _entry_point_methods() -> dict[str, MethodEntry]:
    out: dict[str, MethodEntry] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        dist = getattr(getattr(ep, "dist", None), "name", None) or "?"
        out.setdefault(ep.name, MethodEntry(ep.name, ep.value, f"entry-point:{dist}"))
    return out


def available_methods() -> dict[str, MethodEntry]:
    """Every registered method, by name: built-ins first, then entry points (sorted).

    A built-in name wins over an entry point of the same name, so a third-party package
    cannot silently replace ``oracle``.
    """
    out = {n: MethodEntry(n, t, "builtin") for n, t in BUILTIN_METHODS.items()}
    for n, e in sorted(_entry_point_methods().items()):
        out.setdefault(n, e)
    return out


def _import_target(target: str) -> Any:
    mod_name, sep, attr = target.partition(":")
    if not sep or not mod_name or not attr:
        raise ValueError(f"method target {target!r} must have the form 'package.module:attr'")
    obj: Any = importlib.import_module(mod_name)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def _check_method(m: Any, name: str) -> None:
    missing = [a for a in ("name", "version", "output", "predict") if not hasattr(m, a)]
    if missing:
        raise TypeError(f"method {name!r} lacks {missing}; see docs/adding-a-method.md")
    if m.output not in OUTPUT_KINDS:
        raise TypeError(f"method {name!r} declares output {m.output!r}; it must be one of {OUTPUT_KINDS}")
    if not callable(m.predict):
        raise TypeError(f"method {name!r}: predict is not callable")


def get_method(name: str) -> Any:
    """Instantiate the method registered as ``name``.

    The target may be a class or a zero-argument factory (called) or an instance (used as is).
    Raises :class:`UnknownMethodError` with "did you mean" suggestions for an unknown name,
    TypeError for an object that does not satisfy the interface.
    """
    methods = available_methods()
    if name not in methods:
        close = difflib.get_close_matches(name, list(methods), n=3, cutoff=0.5)
        hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
        raise UnknownMethodError(
            f"unknown method {name!r}{hint} (registered: {', '.join(methods)}; "
            f"third-party methods register through the entry-point group {ENTRY_POINT_GROUP!r})"
        )
    obj = _import_target(methods[name].target)
    # A class or a factory function is called; an instance (it has .predict) is used as is.
    m = obj() if isinstance(obj, type) or (callable(obj) and not hasattr(obj, "predict")) else obj
    _check_method(m, name)
    if not getattr(m, "name", ""):
        m.name = name
    return m


def check_prediction(pred: Any, output: str) -> Trajectory | Centerline:
    """Check a method's prediction against its declared ``output`` kind.

    Raises ValueError (with the reason a result row records) for the wrong type, an empty
    prediction or non-finite values. Returns ``pred`` unchanged.
    """
    want = Trajectory if output == "6dof" else Centerline
    if not isinstance(pred, want):
        raise ValueError(f"method declared output {output!r} but returned {type(pred).__name__}, not {want.__name__}")
    if isinstance(pred, Trajectory):
        if len(pred) < 2:
            raise ValueError(f"empty trajectory: {len(pred)} frame(s); at least 2 are needed")
        if not (np.all(np.isfinite(pred.pos)) and np.all(np.isfinite(pred.quat))):
            raise ValueError("trajectory has non-finite positions or orientations")
    else:
        if len(pred) == 0:
            raise ValueError("empty centerline: no strokes")
        for k, (s, w) in enumerate(pred):
            if not (np.all(np.isfinite(s)) and np.all(np.isfinite(w))):
                raise ValueError(f"centerline stroke {k} has non-finite points or widths")
    return pred
