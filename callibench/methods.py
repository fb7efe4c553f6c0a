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

Methods are found by name and imported only when used:

* :data:`BUILTIN_METHODS`: the reference ``oracle``, inside callibench;
* :data:`BASELINES`: one line per method of a family folder ``baselines/<family>/``
  (installed as ``callibench.baselines.<family>``), ``name: "<family>:<Class>"`` for the class
  in its ``method.py``. callibench itself never imports ``baselines`` except through here;
* third-party packages, through the entry-point group ``callibench.methods``
  (``[project.entry-points."callibench.methods"]`` in their pyproject, value
  ``"package.module:ClassOrFactory"``).

See ``docs/adding-a-method.md``.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any, ClassVar, Literal

import numpy as np

from .canvas import Canvas
from .errors import suggest
from .trajectory import Centerline, Trajectory

__all__ = [
    "EvalSample",
    "Method",
    "MethodEntry",
    "OutputKind",
    "OUTPUT_KINDS",
    "ENTRY_POINT_GROUP",
    "BUILTIN_METHODS",
    "BASELINES",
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
}
# Methods in baselines/<family>/method.py: registry name -> "<family>:<Class>" (one line each).
BASELINES: dict[str, str] = {
    "skeleton": "skeleton:SkeletonMethod",
    "callirewrite": "callirewrite:CalliRewriteMethod",
    "ghtr": "ghtr:GHTRMethod",
    "callimaster": "callimaster:CallimasterMethod",
    "callimaster-stage4": "callimaster:CallimasterStage4Method",
    "baseline": "baseline:BaselineMethod",
    "callimaster-nopt": "callimaster:ablations:CallimasterNoPTMethod",
    "callimaster-nomi": "callimaster:ablations:CallimasterNoMIMethod",
    "callimaster-no6dof": "callimaster:ablations:CallimasterNo6DoFMethod",
}
BASELINES_PACKAGE = "callibench.baselines"  # where baselines/ is installed (setup.py)


def baseline_target(spec: str) -> str:
    """``"<family>:<Class>"`` -> the import string ``"callibench.baselines.<family>.method:<Class>"``;
    ``"<family>:<module>:<Class>"`` (a family's method in another module) -> ``...<family>.<module>:<Class>``."""
    family, sep, attr = spec.partition(":")
    module, sep2, cls = attr.partition(":")
    module, attr = (module, cls) if sep2 else ("method", attr)
    if not sep or not family or not attr or not module:
        raise ValueError(f"baseline entry {spec!r} must have the form '<family>:<Class>' or '<family>:<module>:<Class>'")
    return f"{BASELINES_PACKAGE}.{family}.{module}:{attr}"


@dataclass
class EvalSample:
    """One sample a method is evaluated on (what a reference method is passed as ``reference=``).

    Attributes:
        sample_id: unique within the split.
        image: float32 (H, W) coverage in [0, 1], 1 = ink: the method's input and the reference
            ink; None when the log has no scan (recorded as a failure).
        canvas: the Canvas of ``image``.
        trajectory: the recorded Trajectory (mm, s, xyzw) or None.
        meta: JSON-ready facts recorded with the row (character, script, polarity, ...).
    """

    sample_id: str
    image: np.ndarray | None
    canvas: Canvas
    trajectory: Trajectory | None = None
    meta: dict[str, Any] = field(default_factory=dict)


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
        source: ``"builtin"``, ``"baseline"`` or ``"entry-point:<distribution>"``.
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
    """Every registered method, by name: built-ins, then baselines, then entry points (sorted).

    A built-in or baseline name wins over an entry point of the same name, so a third-party
    package cannot silently replace ``oracle`` or a baseline.
    """
    out = {n: MethodEntry(n, t, "builtin") for n, t in BUILTIN_METHODS.items()}
    for n, spec in BASELINES.items():
        out.setdefault(n, MethodEntry(n, baseline_target(spec), "baseline"))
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
        raise UnknownMethodError(
            f"unknown method {name!r}{suggest(name, methods)} (registered: {', '.join(methods)}; "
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
