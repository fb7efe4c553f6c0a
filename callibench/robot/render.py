"""Offscreen pictures of the arm writing: MuJoCo frames of a replay as PNG files (and a small GIF).

Rendering needs an OpenGL context without a display. Two software paths work on a CPU-only
Linux machine, both through Mesa's llvmpipe rasteriser:

* EGL (``MUJOCO_GL=egl``): Debian/Ubuntu packages ``libegl1 libegl-mesa0 libgl1-mesa-dri``;
* OSMesa (``MUJOCO_GL=osmesa``): package ``libosmesa6``.

:func:`gl_backend` picks one: ``MUJOCO_GL`` or ``PYOPENGL_PLATFORM`` when set to ``egl`` or
``osmesa``, else the first of EGL, OSMesa that creates a context in a throw-away
subprocess (PyOpenGL binds its platform once per process, so trying both in this process
is not possible). The GL context is created from that backend's own MuJoCo class
(``mujoco.egl`` / ``mujoco.osmesa``), not from the one ``import mujoco`` chose from the
environment at import time: this module then works even when mujoco was imported before
it (as the replay itself does) with ``MUJOCO_GL`` unset. :class:`OffscreenRenderer` drives
MuJoCo's renderer (``MjvScene``, ``MjrContext``, ``mjr_render``, ``mjr_readPixels``) on that
context, which is what ``mujoco.Renderer`` does on the context it picks itself.

Each frame shows the scene at one control step of a replay (the arm at the joint angles it
reached, :attr:`ReplayResult.q_exec`) with the executed tip path up to that step drawn into
the scene as capsules: dark and thicker on the paper's surface where the brush touches it
(the trajectory's contact flags, or tip z <= 0 mm without them), thin blue in the air.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .scene import MM_PER_M, Scene

__all__ = [
    "GL_BACKENDS",
    "GL_PACKAGES",
    "NO_GL_MESSAGE",
    "CameraView",
    "VIEWS",
    "OffscreenRenderer",
    "RenderedFrames",
    "gl_backend",
    "require_gl_backend",
    "render_replay_frames",
    "path_segments",
    "tip_path_world",
]

GL_BACKENDS: tuple[str, ...] = ("egl", "osmesa")
#: Debian/Ubuntu packages each backend needs (Mesa's software rasteriser).
GL_PACKAGES: dict[str, tuple[str, ...]] = {
    "egl": ("libegl1", "libegl-mesa0", "libgl1-mesa-dri"),
    "osmesa": ("libosmesa6",),
}
NO_GL_MESSAGE = (
    "no offscreen OpenGL for MuJoCo: install EGL (apt-get install -y "
    + " ".join(GL_PACKAGES["egl"])
    + ") or OSMesa (apt-get install -y "
    + " ".join(GL_PACKAGES["osmesa"])
    + "), or set MUJOCO_GL=egl|osmesa"
)

_PROBE = (
    "import importlib, sys\n"
    "c = importlib.import_module('mujoco.' + sys.argv[1]).GLContext(16, 16)\n"
    "c.make_current()\n"
    "c.free()\n"
)
_backend_cache: dict[str, str | None] = {}

INK_RGBA = (0.05, 0.05, 0.08, 1.0)
AIR_RGBA = (0.2, 0.45, 0.95, 0.8)
HEADLIGHT_AMBIENT = (0.35, 0.35, 0.35)
HEADLIGHT_DIFFUSE = (0.75, 0.75, 0.75)
INK_WIDTH_MM = 1.5
INK_LIFT_MM = 0.3
AIR_WIDTH_MM = 0.5


def _probe(backend: str, timeout_s: float = 60.0) -> bool:
    """Whether ``backend`` creates a GL context in a fresh Python process (no side effects here)."""
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        r = subprocess.run([sys.executable, "-c", _PROBE, backend], env=env, capture_output=True, timeout=timeout_s)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0


def gl_backend() -> str | None:
    """The offscreen GL backend to use, "egl" or "osmesa", or None when neither works.

    ``MUJOCO_GL``, then ``PYOPENGL_PLATFORM``, when set to one of them, is taken as given (a
    broken setting then fails when the context is created, with the library's error). Else
    EGL, then OSMesa, is tried in a subprocess (about 1 s each); the answer is cached.
    """
    for var in ("MUJOCO_GL", "PYOPENGL_PLATFORM"):
        v = os.environ.get(var, "").strip().lower()
        if v in GL_BACKENDS:
            return v
    if "auto" not in _backend_cache:
        _backend_cache["auto"] = next((b for b in GL_BACKENDS if _probe(b)), None)
    return _backend_cache["auto"]


def require_gl_backend() -> str:
    """:func:`gl_backend`, or RuntimeError naming the packages to install."""
    b = gl_backend()
    if b is None:
        raise RuntimeError(NO_GL_MESSAGE)
    return b


def _context_class(backend: str) -> Any:
    """MuJoCo's GLContext class of ``backend``, with PyOpenGL's platform set to match."""
    if backend not in GL_BACKENDS:
        raise ValueError(f"unknown GL backend {backend!r}; use one of {', '.join(GL_BACKENDS)}")
    current = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    if current and current != backend:
        raise RuntimeError(f"PYOPENGL_PLATFORM={current} but the {backend} backend was asked for; unset one of them")
    if not current and "OpenGL.platform" in sys.modules:
        raise RuntimeError(
            f"PyOpenGL was imported before its platform was chosen; set PYOPENGL_PLATFORM={backend} "
            f"(and MUJOCO_GL={backend}) before starting Python"
        )
    os.environ["PYOPENGL_PLATFORM"] = backend
    return importlib.import_module(f"mujoco.{backend}").GLContext


@dataclass(frozen=True)
class CameraView:
    """A free camera aimed at a point given relative to the cell centre on the paper.

    Attributes:
        lookat_offset_m: (3,) the point looked at, from the cell centre, world axes, m.
        distance_m: camera distance from that point, m.
        azimuth_deg: rotation about world z (MuJoCo convention: 0 looks along +x, 90 along +y), degrees.
        elevation_deg: negative looks down, degrees.
    """

    lookat_offset_m: tuple[float, float, float]
    distance_m: float
    azimuth_deg: float
    elevation_deg: float


#: "arm": the whole arm beside the paper; "paper": a close-up of the cell and the brush.
VIEWS: dict[str, CameraView] = {
    "arm": CameraView((-0.16, 0.0, 0.2), 1.05, 135.0, -22.0),
    "paper": CameraView((0.0, 0.0, 0.012), 0.26, 60.0, -45.0),
}


def path_segments(pos_m: np.ndarray, contact: np.ndarray, max_segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Segments of a polyline for drawing: ((S, 2, 3) endpoints in m, (S,) bool contact).

    ``pos_m`` (K, 3) world positions, ``contact`` (K,) bool; segment i joins points i and
    i+1 and is in contact when both ends are. More than ``max_segments`` segments are thinned
    by keeping every n-th point (contact changes stay at their nearest kept point).
    """
    pos_m = np.asarray(pos_m, dtype=np.float64)
    contact = np.asarray(contact, dtype=bool)
    if len(pos_m) < 2:
        return np.zeros((0, 2, 3)), np.zeros(0, bool)
    step = max(1, int(np.ceil((len(pos_m) - 1) / max(1, max_segments))))
    idx = np.unique(np.r_[np.arange(0, len(pos_m), step), len(pos_m) - 1])
    p, c = pos_m[idx], contact[idx]
    return np.stack([p[:-1], p[1:]], axis=1), c[:-1] & c[1:]


def tip_path_world(scene: Scene, executed: Any) -> tuple[np.ndarray, np.ndarray]:
    """The tip path to draw: ((K, 3) world positions in m, (K,) bool contact).

    Contact comes from the trajectory's flags, or tip z <= 0 mm without them. A pressing tip
    is below the paper's surface (z < 0), where the paper would hide it: contact points are
    drawn on the paper, ``INK_LIFT_MM`` above it; points in the air where they are.
    """
    pos = np.array(executed.pos, dtype=np.float64)
    contact = np.asarray(executed.contact if executed.contact is not None else pos[:, 2] <= 0.0, dtype=bool)
    pos[contact, 2] = INK_LIFT_MM
    p_w, _ = scene.paper_to_world(pos, executed.quat)
    return p_w, contact


class OffscreenRenderer:
    """MuJoCo rendering into an offscreen buffer of ``width`` x ``height`` pixels.

    Use as a context manager (or call :meth:`close`): the GL context is freed explicitly,
    never left to the garbage collector at interpreter exit.
    """

    def __init__(self, model: Any, width: int = 640, height: int = 480, *, backend: str | None = None,
                 max_extra_geoms: int = 2000) -> None:
        import mujoco

        if width < 16 or height < 16:
            raise ValueError(f"image size must be at least 16 x 16 px, got {width} x {height}")
        self.backend = backend or require_gl_backend()
        self.width, self.height = int(width), int(height)
        self.model = model
        # The offscreen framebuffer is sized from the model's visual settings (no effect on physics).
        model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), self.width)
        model.vis.global_.offheight = max(int(model.vis.global_.offheight), self.height)
        # The scene has no lights of its own: a brighter headlight (visual only) than MuJoCo's default.
        model.vis.headlight.ambient[:] = HEADLIGHT_AMBIENT
        model.vis.headlight.diffuse[:] = HEADLIGHT_DIFFUSE
        self._gl = _context_class(self.backend)(self.width, self.height)
        self._gl.make_current()
        scale = mujoco.mjtFontScale.mjFONTSCALE_150 if self.width >= 480 else mujoco.mjtFontScale.mjFONTSCALE_100
        self._ctx = mujoco.MjrContext(model, scale)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self.scene = mujoco.MjvScene(model, maxgeom=int(model.ngeom) + int(max_extra_geoms) + 64)
        self._opt = mujoco.MjvOption()
        self._pert = mujoco.MjvPerturb()
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)

    def aim(self, lookat_m: np.ndarray, view: CameraView) -> None:
        """Point the free camera at ``lookat_m`` (3,) m (world) from ``view``'s distance and angles."""
        self.camera.lookat[:] = np.asarray(lookat_m, float)
        self.camera.distance = float(view.distance_m)
        self.camera.azimuth = float(view.azimuth_deg)
        self.camera.elevation = float(view.elevation_deg)

    def render(self, data: Any, segments: np.ndarray | None = None, seg_contact: np.ndarray | None = None,
               text: tuple[str, str] | None = None) -> np.ndarray:
        """One RGB image (height, width, 3) uint8 of ``data``'s current kinematics.

        ``segments`` (S, 2, 3) m are drawn as capsules (``seg_contact`` (S,) bool: ink or air
        style); ``text`` (left column, right column) is written in the bottom-left corner.
        """
        import mujoco

        self._gl.make_current()
        scn = self.scene
        mujoco.mjv_updateScene(self.model, data, self._opt, self._pert, self.camera,
                               mujoco.mjtCatBit.mjCAT_ALL, scn)
        if segments is not None and len(segments):
            room = scn.maxgeom - scn.ngeom
            if len(segments) > room:
                raise ValueError(f"{len(segments)} path segments but room for {room} extra geoms; thin the path")
            flags = np.zeros(len(segments), bool) if seg_contact is None else np.asarray(seg_contact, bool)
            for (a, b), on in zip(segments, flags):
                g = scn.geoms[scn.ngeom]
                rgba = np.array(INK_RGBA if on else AIR_RGBA, np.float32)
                mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.zeros(9), rgba)
                width = (INK_WIDTH_MM if on else AIR_WIDTH_MM) / MM_PER_M
                mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, width / 2, a, b)
                scn.ngeom += 1
        mujoco.mjr_render(self._rect, scn, self._ctx)
        if text is not None:
            mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_NORMAL, mujoco.mjtGridPos.mjGRID_BOTTOMLEFT, self._rect,
                               text[0], text[1], self._ctx)
        rgb = np.empty((self.height, self.width, 3), np.uint8)
        mujoco.mjr_readPixels(rgb, None, self._rect, self._ctx)
        return np.flipud(rgb).copy()

    def close(self) -> None:
        """Free the MuJoCo render context and the GL context (idempotent)."""
        if self._gl is not None:
            self._gl.make_current()
            self._ctx.free()
            self._gl.free()
            self._gl = None

    def __enter__(self) -> "OffscreenRenderer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class RenderedFrames:
    """What :func:`render_replay_frames` wrote.

    Attributes:
        frames: PNG paths, one per rendered control step.
        steps: (F,) the control steps rendered (indices into the replay's time grid).
        t: (F,) their times, s.
        gif: the animated GIF, or None.
        backend: "egl" or "osmesa".
        size: (width, height) of the PNGs, px.
        wall_s: seconds spent rendering and writing (wall clock).
    """

    frames: list[Path]
    steps: np.ndarray
    t: np.ndarray
    gif: Path | None
    backend: str
    size: tuple[int, int]
    wall_s: float
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (paths as strings)."""
        return {"frames": [str(p) for p in self.frames], "steps": self.steps.tolist(), "t_s": self.t.tolist(),
                "gif": None if self.gif is None else str(self.gif), "backend": self.backend,
                "size_px": list(self.size), "wall_s": self.wall_s, **self.extra}


def _select_steps(K: int, every: int, steps: Sequence[int] | None) -> np.ndarray:
    if steps is not None:
        s = np.unique(np.asarray(list(steps), dtype=np.int64))
        if len(s) == 0 or s.min() < 0 or s.max() >= K:
            raise ValueError(f"steps must be control steps in [0, {K - 1}], got {list(steps)}")
        return s
    if every < 1:
        raise ValueError(f"every must be >= 1 control step, got {every}")
    return np.unique(np.r_[np.arange(0, K, every), K - 1])


def render_replay_frames(
    scene: Scene,
    q: np.ndarray,
    executed: Any,
    out_dir: str | os.PathLike,
    *,
    every: int = 10,
    steps: Sequence[int] | None = None,
    width: int = 640,
    height: int = 480,
    view: str | CameraView = "arm",
    gif: bool = False,
    gif_width: int = 320,
    backend: str | None = None,
    max_segments: int = 1500,
    label: bool = True,
) -> RenderedFrames:
    """Render a replay as PNG frames ``out_dir/frame_<step>.png`` (and ``out_dir/replay.gif``).

    Args:
        scene: the replay's scene (:func:`callibench.robot.scene.build_scene`).
        q: (K, n) joint angles per control step, rad (:attr:`ReplayResult.q_exec`).
        executed: the executed Trajectory (paper frame, mm; K poses on the control grid), whose
            tip path up to each rendered step is drawn.
        out_dir: folder for the frames (created).
        every: render every ``every``-th control step, plus the last.
        steps: explicit control steps to render instead (overrides ``every``).
        width, height: image size, px.
        view: a :data:`VIEWS` name ("arm", "paper"), "both" (the two side by side, each
            ``width // 2`` wide), or a :class:`CameraView`.
        gif: also write an animated GIF, ``gif_width`` px wide, played at the replay's speed.
        backend: "egl" or "osmesa" (default :func:`gl_backend`).
        max_segments: the drawn path is thinned to at most this many capsules.
        label: write the time (s) and the control step in the bottom-left corner.

    Returns a :class:`RenderedFrames`. Raises RuntimeError without an offscreen GL backend
    (the message names the packages), ValueError for mismatched inputs or bad steps.
    """
    import mujoco
    from PIL import Image

    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    K = len(q)
    if len(executed) != K or q.shape[1] != scene.arm.n:
        raise ValueError(f"q must be (K, {scene.arm.n}) with one executed pose per row; got {q.shape} and {len(executed)} poses")
    if isinstance(view, str) and view not in VIEWS and view != "both":
        raise ValueError(f"unknown view {view!r}; use one of {', '.join(VIEWS)} or 'both'")
    # "both": the two views side by side, each half the width.
    cams = [VIEWS["arm"], VIEWS["paper"]] if view == "both" else [VIEWS[view] if isinstance(view, str) else view]
    tile_w = width // len(cams)
    if tile_w < 16:
        raise ValueError(f"width {width} px is too small for {len(cams)} views side by side")
    sel = _select_steps(K, every, steps)
    wall0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    p_w, contact = tip_path_world(scene, executed)
    c = scene.placement.cell_mm / 2.0
    centre, _ = scene.paper_to_world(np.array([c, c, 0.0]), np.array([0.0, 0.0, 0.0, 1.0]))
    d = mujoco.MjData(scene.model)
    frames: list[Path] = []
    images: list[np.ndarray] = []
    with OffscreenRenderer(scene.model, tile_w, height, backend=backend, max_extra_geoms=max_segments + 1) as r:
        for k in sel:
            scene.set_q(q[k], d)
            segs, on = path_segments(p_w[: k + 1], contact[: k + 1], max_segments)
            text = ("t\nstep", f"{executed.t[k] - executed.t[0]:.2f} s\n{k} / {K - 1}") if label else None
            tiles = []
            for i, cam in enumerate(cams):
                r.aim(centre + np.asarray(cam.lookat_offset_m), cam)
                tiles.append(r.render(d, segs, on, text=text if i == 0 else None))
            img = np.hstack(tiles)
            if img.shape[1] < width:  # an odd width split in two: pad the last column
                img = np.pad(img, ((0, 0), (0, width - img.shape[1]), (0, 0)), mode="edge")
            f = out / f"frame_{int(k):05d}.png"
            Image.fromarray(img).save(f, optimize=True)
            frames.append(f)
            if gif:
                images.append(img)
        backend_used = r.backend
    gif_path = None
    if gif and images:
        gw = min(int(gif_width), width)
        gh = max(1, int(round(height * gw / width)))
        pics = [Image.fromarray(im).resize((gw, gh), Image.LANCZOS).quantize(colors=64) for im in images]
        dt = np.diff(executed.t[sel]) if len(sel) > 1 else np.array([0.1])
        durations = [int(max(20, round(x * 1000))) for x in np.r_[dt, 1.0]]  # hold the last frame 1 s
        gif_path = out / "replay.gif"
        pics[0].save(gif_path, save_all=True, append_images=pics[1:], duration=durations, loop=0, optimize=True)
    return RenderedFrames(frames, sel, executed.t[sel].copy(), gif_path, backend_used, (width, height),
                          time.perf_counter() - wall0,
                          extra={"view": view if isinstance(view, str) else asdict(view), "every": every})
