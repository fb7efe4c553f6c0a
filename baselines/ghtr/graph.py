"""Character graphs for ``ghtr``: the ink's structure as a multi-scale graph (numpy only, no torch).

From a coverage image (H, W), binarised at ``threshold`` (0.5, the metrics' threshold):

* **Skeleton nodes** (scale 0): the junctions (skeleton pixels of degree >= 3; a cluster of
  touching junction pixels is one node at its centroid), the ends (degree 1), and points sampled
  every ``step_px`` along each skeleton branch (a loop without junctions or ends is sampled all
  round, at least 3 points). These are the nodes the decoder may visit.
* **Branch nodes** (scale 1): one per skeleton branch, at the branch's middle sample.
* **Contour nodes** (scale 2): samples every ``contour_step_px`` along the ink's boundary
  (``skimage.measure.find_contours`` at the threshold), outer and hole boundaries alike.

Edges (stored both ways, with a type): 0 along the skeleton (consecutive samples of a branch;
junction and end nodes join the branches they close); 1 contour -> its nearest skeleton node
("skeleton to the nearby contour"); 2 along the contour; 3 between scales (every sample of a
branch to its branch node); 4 branch node to branch node when the branches share a junction.

Node features (``FEATURES``): position (u / W, v / H), local full width ``2 dt - 1`` px (the
distance field of the skeleton baseline) / 32, curvature (turning angle in radians / pi along the
branch or contour), skeleton degree / 4, contour outward normal (nx, ny; 0 off the contour), the
tangent's doubled angle (cos 2a, sin 2a: a direction without a sign) and a one-hot of the kind.

Bad input: no ink raises :class:`GraphError`. Size is capped: ink components smaller than
``min_area_px`` are dropped, only the ``max_components`` largest are kept; a graph over
``max_nodes`` at the base spacing is rebuilt from the ink closed by a disk of ``close_px`` with
holes up to ``hole_px`` filled (dry-brush streaks and pinholes otherwise split strokes into
loops and fragments: on 11 of 79 held-out scans-like characters, whose /m IoU rose from 0.43 to
0.76), and then the sampling steps double until the graph has at most ``max_nodes`` nodes, so
hundreds of specks cannot blow it up.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree
from skimage.measure import find_contours
from skimage.morphology import skeletonize

from ..skeleton.method import trace_skeleton

__all__ = ["GraphError", "GraphConfig", "CharGraph", "build_graph", "skeleton_adjacency", "FEATURES", "KINDS", "EDGE_TYPES"]

KINDS = ("junction", "end", "sample", "branch", "contour")
EDGE_TYPES = ("skeleton", "skel_contour", "contour", "scale", "branch")
FEATURES = ("u", "v", "width", "curvature", "degree", "normal_x", "normal_y", "cos2a", "sin2a") + tuple(f"is_{k}" for k in KINDS)
WIDTH_SCALE_PX = 32.0  # width feature unit (a broad brush stroke at 256 px)


class GraphError(ValueError):
    """The image has no usable ink to build a character graph from."""


@dataclass(frozen=True)
class GraphConfig:
    """Graph settings (pixel units of the input image)."""

    threshold: float = 0.5
    step_px: float = 6.0
    contour_step_px: float = 10.0
    min_area_px: int = 6
    max_components: int = 48
    max_nodes: int = 900
    spur_factor: float = 1.0  # end branches shorter than spur_factor x the junction's width are spurs
    close_px: int = 2  # over max_nodes at the base spacing: close the ink with a disk of this radius ...
    hole_px: int = 64  # ... and fill holes of at most this many px, before doubling the spacing

    @classmethod
    def from_dict(cls, d: dict) -> "GraphConfig":
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})


@dataclass
class CharGraph:
    """One character graph (positions in pixel (u, v) of the input image, u right, v down).

    Attributes:
        pos: (N, 2) float node positions, px.
        kind: (N,) int index into :data:`KINDS`.
        x: (N, F) float32 features, F = len(FEATURES).
        width: (N,) local full width, px (0 on contour nodes).
        degree: (N,) skeleton degree of skeleton nodes (0 elsewhere).
        edge_index: (2, E) int64 directed edges (each undirected edge twice).
        edge_type: (E,) int index into :data:`EDGE_TYPES`.
        n_skel: the first ``n_skel`` nodes are the scale-0 skeleton nodes (the decoder's choices).
        shape: (H, W) of the image.
        steps: (step_px, contour_step_px) actually used (after the size cap).
        edge_paths: {(a, b) with a < b: (K, 2) px} the skeleton pixels (u, v) between the two
            skeleton nodes of an edge along their branch, from a to b (both ends included);
            see :meth:`hop_points`.
    """

    pos: np.ndarray
    kind: np.ndarray
    x: np.ndarray
    width: np.ndarray
    degree: np.ndarray
    edge_index: np.ndarray
    edge_type: np.ndarray
    n_skel: int
    shape: tuple[int, int]
    steps: tuple[float, float]
    edge_paths: dict = field(default_factory=dict)

    def hop_points(self, a: int, b: int) -> np.ndarray:
        """(K, 2) px: the skeleton pixels strictly between skeleton nodes ``a`` and ``b`` along
        their edge, in the order a -> b (empty when they share no recorded edge path)."""
        paths = getattr(self, "edge_paths", None) or {}
        if a < b:
            q = paths.get((a, b))
        else:
            q = paths.get((b, a))
            q = None if q is None else q[::-1]
        if q is None or len(q) <= 2:
            return np.zeros((0, 2))
        return q[1:-1]

    @property
    def n_nodes(self) -> int:
        return len(self.pos)

    def skeleton_neighbours(self, i: int) -> np.ndarray:
        """Scale-0 skeleton neighbours of node ``i``."""
        m = (self.edge_index[0] == i) & (self.edge_type == 0)
        return np.unique(self.edge_index[1, m])


def skeleton_adjacency(g: CharGraph) -> np.ndarray:
    """(n_skel, n_skel) float32 0/1: skeleton edges (type 0) between scale-0 nodes, symmetric."""
    n = g.n_skel
    A = np.zeros((n, n), np.float32)
    m = (g.edge_type == 0) & (g.edge_index[0] < n) & (g.edge_index[1] < n)
    A[g.edge_index[0, m], g.edge_index[1, m]] = 1.0
    A[g.edge_index[1, m], g.edge_index[0, m]] = 1.0
    np.fill_diagonal(A, 0.0)
    return A


def _add_path(paths: dict, u: int, v: int, rc: np.ndarray) -> None:
    """Record the (row, col) pixel path from node u to node v as (u, v) px, keyed (min, max)."""
    if u == v or len(rc) == 0:
        return
    uv = np.asarray(rc, float)[:, ::-1] + 0.5
    key = (min(u, v), max(u, v))
    if key not in paths:
        paths[key] = uv if u < v else uv[::-1]


def _keep_components(ink: np.ndarray, cfg: GraphConfig) -> np.ndarray:
    lab, n = ndimage.label(ink, structure=np.ones((3, 3)))
    if n == 0:
        return ink
    area = np.bincount(lab.ravel())[1:]
    order = np.argsort(-area, kind="stable")
    keep = [i + 1 for i in order[: cfg.max_components] if area[i] >= cfg.min_area_px]
    return np.isin(lab, keep)


def _resample_path(rc: np.ndarray, step: float, closed: bool) -> np.ndarray:
    """Indices into a pixel path (N, 2) roughly ``step`` px apart, both ends kept (open paths)."""
    seg = np.linalg.norm(np.diff(rc, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    n = max(1, int(round(total / step)))
    if closed:
        n = max(3, n)
        targets = np.linspace(0.0, total, n, endpoint=False)
    else:
        targets = np.linspace(0.0, total, n + 1)
    idx = np.searchsorted(s, targets)
    idx = np.clip(idx, 0, len(rc) - 1)
    out = [int(idx[0])]
    for i in idx[1:]:
        if int(i) != out[-1]:
            out.append(int(i))
    if not closed and out[-1] != len(rc) - 1:
        out.append(len(rc) - 1)
    return np.asarray(out)


def _turning(prev: np.ndarray, cur: np.ndarray, nxt: np.ndarray) -> float:
    a, b = cur - prev, nxt - cur
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-9 or nb < 1e-9:
        return 0.0
    return float(np.arccos(np.clip(np.dot(a, b) / (na * nb), -1.0, 1.0)))


def _cluster(points: set, radius: float = 1.5) -> dict:
    """Map each pixel of ``points`` to a cluster id (touching pixels share one)."""
    pts = sorted(points)
    parent = list(range(len(pts)))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    if pts:
        tree = cKDTree(np.asarray(pts, float))
        for i, j in sorted(tree.query_pairs(radius)):
            parent[find(i)] = find(j)
    return {p: find(i) for i, p in enumerate(pts)}


def _path_length(p: list) -> float:
    return float(np.sum(np.linalg.norm(np.diff(np.asarray(p, float), axis=0), axis=1))) if len(p) > 1 else 0.0


def _skeleton_paths(ink: np.ndarray, dt: np.ndarray, cfg: GraphConfig):
    """Branches of the ink's skeleton after one round of spur pruning.

    Returns (branches, junction pixels -> cluster id): each branch is (pixel path, key at its
    start, key at its end) where a key is ("j", cluster) for a junction cluster, ("p", pixel)
    for an end, or None for a loop without either.
    """
    skel = skeletonize(ink)
    nb = ndimage.convolve(skel.astype(np.int64), np.ones((3, 3), np.int64), mode="constant") - 1
    junction_px = {(int(r), int(c)) for r, c in zip(*np.nonzero(skel & (nb >= 3)))}
    jcl = _cluster(junction_px)
    key = lambda q: ("j", jcl[q]) if q in jcl else ("p", q)  # noqa: E731
    branches = []
    for p in trace_skeleton(skel):
        if len(p) == 1:
            branches.append((p, key(p[0]), key(p[0])))
            continue
        a, b = key(p[0]), key(p[-1])
        if a == b and a[0] == "j" and all(q in jcl for q in p):
            continue  # a link inside one junction cluster
        if p[0] == p[-1] and a[0] == "p":
            branches.append((p, None, None))  # a loop with no junction or end
            continue
        branches.append((p, a, b))

    def degrees(bs):
        deg: dict = {}
        for p, a, b in bs:
            if a is not None and len(p) > 1:
                deg[a] = deg.get(a, 0) + 1
                deg[b] = deg.get(b, 0) + 1
        return deg

    deg = degrees(branches)
    kept = []
    for p, a, b in branches:  # spurs: short end branches at a junction
        if a is not None and len(p) > 1 and a != b:
            da, db = deg[a], deg[b]
            if (da == 1 and db >= 3) or (db == 1 and da >= 3):
                j = p[-1] if da == 1 else p[0]
                if _path_length(p) < cfg.spur_factor * (2.0 * dt[j] - 1.0):
                    continue
        kept.append((p, a, b))
    branches = kept
    while True:  # join branches meeting at a key left with degree 2 (a pruned or false junction)
        deg = degrees(branches)
        q = next((k for k, d in sorted(deg.items(), key=str) if d == 2), None)
        two = [i for i, (p, a, b) in enumerate(branches) if q is not None and len(p) > 1 and q in (a, b)]
        if q is None or len(two) != 2 or any(branches[i][1] == branches[i][2] for i in two):
            if q is not None and len(two) == 1 and branches[two[0]][1] == branches[two[0]][2]:
                p, _, _ = branches[two[0]]  # a loop through one false junction: a plain loop
                branches[two[0]] = (p, None, None)
                continue
            break
        (p1, a1, b1), (p2, a2, b2) = branches[two[0]], branches[two[1]]
        if b1 != q:
            p1, a1, b1 = p1[::-1], b1, a1
        if a2 != q:
            p2, a2, b2 = p2[::-1], b2, a2
        merged = (p1 + p2[1:], a1, b2) if a1 != b2 or a1 is None else (p1 + p2[1:], a1, b2)
        branches = [br for i, br in enumerate(branches) if i not in two] + [merged]
    return branches, jcl


def _build(ink: np.ndarray, dt: np.ndarray, cfg: GraphConfig, step: float, cstep: float) -> CharGraph:
    H, W = ink.shape
    branches, jcl = _skeleton_paths(ink, dt, cfg)
    width_of = lambda r, c: max(2.0 * float(dt[int(round(r)), int(round(c))]) - 1.0, 1.0)  # noqa: E731
    deg_key: dict = {}
    for p, a, b in branches:
        if a is not None and len(p) > 1:
            deg_key[a] = deg_key.get(a, 0) + 1
            deg_key[b] = deg_key.get(b, 0) + 1

    pos: list[np.ndarray] = []
    kind: list[int] = []
    curv: list[float] = []
    tang: list[float] = []
    edges: list[tuple[int, int, int]] = []
    node_of_key: dict = {}

    def new_node(xy: np.ndarray, k: int) -> int:
        pos.append(np.asarray(xy, float))
        kind.append(k)
        curv.append(0.0)
        tang.append(0.0)
        return len(pos) - 1

    def key_node(k) -> int:
        if k not in node_of_key:
            if k[0] == "j":
                members = np.asarray([q for q, c in jcl.items() if c == k[1]], float)
                node_of_key[k] = new_node(members.mean(axis=0)[::-1] + 0.5, 0)
            else:
                d = deg_key.get(k, 0)
                node_of_key[k] = new_node(np.asarray(k[1], float)[::-1] + 0.5, 0 if d >= 3 else (1 if d <= 1 else 2))
        return node_of_key[k]

    branch_members: list[list[int]] = []
    paths: dict[tuple[int, int], np.ndarray] = {}
    for p, a, b in branches:
        if len(p) == 1:  # an isolated skeleton pixel: a dot
            branch_members.append([key_node(a)])
            continue
        closed = a is None
        rc = np.asarray(p, float)
        if closed and p[0] == p[-1]:
            rc = rc[:-1]
        idx = _resample_path(rc, step, closed)
        members: list[int] = []
        for n_i, i in enumerate(idx):
            if not closed and n_i == 0:
                members.append(key_node(a))
            elif not closed and n_i == len(idx) - 1:
                members.append(key_node(b))
            else:
                members.append(new_node(rc[i, ::-1] + 0.5, 2))
        P = np.asarray([pos[m] for m in members])
        for n_i, m in enumerate(members):  # curvature and tangent along the branch
            if closed:
                pr, nx = P[(n_i - 1) % len(P)], P[(n_i + 1) % len(P)]
            else:
                pr, nx = P[max(n_i - 1, 0)], P[min(n_i + 1, len(P) - 1)]
            if kind[m] == 2 and (closed or 0 < n_i < len(P) - 1):
                curv[m] = _turning(pr, P[n_i], nx)
            d = nx - pr
            if np.linalg.norm(d) > 0 and kind[m] != 0:
                tang[m] = float(np.arctan2(d[1], d[0]))
        for k_i, (u, v) in enumerate(zip(members[:-1], members[1:])):
            edges.append((u, v, 0))
            _add_path(paths, u, v, rc[idx[k_i] : idx[k_i + 1] + 1])
        if closed and len(members) >= 3:
            edges.append((members[-1], members[0], 0))
            _add_path(paths, members[-1], members[0], np.concatenate([rc[idx[-1] :], rc[: idx[0] + 1]]))
        branch_members.append(members)

    n_skel = len(pos)
    if n_skel == 0:
        raise GraphError("the ink has no skeleton (no component survived the size filter)")
    # Scale 1: one node per branch, at its middle sample, joined to its samples and to the
    # branch nodes that share a junction with it.
    key_branches: dict[int, list[int]] = {}
    for members in branch_members:
        b = len(pos)
        mid = members[len(members) // 2]
        new_node(pos[mid].copy(), 3)
        tang[b] = tang[mid]
        for m in set(members):
            edges.append((m, b, 3))
            if kind[m] == 0:
                key_branches.setdefault(m, []).append(b)
    for bs in key_branches.values():
        for i in range(len(bs)):
            for j in range(i + 1, len(bs)):
                edges.append((bs[i], bs[j], 4))
    # Scale 2: contour samples.
    skel_tree = cKDTree(np.asarray(pos[:n_skel]))
    pad = np.pad(ink.astype(np.float64), 1)
    normals: dict[int, np.ndarray] = {}
    for c in find_contours(pad, 0.5):
        vu = c - 1.0  # back to image pixel indices
        closed = np.allclose(vu[0], vu[-1])
        ring = vu[:-1] if closed and len(vu) > 1 else vu
        if len(ring) < 3:
            continue
        idx = _resample_path(ring, cstep, closed=True)
        ids = []
        for i in idx:
            pt = ring[i, ::-1] + 0.5
            n = new_node(pt, 4)
            pr, nx = ring[(i - 2) % len(ring), ::-1], ring[(i + 2) % len(ring), ::-1]
            t = nx - pr
            tn = t / (np.linalg.norm(t) + 1e-12)
            nrm = np.array([tn[1], -tn[0]])
            # outward: the side without ink
            probe = pt + 1.5 * nrm
            pu, pv = int(np.clip(probe[0] - 0.5, 0, W - 1)), int(np.clip(probe[1] - 0.5, 0, H - 1))
            if ink[pv, pu]:
                nrm = -nrm
            normals[n] = nrm
            tang[n] = float(np.arctan2(tn[1], tn[0]))
            ids.append(n)
            _, j = skel_tree.query(pt)
            edges.append((int(j), n, 1))
        P = np.asarray([pos[i] for i in ids])
        for k, n in enumerate(ids):
            curv[n] = _turning(P[k - 1], P[k], P[(k + 1) % len(P)])
            edges.append((ids[k - 1], n, 2))

    pos_a = np.asarray(pos, float)
    kind_a = np.asarray(kind, np.int64)
    N = len(pos_a)
    ei = np.asarray([(a, b) for a, b, _ in edges], np.int64).reshape(-1, 2)
    et = np.asarray([t for _, _, t in edges], np.int64)
    # dedupe undirected edges, then store both directions
    key = np.sort(ei, axis=1)
    keep = key[:, 0] != key[:, 1]
    key, et = key[keep], et[keep]
    _, first = np.unique(key[:, 0] * N + key[:, 1], return_index=True)
    key, et = key[first], et[first]
    edge_index = np.concatenate([key.T, key[:, ::-1].T], axis=1)
    edge_type = np.concatenate([et, et])
    sk = edge_type == 0
    degree = np.zeros(N, np.int64)
    np.add.at(degree, edge_index[0, sk], 1)
    width = np.zeros(N)
    for i in range(N):
        if kind_a[i] != 4:
            width[i] = width_of(pos_a[i, 1] - 0.5, pos_a[i, 0] - 0.5)
    x = np.zeros((N, len(FEATURES)), np.float32)
    x[:, 0] = pos_a[:, 0] / W
    x[:, 1] = pos_a[:, 1] / H
    x[:, 2] = width / WIDTH_SCALE_PX
    x[:, 3] = np.asarray(curv) / np.pi
    x[:, 4] = degree / 4.0
    for n, nrm in normals.items():
        x[n, 5:7] = nrm
    ang = np.asarray(tang)
    x[:, 7] = np.cos(2 * ang)
    x[:, 8] = np.sin(2 * ang)
    x[np.arange(N), 9 + kind_a] = 1.0
    return CharGraph(pos_a, kind_a, x, width, degree, edge_index, edge_type, n_skel, (H, W), (step, cstep), paths)


def build_graph(image: np.ndarray, config: GraphConfig = GraphConfig()) -> CharGraph:
    """The character graph of a coverage image (H, W) in [0, 1] (1 = ink); see the module docstring.

    Raises:
        GraphError: no pixel reaches the threshold, or no component is at least ``min_area_px``.
        ValueError: ``image`` is not a finite 2-D array.
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 2 or min(img.shape) < 3 or not np.all(np.isfinite(img)):
        raise ValueError(f"ghtr graph: image must be a finite 2-D coverage array of at least 3 x 3 px, got shape {img.shape}")
    ink = img >= config.threshold
    if not ink.any():
        raise GraphError(f"ghtr graph: the image has no ink (no pixel reaches coverage {config.threshold}); nothing to trace")
    ink = _keep_components(ink, config)
    if not ink.any():
        raise GraphError(f"ghtr graph: no ink component has at least {config.min_area_px} px; only specks, nothing to trace")
    step, cstep = config.step_px, config.contour_step_px
    g = _build(ink, ndimage.distance_transform_edt(ink), config, step, cstep)
    if g.n_nodes <= config.max_nodes:
        return g
    if config.close_px > 0 or config.hole_px > 0:
        # too many nodes at the base spacing: typically dry-brush streaks and pinholes splitting
        # the ink into loops and fragments; close them before coarsening the spacing
        ink = _keep_components(close_ink(ink, config.close_px, config.hole_px), config)
    dt = ndimage.distance_transform_edt(ink)
    for _ in range(8):
        g = _build(ink, dt, config, step, cstep)
        if g.n_nodes <= config.max_nodes:
            return g
        step, cstep = 2 * step, 2 * cstep
    raise GraphError(f"ghtr graph: more than {config.max_nodes} nodes even at {step / 2:.0f} px spacing")


def close_ink(ink: np.ndarray, close_px: int, hole_px: int) -> np.ndarray:
    """Binary ink (H, W) closed with a disk of radius ``close_px`` px (zero padding, so the image
    border erodes nothing) and with holes of at most ``hole_px`` px filled."""
    out = np.asarray(ink, bool)
    if close_px > 0:
        r = int(close_px)
        yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
        disk = yy * yy + xx * xx <= r * r
        pad = np.pad(out, r + 1)
        out = ndimage.binary_closing(pad, structure=disk)[r + 1 : -(r + 1), r + 1 : -(r + 1)] | out
    if hole_px > 0:
        lab, n = ndimage.label(~out)
        if n:
            area = np.bincount(lab.ravel())
            border = np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))
            small = area <= hole_px
            small[0] = False
            small[border] = False
            out = out | small[lab]
    return out
