"""ghtr (G-HTR reimplemented): character graphs on hand-checkable shapes, labels and coverage
targets, the decoder's numpy steps against the torch forward pass, the visited-node mask, the
coverage loss, the step cap, weights files, the method."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from safetensors.torch import save_file
from skimage.morphology import skeletonize

from callibench.baselines.ghtr.data import FontSample
from callibench.baselines.ghtr.evaluate import order_scores, penup_f1
from callibench.baselines.ghtr.graph import EDGE_TYPES, KINDS, GraphConfig, GraphError, build_graph
from callibench.baselines.ghtr.labels import coverage_labels, stroke_times, visit_labels
from callibench.baselines.ghtr.method import GHTRMethod, sequence_to_centerline
from callibench.baselines.ghtr.model import GHTRNet, ModelConfig, collate, decode_greedy, skeleton_adjacency
from callibench.baselines.ghtr.labels import VisitLabels
from callibench.baselines.ghtr.model import GraphBatch
from callibench.baselines.ghtr.train import VisitData, make_loss
from callibench.baselines.ghtr.weights import WeightsError, load_weights, save_weights
from callibench.canvas import DEFAULT_CANVAS
from callibench.trajectory import Centerline

H = W = 256
J, E, S, B, CT = (KINDS.index(k) for k in ("junction", "end", "sample", "branch", "contour"))


def _bar() -> np.ndarray:
    im = np.zeros((H, W), np.float32)
    im[120:136, 40:216] = 1
    return im


def _L() -> np.ndarray:
    im = np.zeros((H, W), np.float32)
    im[40:200, 60:76] = 1
    im[184:200, 60:200] = 1
    return im


def _cross() -> np.ndarray:
    im = _bar()
    im[40:216, 120:136] = 1
    return im


def _ring() -> np.ndarray:
    yy, xx = np.mgrid[:H, :W]
    r = np.hypot(yy - 127.5, xx - 127.5)
    return ((r < 80) & (r > 64)).astype(np.float32)


def _counts(g) -> dict[str, int]:
    return {k: int(np.sum(g.kind == i)) for i, k in enumerate(KINDS)}


def _skel_degrees(g, kind: int) -> list[int]:
    return sorted(g.degree[: g.n_skel][g.kind[: g.n_skel] == kind].tolist())


@pytest.mark.parametrize("name,image,junctions,ends,branches,contours", [
    ("bar", _bar, [], [1, 1], 1, 1),
    ("L", _L, [], [1, 1], 1, 1),
    ("cross", _cross, [4], [1, 1, 1, 1], 4, 1),
    ("ring", _ring, [], [], 1, 2),
])
def test_graph_shapes(name, image, junctions, ends, branches, contours):
    im = image()
    g = build_graph(im)
    c = _counts(g)
    assert _skel_degrees(g, J) == junctions
    assert _skel_degrees(g, E) == ends
    assert c["branch"] == branches
    # every skeleton sample lies inside a branch: degree 2
    assert set(_skel_degrees(g, S)) <= {2}
    # sample count follows the skeleton's length at 6 px spacing (the skeleton pixel count is the
    # independent length estimate; diagonal steps make it a lower bound of the path length)
    n_pix = int(skeletonize(im >= 0.5).sum())
    assert abs(g.n_skel - (n_pix / 6.0 + len(ends) + len(junctions))) <= 0.2 * n_pix / 6.0 + 3
    # contour samples every 10 px along each boundary (perimeter from the ink's boundary pixels)
    assert c["contour"] > 0
    et = g.edge_type
    ct_nodes = np.nonzero(g.kind == CT)[0]
    # one skeleton<->contour edge per contour node, two contour edges each (closed rings)
    sc = g.edge_index[:, et == EDGE_TYPES.index("skel_contour")]
    assert sorted(np.bincount(sc[1], minlength=g.n_nodes)[ct_nodes].tolist()) == [1] * len(ct_nodes)
    cc = g.edge_index[:, et == EDGE_TYPES.index("contour")]
    assert set(np.bincount(cc[0], minlength=g.n_nodes)[ct_nodes].tolist()) == {2}
    # rings: contour components = number of boundaries (connected components of contour edges)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    A = coo_matrix((np.ones(cc.shape[1]), (cc[0], cc[1])), shape=(g.n_nodes, g.n_nodes)).tocsr()[ct_nodes][:, ct_nodes]
    assert connected_components(A)[0] == contours
    # every scale-0 node is tied to a branch node
    sc_edges = g.edge_index[:, et == EDGE_TYPES.index("scale")]
    assert set(range(g.n_skel)) <= set(sc_edges[0].tolist())


def test_graph_features_width_and_normals():
    g = build_graph(_bar())
    mid = (g.kind == S) & (np.abs(g.pos[:, 0] - 128) < 40)
    assert mid.any()
    # a 16 px band: 2 * dt - 1 with dt = 8 px (distance to the nearest paper pixel centre)
    assert np.allclose(g.width[mid], 15.0)
    ink = _bar() >= 0.5
    ct = np.nonzero(g.kind == CT)[0]
    nrm = g.x[ct, 5:7]
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-5)
    out = g.pos[ct] + 3.0 * nrm
    inside = g.pos[ct] - 3.0 * nrm
    sample = lambda p: ink[np.clip((p[:, 1] - 0.5).round().astype(int), 0, H - 1), np.clip((p[:, 0] - 0.5).round().astype(int), 0, W - 1)]  # noqa: E731
    assert sample(out).mean() < 0.1 and sample(inside).mean() > 0.9


def test_graph_bad_input_and_caps():
    with pytest.raises(GraphError, match="no ink"):
        build_graph(np.zeros((H, W), np.float32))
    specks = np.zeros((H, W), np.float32)
    specks[::6, ::6] = 1.0  # ~1,800 one-pixel specks
    with pytest.raises(GraphError, match="specks"):
        build_graph(specks)
    many = np.zeros((H, W), np.float32)
    for r in range(4, 250, 8):
        for c in range(4, 250, 8):
            many[r : r + 3, c : c + 3] = 1.0  # 961 dots of 9 px
    cfg = GraphConfig()
    g = build_graph(many, cfg)
    assert g.n_nodes <= cfg.max_nodes
    assert _counts(g)["branch"] <= cfg.max_components
    with pytest.raises(ValueError, match="2-D"):
        build_graph(np.ones(5))


def _two_stroke_labels(g):
    # the cross: stroke 0 left -> right along the bar, stroke 1 top -> bottom
    s0 = np.column_stack([np.linspace(48, 208, 60), np.full(60, 128.0)])
    s1 = np.column_stack([np.full(60, 128.0), np.linspace(48, 208, 60)])
    return visit_labels(g, [s0, s1], [np.full(60, 16.0), np.full(60, 12.0)]), [s0, s1]


def test_visit_labels_follow_the_medians():
    g = build_graph(_cross())
    lab, (s0, s1) = _two_stroke_labels(g)
    assert lab.penup.tolist().count(1.0) == 2 and lab.penup[-1] == 1.0
    assert np.all(np.diff(lab.stroke) >= 0) and set(lab.stroke.tolist()) == {0, 1}
    u0 = g.pos[lab.nodes[lab.stroke == 0], 0]
    v1 = g.pos[lab.nodes[lab.stroke == 1], 1]
    assert np.all(np.diff(u0) > 0) and np.all(np.diff(v1) > 0)  # visited in writing direction
    assert np.all(lab.nodes < g.n_skel) and np.all(np.diff(lab.nodes) != 0)
    assert np.allclose(lab.widths[lab.stroke == 0], 16.0) and np.allclose(lab.widths[lab.stroke == 1], 12.0)
    with pytest.raises(ValueError):
        visit_labels(g, [], [])


def _point_to_polyline(p: np.ndarray, poly: np.ndarray, n: int = 4000) -> float:
    """Distance from p to a polyline by dense sampling (an independent reference)."""
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.column_stack([np.interp(np.linspace(0, s[-1], n), s, poly[:, k]) for k in range(2)])
    return float(np.min(np.linalg.norm(q - p, axis=1)))


def test_coverage_labels_cover_every_node_once_in_writing_order():
    g = build_graph(_cross())
    s0 = np.column_stack([np.linspace(48, 208, 60), np.full(60, 128.0)])
    s1 = np.column_stack([np.full(60, 128.0), np.linspace(48, 208, 60)])
    w0 = np.linspace(10.0, 20.0, 60)
    lab = coverage_labels(g, [s0, s1], [w0, np.full(60, 12.0)])
    # every skeleton node exactly once (the mask never hides a target; decoding ends when covered)
    assert sorted(lab.nodes.tolist()) == list(range(g.n_skel))
    assert lab.penup.tolist().count(1.0) == 2 and lab.penup[-1] == 1.0
    assert np.all(np.diff(lab.stroke) >= 0) and set(lab.stroke.tolist()) == {0, 1}
    # each node belongs to the stroke whose median passes closest (dense-sampling reference)
    for n, k in zip(lab.nodes, lab.stroke):
        d = [_point_to_polyline(g.pos[n], s) for s in (s0, s1)]
        assert d[k] <= min(d) + 1e-6
    # in writing order along each stroke, including the skeleton past the medians' ends (u < 48:
    # before the start; v > 208: after the end)
    u0 = g.pos[lab.nodes[lab.stroke == 0], 0]
    v1 = g.pos[lab.nodes[lab.stroke == 1], 1]
    assert np.all(np.diff(u0) > 0) and np.all(np.diff(v1) > 0)
    assert u0[0] < 48 and v1[-1] >= 208 - 1e-9
    # widths interpolated along the median (10 -> 20 px over u 48 -> 208), clamped at its ends
    inner = (u0 >= 48) & (u0 <= 208)
    expect = 10.0 + 10.0 * (u0[inner] - 48) / 160
    np.testing.assert_allclose(lab.widths[lab.stroke == 0][inner], expect, atol=0.2)
    assert np.allclose(lab.widths[lab.stroke == 1], 12.0)
    with pytest.raises(ValueError, match="width arrays"):
        coverage_labels(g, [s0, s1], [w0])
    with pytest.raises(ValueError, match="no strokes"):
        coverage_labels(g, [], [])


def test_order_scores_true_and_reversed():
    im = _cross()
    g = build_graph(im)
    lab, (s0, s1) = _two_stroke_labels(g)
    # four strokes: the two arms of each line written separately, so tau has room
    h1, h2 = s0[:28], s0[32:]
    v1, v2 = s1[:28], s1[32:]
    strokes = [h1, h2, v1, v2]
    lab = visit_labels(g, strokes, [np.full(len(s), 10.0) for s in strokes])
    fs = FontSample("+", (im * 255).astype(np.uint8), g, lab, 4)
    mm = lambda ss: Centerline([DEFAULT_CANVAS.px_to_mm(s) for s in ss], [np.ones(len(s)) for s in ss])  # noqa: E731
    assert order_scores(fs, mm(strokes))["kendall_tau"] == pytest.approx(1.0)
    assert order_scores(fs, mm(strokes))["pair_order"] == pytest.approx(1.0)
    rev = order_scores(fs, mm(strokes[::-1]))
    assert rev["kendall_tau"] == pytest.approx(-1.0) and rev["pair_order"] == 0.0
    t = stroke_times(lab, np.asarray([], np.int64), 4)
    assert np.all(t == 0.0)  # nothing visited: all tied at the end


def test_penup_f1_matches_by_hand():
    true = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    assert penup_f1(true, true + 1.0) == pytest.approx(1.0)
    assert penup_f1(true, np.array([[0.0, 0.5], [50.0, 50.0]])) == pytest.approx(2 * 0.5 * (1 / 3) / (0.5 + 1 / 3))
    assert penup_f1(true, np.zeros((0, 2))) == 0.0


def _net(**kw) -> GHTRNet:
    torch.manual_seed(0)
    return GHTRNet(ModelConfig(d=16, layers=2, **kw)).eval()


@pytest.mark.parametrize("never_stop", [False, True])
def test_numpy_decoder_matches_torch_forward(never_stop):
    net = _net(max_steps=400)
    if never_stop:  # the whole masked walk over every node, so late steps (mask, free neighbours) are compared too
        with torch.no_grad():
            net.stop_bias.bias.fill_(-1e6)
    g = build_graph(_cross())
    nodes, widths, pens, capped = decode_greedy(net, g)
    assert 1 <= len(nodes) <= g.n_skel
    if never_stop:
        assert len(nodes) == g.n_skel and not capped
    gb = collate([g])
    with torch.no_grad():
        out = net(gb, torch.from_numpy(nodes)[None], torch.tensor(widths, dtype=torch.float32)[None],
                  torch.tensor(pens, dtype=torch.float32)[None])
    lg = out["logits"][0].numpy()
    # the numpy steps chose the torch forward pass's argmax at every step
    assert np.array_equal(lg[: len(nodes), :-1].argmax(1), nodes)
    np.testing.assert_allclose(out["width"][0].numpy(), widths, rtol=1e-4, atol=1e-4)
    assert np.array_equal(out["penup"][0].numpy() > 0, pens)
    if not capped:
        assert lg[len(nodes)].argmax() == lg.shape[1] - 1  # stop chosen after the last node


def _never_stop(**kw) -> GHTRNet:
    net = _net(**kw)
    with torch.no_grad():
        net.stop_bias.bias.fill_(-1e6)  # never stops on its own
    return net


def test_decoding_step_cap():
    g = build_graph(_ring())
    nodes, _, _, capped = decode_greedy(_never_stop(max_steps=5), g)
    assert capped and len(nodes) == 5
    nodes, _, _, capped = decode_greedy(_never_stop(max_steps=100000, steps_per_node=0.5), g)
    assert capped and len(nodes) == int(0.5 * g.n_skel + 8) < g.n_skel


@pytest.mark.parametrize("image", [_cross, _ring, _L])
def test_decoder_masks_visited_nodes_and_stops_when_covered(image):
    g = build_graph(image())
    for seed in range(3):
        torch.manual_seed(seed)
        net = GHTRNet(ModelConfig(d=16, layers=2, max_steps=100000, steps_per_node=100.0)).eval()
        with torch.no_grad():
            net.stop_bias.bias.fill_(-1e6)
        nodes, _, _, capped = decode_greedy(net, g)
        # no node twice, every node once, and the end is coverage (not the generous cap)
        assert sorted(nodes.tolist()) == list(range(g.n_skel)) and not capped


def test_skeleton_adjacency_matches_the_branches():
    g = build_graph(_cross())
    A = skeleton_adjacency(g)
    assert np.array_equal(A, A.T) and np.all(np.diag(A) == 0)
    # a tree with 4 arms: n - 1 edges, the junction of degree 4, ends of degree 1
    assert A.sum() / 2 == g.n_skel - 1
    deg = A.sum(1)
    assert sorted(deg[g.kind[: g.n_skel] == J].tolist()) == [4.0]
    assert sorted(deg[g.kind[: g.n_skel] == E].tolist()) == [1.0] * 4
    for i in range(g.n_skel):
        assert set(np.nonzero(A[i])[0].tolist()) == set(g.skeleton_neighbours(i).tolist())


def test_coverage_loss_by_hand_and_repeats_refused():
    g = build_graph(_L())
    order = np.argsort(g.pos[: g.n_skel, 1] * 1000 + g.pos[: g.n_skel, 0])
    T = len(order)
    pen = np.zeros(T)
    pen[-1] = 1.0
    lab = VisitLabels(order, np.full(T, 15.0), pen, np.zeros(T, np.int64))
    fs = FontSample("L", (_L() * 255).astype(np.uint8), g, lab, 1, lab)
    net = _net()
    batch = VisitData([fs]).batch(np.arange(1), 0)
    out = net(GraphBatch(**batch["graph"]), batch["tgt"], batch["width"], batch["penup"])
    # unvisited mass before step t, by hand from the node widths: 1 - sum of the first t widths / total
    w = g.width[: g.n_skel]
    expect = 1.0 - np.concatenate([[0.0], np.cumsum(w[order])]) / w.sum()
    np.testing.assert_allclose(out["unvisited"][0].detach().numpy(), expect, atol=1e-5)
    assert abs(float(out["unvisited"][0, -1])) < 1e-6
    lg = out["logits"][0].detach().numpy()
    # the mask: a node visited before step t has logit -inf at t; after the last step only stop is left
    for t in (1, T // 2, T):
        assert np.all(np.isneginf(lg[t, order[:t]]))
    assert np.all(np.isneginf(lg[T, :-1])) and np.isfinite(lg[T, -1])
    p = np.exp(lg[:T] - lg[:T].max(1, keepdims=True))
    p_stop = p[:, -1] / p.sum(1)
    parts = make_loss(1.0, 1.0, lambda_coverage=1.0)(net, batch)
    assert float(parts["coverage"].detach()) == pytest.approx(float(np.mean(p_stop * expect[:T])), rel=1e-4)
    rep = VisitLabels(np.concatenate([order, order[:1]]), np.full(T + 1, 15.0), np.zeros(T + 1), np.zeros(T + 1, np.int64))
    with pytest.raises(ValueError, match="repeat a node"):
        VisitData([FontSample("L", fs.image, g, rep, 1, rep)]).batch(np.arange(1), 0)


def test_sequence_to_centerline_splits_and_collapses():
    g = build_graph(_bar())
    order = np.argsort(g.pos[: g.n_skel, 0])
    seq = np.concatenate([order[:5], order[4:5], order[-3:]])  # repeat, then a jump of > 24 px
    pens = np.zeros(len(seq), bool)
    pens[2] = True
    cl = sequence_to_centerline(g, seq, np.full(len(seq), 10.0), pens, DEFAULT_CANVAS, route=False)
    assert [len(s) for s in cl.strokes] == [3, 2, 3]
    assert np.allclose(cl.widths[0], 10.0 * DEFAULT_CANVAS.mm_per_px)
    # routed (version 2): the same three strokes (no skeleton path of <= 24 px to the far end),
    # now drawn through the skeleton pixels between the nodes
    cl = sequence_to_centerline(g, seq, np.full(len(seq), 10.0), pens, DEFAULT_CANVAS, route=True)
    assert len(cl) == 3
    skel = skeletonize(_bar() >= 0.5)
    for st in cl.strokes:
        px = DEFAULT_CANVAS.mm_to_px(st)
        assert np.all(np.diff(px[:, 0]) > 0)  # left to right, no back-and-forth
        r, c = np.round(px[:, 1] - 0.5).astype(int), np.round(px[:, 0] - 0.5).astype(int)
        assert skel[r, c][1:-1].all()  # the inserted points are skeleton pixels


def test_hop_points_follow_the_skeleton():
    g = build_graph(_L())
    skel = skeletonize(_L() >= 0.5)
    A = skeleton_adjacency(g)
    seen = set()
    for a, b in zip(*np.nonzero(np.triu(A))):
        q = g.hop_points(int(a), int(b))
        assert np.array_equal(q, g.hop_points(int(b), int(a))[::-1])
        chain = np.vstack([g.pos[a], q, g.pos[b]])
        assert np.all(np.linalg.norm(np.diff(chain, axis=0), axis=1) <= np.sqrt(2) + 1e-9)  # 8-connected steps
        r, c = np.round(q[:, 1] - 0.5).astype(int), np.round(q[:, 0] - 0.5).astype(int)
        assert skel[r, c].all()
        seen |= set(zip(r.tolist(), c.tolist()))
    # the edges' pixels plus the nodes' own pixels are the whole (unpruned, junction-free) skeleton
    nodes = {(int(round(v - 0.5)), int(round(u - 0.5))) for u, v in g.pos[: g.n_skel]}
    assert seen | nodes == set(zip(*[x.tolist() for x in np.nonzero(skel)]))
    assert g.hop_points(0, 0).shape == (0, 2)


def test_routing_goes_through_a_drawn_junction_and_lifts_across_paper():
    g = build_graph(_cross())
    j = int(np.nonzero(g.kind[: g.n_skel] == J)[0][0])
    nb = g.skeleton_neighbours(j)
    left = int(nb[np.argmin(g.pos[nb, 0])])
    right = int(nb[np.argmax(g.pos[nb, 0])])
    cl = sequence_to_centerline(g, np.array([left, right]), np.array([10.0, 10.0]), np.array([False, True]), DEFAULT_CANVAS,
                                route=True)
    assert len(cl) == 1  # the pen stays down through the junction
    px = DEFAULT_CANVAS.mm_to_px(cl.strokes[0])
    assert np.min(np.linalg.norm(px - g.pos[j], axis=1)) < 1.0
    # two ends of different arms 100+ px apart along the skeleton: the pen lifts
    ends = np.nonzero(g.kind[: g.n_skel] == E)[0]
    cl = sequence_to_centerline(g, ends[:2], np.array([10.0, 10.0]), np.array([False, True]), DEFAULT_CANVAS, route=True)
    assert len(cl) == 2


def test_training_loss_falls_on_synthetic_labels():
    from callibench.training import LoopConfig, fit

    samples = []
    for im in (_cross(), _L()):
        g = build_graph(im)
        skel = np.nonzero(g.kind[: g.n_skel] != J)[0]
        o = skel[np.lexsort((g.pos[skel, 0], g.pos[skel, 1]))]
        lab = visit_labels(g, [g.pos[o]], [np.full(len(o), 15.0)])
        samples.append(FontSample("x", (im * 255).astype(np.uint8), g, lab, 1, coverage_labels(g, [g.pos[o]], [np.full(len(o), 15.0)])))
    torch.manual_seed(0)
    net = GHTRNet(ModelConfig(d=16, layers=1))
    loss = make_loss(1.0, 1.0)
    data = VisitData(samples)
    first = float(loss(net, data.batch(np.arange(2), 0))["ce"].detach())
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        res = fit(net, loss, data, LoopConfig(epochs=60, batch_size=2, lr=1e-2, progress=False), tmp, log=lambda m: None,
                  log_every=1000)
    last = float(loss(res.model, data.batch(np.arange(2), 0))["ce"].detach())
    assert last < 0.5 * first


def test_weights_roundtrip_and_refusal(tmp_path):
    net = _net()
    p = tmp_path / "w.safetensors"
    save_weights(p, net, GraphConfig(), {"note": "test"})
    back, gc, info = load_weights(p, ModelConfig(d=16, layers=2), GraphConfig())
    assert info["note"] == "test" and gc == GraphConfig()
    for k, v in net.state_dict().items():
        assert torch.equal(v, back.state_dict()[k])
    with pytest.raises(WeightsError, match=r"model\.d: file 16, expected 64"):
        load_weights(p, ModelConfig(), GraphConfig())
    with pytest.raises(WeightsError, match=r"graph\.step_px"):
        load_weights(p, ModelConfig(d=16, layers=2), GraphConfig(step_px=4.0))
    other = tmp_path / "other.safetensors"
    save_file({"a": torch.zeros(2)}, str(other))
    with pytest.raises(WeightsError, match="format"):
        load_weights(other)
    with pytest.raises(WeightsError, match="no ghtr weights"):
        load_weights(tmp_path / "missing.safetensors")
    m = GHTRMethod(p)  # the method refuses a file of another config in setup
    with pytest.raises(WeightsError, match="another config"):
        m.setup()


def test_method_registered_and_predicts():
    from callibench.methods import check_prediction, get_method

    m = get_method("ghtr")
    assert isinstance(m, GHTRMethod) and m.output == "centerline"
    m.setup()
    for im in (_cross(), _ring()):
        cl = m.predict(im, DEFAULT_CANVAS, sample_id="synthetic-shape")
        assert isinstance(cl, Centerline) and len(cl) >= 1
        check_prediction(cl, m.output)
        assert m.last_info["steps"] <= m.last_info["skeleton_nodes"]  # visited nodes are masked
    dot = np.zeros((H, W), np.float32)
    dot[100:104, 100:104] = 1.0
    cl = m.predict(dot, DEFAULT_CANVAS, sample_id="dot")
    assert len(cl) >= 1 and all(np.all(np.isfinite(s)) for s in cl.strokes)
    with pytest.raises(GraphError):
        m.predict(np.zeros((H, W), np.float32), DEFAULT_CANVAS, sample_id="empty")


def test_committed_weights_reproduce_their_reference():
    import json

    from callibench.baselines.ghtr.method import CONFIG, HERE
    from callibench.baselines.ghtr.reference import reference_outputs

    ref = json.loads((HERE / "weights" / f"{CONFIG['config']}_reference.json").read_text())
    got = reference_outputs(GHTRMethod())
    for name, r in ref["outputs"].items():
        assert got[name]["nodes"] == r["nodes"], name
        assert got[name]["penup"] == r["penup"] and got[name]["capped"] == r["capped"]
        np.testing.assert_allclose(got[name]["widths_px"], r["widths_px"], atol=1e-4)


def test_close_ink_fills_streaks_and_small_holes_only():
    from callibench.baselines.ghtr.graph import close_ink

    ink = np.zeros((H, W), bool)
    ink[100:140, 0:200] = True  # touches the left border
    ink[119:121, 20:180] = False  # a 2 px dry-brush streak along the stroke
    ink[60:80, 60:80] = True
    ink[62:78, 62:78] &= ~(np.add.outer(np.arange(16), np.arange(16)) % 5 == 0)  # pinhole lines inside
    big = np.zeros((H, W), bool)
    big[150:250, 150:250] = True
    big[180:220, 180:220] = False  # a 1,600 px hole: a real counter, kept
    ink |= big
    out = close_ink(ink, 2, 64)
    assert out[119:121, 20:180].all()  # the streak is closed
    assert out[60:80, 60:80].all()  # the pinholes are filled
    assert not out[185:215, 185:215].any()  # the large hole stays
    assert out[100:140, 0].all()  # no erosion at the image border
    assert not out[0:50].any() and np.all(out >= ink)  # nothing far away, ink only added


def test_graph_over_the_cap_closes_streaks_before_coarsening():
    im = np.zeros((H, W), np.float32)
    im[100:140, 20:236] = 1.0
    for r in range(104, 137, 4):
        im[r, 24:232] = 0.0  # dry-brush streaks: the 0.5 threshold splits the stroke into 9 slivers
    base = build_graph(im, GraphConfig(close_px=0, hole_px=0, max_nodes=10_000))
    cfg = GraphConfig(max_nodes=base.n_nodes - 1)
    g = build_graph(im, cfg)
    assert g.n_nodes <= cfg.max_nodes and g.steps == (cfg.step_px, cfg.contour_step_px)  # closed, not coarsened
    assert _counts(g)["branch"] < _counts(base)["branch"]
    off = build_graph(im, GraphConfig(close_px=0, hole_px=0, max_nodes=base.n_nodes - 1))
    assert off.steps[0] > cfg.step_px  # without the fallback only the spacing could give
