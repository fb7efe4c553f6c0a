"""The ``ghtr`` network (plain torch): a message-passing graph encoder and a pointer decoder.

Encoder: node features (:data:`.graph.FEATURES`) are embedded to ``d`` and updated by
``layers`` residual message-passing layers. A message along edge (j -> i) is a two-layer MLP of
(h_j, h_i, (p_j - p_i) / 32 px, edge type); messages are averaged per receiving node
(``index_add_``) and the node is updated by an MLP of (h_i, mean message) with a LayerNorm.
torch-geometric would give the same layer as a ``MessagePassing`` subclass; plain torch is used
because the graphs are small (< 1,000 nodes), the layer is ten lines, and it adds no wheel
that must match torch 2.13.0's ABI on every machine.

Decoder (autoregressive, pointer style): a GRU whose step input is the embedding of the node
chosen at the previous step with its pen-up flag and width (a learned start vector at step 0),
its initial state a projection of the graph's mean embedding. At each step the state s_t points
at one of the graph's skeleton nodes or at *stop*:

    logit_j = q(s_t) . k(h_j) / sqrt(d) + a(s_t) . phi_j(t)

where phi_j(t) are cheap geometric facts about candidate j at step t: closeness to the node
visited last (exp(-d / 8 px), exp(-d / 32 px), d / 256 px), whether j is its skeleton
neighbour, how many of j's skeleton neighbours are still unvisited (min(n, 3) / 3: 0 or 1 marks
the end of an undrawn run, where a stroke can start), its position, and whether it is an end or
a junction; a(s_t) is a linear read-out of the state.

**Visited nodes are masked** (logit -inf): every skeleton node is drawn at most once, and the
decoding ends when every skeleton node is covered (only *stop* is left), when *stop* wins, or at
the step cap. The training targets (:func:`.labels.coverage_labels`) visit every skeleton node
exactly once in writing order, so the mask never hides a target and no revisit rule is needed;
a jump to an unvisited node far away is how a new stroke starts (with the pen-up flag, or the
method's jump rule). Width (px, softplus) and pen-up (logit: the pen lifts after this node) are
read from (s_t, h_chosen). Training is teacher forced; inference is greedy with a step cap.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from .graph import EDGE_TYPES, FEATURES, KINDS, CharGraph, skeleton_adjacency

__all__ = ["ModelConfig", "GHTRNet", "GraphBatch", "collate", "skeleton_adjacency", "decode_greedy", "N_PHI"]

N_PHI = 9
_END, _JUNCTION = KINDS.index("end"), KINDS.index("junction")


@dataclass(frozen=True)
class ModelConfig:
    """Network size and decoding cap."""

    name: str = "small"
    d: int = 64
    layers: int = 4
    max_steps: int = 1024  # hard cap on decoding steps per image
    steps_per_node: float = 3.0  # and at most this many steps per skeleton node (+ 8)
    width_scale_px: float = 32.0

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class GraphBatch:
    """Graphs concatenated PyG-style plus padded candidate (skeleton node) tables.

    x (M, F), pos (M, 2) px, edge_index (2, E) into the M nodes, edge_type (E,), graph (M,)
    graph id; cand (B, C) node ids of each graph's skeleton nodes padded with 0, cand_mask
    (B, C) bool; cand_pos (B, C, 2) px; cand_kind (B, C); cand_adj (B, C, C) float 0/1 skeleton
    adjacency among the candidates; cand_width (B, C) local full width px (0 on padding), the
    skeleton mass a node stands for in the coverage loss.
    """

    x: torch.Tensor
    pos: torch.Tensor
    edge_index: torch.Tensor
    edge_type: torch.Tensor
    graph: torch.Tensor
    cand: torch.Tensor
    cand_mask: torch.Tensor
    cand_pos: torch.Tensor
    cand_kind: torch.Tensor
    cand_adj: torch.Tensor
    cand_width: torch.Tensor
    extra: dict = field(default_factory=dict)

    def to(self, device) -> "GraphBatch":
        kw = {k: getattr(self, k).to(device) for k in ("x", "pos", "edge_index", "edge_type", "graph", "cand", "cand_mask", "cand_pos", "cand_kind", "cand_adj", "cand_width")}
        return GraphBatch(**kw, extra={k: v.to(device) for k, v in self.extra.items()})


def collate(graphs: list[CharGraph]) -> GraphBatch:
    """Batch a list of graphs (candidates = the first ``n_skel`` nodes of each)."""
    xs, ps, eis, ets, gid = [], [], [], [], []
    off = 0
    C = max(g.n_skel for g in graphs)
    B = len(graphs)
    cand = np.zeros((B, C), np.int64)
    mask = np.zeros((B, C), bool)
    cpos = np.zeros((B, C, 2), np.float32)
    ckind = np.zeros((B, C), np.int64)
    cadj = np.zeros((B, C, C), np.float32)
    cw = np.zeros((B, C), np.float32)
    for b, g in enumerate(graphs):
        cadj[b, : g.n_skel, : g.n_skel] = skeleton_adjacency(g)
        cw[b, : g.n_skel] = g.width[: g.n_skel]
        xs.append(g.x)
        ps.append(g.pos)
        eis.append(g.edge_index + off)
        ets.append(g.edge_type)
        gid.append(np.full(g.n_nodes, b))
        cand[b, : g.n_skel] = off + np.arange(g.n_skel)
        mask[b, : g.n_skel] = True
        cpos[b, : g.n_skel] = g.pos[: g.n_skel]
        ckind[b, : g.n_skel] = g.kind[: g.n_skel]
        off += g.n_nodes
    t = torch.from_numpy
    return GraphBatch(t(np.concatenate(xs).astype(np.float32)), t(np.concatenate(ps).astype(np.float32)),
                      t(np.concatenate(eis, axis=1)), t(np.concatenate(ets)), t(np.concatenate(gid)),
                      t(cand), t(mask), t(cpos), t(ckind), t(cadj), t(cw))


def _mlp(i: int, h: int, o: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(i, h), nn.SiLU(), nn.Linear(h, o))


class MessageLayer(nn.Module):
    """One residual message-passing layer (mean aggregation).

    The message's first linear map is split by input (sender, receiver, offset, edge type) so it
    is applied per node and gathered, and its second linear map is applied after the mean (a
    linear map commutes with it): the same function as an edge MLP at a fraction of the cost.
    """

    def __init__(self, d: int) -> None:
        super().__init__()
        self.src = nn.Linear(d, d)
        self.dst = nn.Linear(d, d, bias=False)
        self.rel = nn.Linear(2, d, bias=False)
        self.etype = nn.Embedding(len(EDGE_TYPES), d)
        self.out = nn.Linear(d, d)
        self.upd = _mlp(2 * d, d, d)
        self.norm = nn.LayerNorm(d)

    def forward(self, h: torch.Tensor, pos: torch.Tensor, ei: torch.Tensor, et: torch.Tensor) -> torch.Tensor:
        src, dst = ei[0], ei[1]
        m = F.silu(self.src(h)[src] + self.dst(h)[dst] + self.rel((pos[src] - pos[dst]) / 32.0) + self.etype(et))
        agg = torch.zeros_like(h).index_add_(0, dst, m)
        cnt = torch.zeros(h.shape[0], 1, dtype=h.dtype, device=h.device).index_add_(0, dst, torch.ones_like(m[:, :1]))
        agg = self.out(agg / cnt.clamp(min=1.0))
        return self.norm(h + self.upd(torch.cat([h, agg], dim=1)))


class GHTRNet(nn.Module):
    """Graph encoder + pointer decoder; see the module docstring."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d
        self.embed = _mlp(len(FEATURES), d, d)
        self.layers = nn.ModuleList(MessageLayer(d) for _ in range(cfg.layers))
        self.init = nn.Linear(d, d)
        self.start = nn.Parameter(torch.zeros(d + 2))
        self.gru = nn.GRU(d + 2, d, batch_first=True)
        self.q = nn.Linear(d, d)
        self.k = nn.Linear(d, d)
        self.stop_key = nn.Parameter(torch.zeros(d))
        self.stop_bias = nn.Linear(d, 1)
        self.phi_coef = nn.Linear(d, N_PHI)
        self.width = _mlp(2 * d, d, 1)
        self.penup = _mlp(2 * d, d, 1)

    # -- encoder ---------------------------------------------------------------------------
    def encode(self, gb: GraphBatch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Node embeddings (M, d), candidate embeddings (B, C, d), initial state (1, B, d)."""
        h = self.embed(gb.x)
        for layer in self.layers:
            h = layer(h, gb.pos, gb.edge_index, gb.edge_type)
        B = gb.cand.shape[0]
        pooled = torch.zeros(B, h.shape[1], dtype=h.dtype, device=h.device).index_add_(0, gb.graph, h)
        n = torch.zeros(B, 1, dtype=h.dtype, device=h.device).index_add_(0, gb.graph, torch.ones_like(h[:, :1]))
        s0 = torch.tanh(self.init(pooled / n.clamp(min=1.0)))
        hc = h[gb.cand] * gb.cand_mask[..., None]
        return h, hc, s0[None]

    # -- decoder pieces ----------------------------------------------------------------------
    def phi(self, gb: GraphBatch, prev_pos: torch.Tensor, has_prev: torch.Tensor, prev_adj: torch.Tensor,
            visited: torch.Tensor) -> torch.Tensor:
        """phi (B, T, C, N_PHI) from previous positions (B, T, 2) px, has_prev (B, T), the previous
        node's adjacency row prev_adj (B, T, C) and the visited flags before each step (B, T, C)."""
        cp = gb.cand_pos[:, None]  # (B, 1, C, 2)
        dist = torch.linalg.norm(cp - prev_pos[:, :, None], dim=-1)  # (B, T, C)
        hp = has_prev[..., None].to(dist.dtype)
        kind = gb.cand_kind[:, None].expand_as(dist)
        free = torch.einsum("btc,bcj->btj", 1.0 - visited, gb.cand_adj)  # unvisited neighbours (A symmetric)
        W = 256.0
        return torch.stack([
            hp * torch.exp(-dist / 8.0), hp * torch.exp(-dist / 32.0), hp * dist / W,
            hp * prev_adj, free.clamp(max=3.0) / 3.0,
            cp[..., 0].expand_as(dist) / W, cp[..., 1].expand_as(dist) / W,
            (kind == _END).to(dist.dtype), (kind == _JUNCTION).to(dist.dtype),
        ], dim=-1)

    def logits(self, s: torch.Tensor, hc: torch.Tensor, phi: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Pointer logits (B, T, C + 1) (last = stop) from states s (B, T, d); ``mask`` (B, T, C)
        True where a candidate may be chosen (a real, unvisited skeleton node)."""
        d = s.shape[-1]
        q = self.q(s)
        node = torch.einsum("btd,bcd->btc", q, self.k(hc)) / math.sqrt(d)
        node = node + (phi * self.phi_coef(s)[:, :, None]).sum(-1)
        node = node.masked_fill(~mask, float("-inf"))
        stop = (q * self.stop_key).sum(-1, keepdim=True) / math.sqrt(d) + self.stop_bias(s)
        return torch.cat([node, stop], dim=-1)

    def heads(self, s: torch.Tensor, hsel: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(width px (B, T), pen-up logit (B, T)) from states and chosen-node embeddings."""
        z = torch.cat([s, hsel], dim=-1)
        return F.softplus(self.width(z)[..., 0]) * self.cfg.width_scale_px, self.penup(z)[..., 0]

    # -- teacher forcing ---------------------------------------------------------------------
    def forward(self, gb: GraphBatch, tgt: torch.Tensor, tgt_width: torch.Tensor, tgt_penup: torch.Tensor) -> dict[str, torch.Tensor]:
        """Teacher-forced outputs for targets ``tgt`` (B, T) candidate indices (-1 = padding)
        with widths (B, T) px and pen-up flags (B, T); a target may not repeat a node of its
        own prefix (it would be masked). Returns logits (B, T+1, C+1) (the last row's target is
        stop), width (B, T), penup logits (B, T), and unvisited (B, T+1): the fraction of the
        skeleton mass (:attr:`GraphBatch.cand_width`) not yet visited before each step."""
        _, hc, s0 = self.encode(gb)
        B, T = tgt.shape
        C = hc.shape[1]
        valid = tgt >= 0
        t_idx = tgt.clamp(min=0)
        hsel = torch.gather(hc, 1, t_idx[..., None].expand(B, T, hc.shape[2]))  # (B, T, d)
        step_in = torch.cat([hsel, tgt_penup[..., None], tgt_width[..., None] / self.cfg.width_scale_px], dim=-1)
        inp = torch.cat([self.start.expand(B, 1, -1), step_in], dim=1)  # (B, T+1, d+2)
        s, _ = self.gru(inp, s0)  # state at step t has seen choices < t
        prev_pos = torch.gather(gb.cand_pos, 1, t_idx[..., None].expand(B, T, 2))
        prev_pos = torch.cat([torch.zeros(B, 1, 2, device=prev_pos.device), prev_pos], dim=1)
        has_prev = torch.cat([torch.zeros(B, 1, dtype=torch.bool, device=tgt.device), valid], dim=1)
        oh = F.one_hot(t_idx, C).to(hc.dtype) * valid[..., None]
        visited = torch.cat([torch.zeros(B, 1, C, device=oh.device), oh.cumsum(1)], dim=1).clamp(max=1.0)  # before step t
        prev_adj = torch.gather(gb.cand_adj, 1, t_idx[..., None].expand(B, T, C))
        prev_adj = torch.cat([torch.zeros(B, 1, C, device=oh.device), prev_adj], dim=1)
        mask = gb.cand_mask[:, None] & (visited < 0.5)
        lg = self.logits(s, hc, self.phi(gb, prev_pos, has_prev, prev_adj, visited), mask)
        w, pu = self.heads(s[:, :T], hsel)
        mass = gb.cand_width.to(hc.dtype)
        unvisited = 1.0 - (visited * mass[:, None]).sum(-1) / mass.sum(-1, keepdim=True).clamp(min=1e-6)
        return {"logits": lg, "width": w, "penup": pu, "unvisited": unvisited}


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().double().numpy()


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def _silu(x: np.ndarray) -> np.ndarray:
    return x * _sigmoid(x)


def _mlp_np(m: nn.Sequential):
    """The two-layer MLP ``m`` as a numpy function of one vector."""
    w0, b0, w1, b1 = _np(m[0].weight), _np(m[0].bias), _np(m[2].weight), _np(m[2].bias)
    return lambda z: w1 @ _silu(w0 @ z + b0) + b1


@torch.no_grad()
def decode_greedy(net: GHTRNet, graph: CharGraph, device: str = "cpu") -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Greedy decoding of one graph: (nodes (T,), widths px (T,), pen-up flags (T,) bool,
    capped) where ``capped`` is True when the step cap ended it (not the stop choice, and not
    every skeleton node covered). Visited nodes are masked, so no node repeats and T <= n_skel;
    the cap is min(cfg.max_steps, steps_per_node x n_skel + 8).

    The encoder runs in torch once; the steps run in numpy (float64) on the same weights, the
    same equations as :meth:`GHTRNet.forward` (a few dozen small matrix-vector products a step,
    where torch's per-op overhead would dominate).
    """
    cfg = net.cfg
    gb = collate([graph]).to(device)
    _, hc_t, s0 = net.encode(gb)
    hc = _np(hc_t[0])  # (C, d)
    d = hc.shape[1]
    C = len(hc)
    K = hc @ _np(net.k.weight).T + _np(net.k.bias)
    Wq, bq = _np(net.q.weight), _np(net.q.bias)
    Wa, ba = _np(net.phi_coef.weight), _np(net.phi_coef.bias)
    stop_key, Wsb, bsb = _np(net.stop_key), _np(net.stop_bias.weight)[0], float(_np(net.stop_bias.bias)[0])
    Wih, Whh = _np(net.gru.weight_ih_l0), _np(net.gru.weight_hh_l0)
    bih, bhh = _np(net.gru.bias_ih_l0), _np(net.gru.bias_hh_l0)
    width_mlp, penup_mlp = _mlp_np(net.width), _mlp_np(net.penup)
    cpos = graph.pos[:C].astype(np.float64)
    static = np.column_stack([cpos / 256.0, graph.kind[:C] == _END, graph.kind[:C] == _JUNCTION]).astype(np.float64)
    h = _np(s0[0, 0])
    x = _np(net.start)
    A = skeleton_adjacency(graph).astype(np.float64)
    free = A.sum(1)  # unvisited skeleton neighbours of each node
    prev, visited = None, np.zeros(C, bool)
    cap = int(min(cfg.max_steps, cfg.steps_per_node * graph.n_skel + 8))
    nodes, widths, pens = [], [], []
    for t in range(cap):
        if visited.all():  # every skeleton node covered: only stop is left
            return np.asarray(nodes, np.int64), np.asarray(widths), np.asarray(pens, bool), False
        gi, gh = Wih @ x + bih, Whh @ h + bhh
        r = _sigmoid(gi[:d] + gh[:d])
        z = _sigmoid(gi[d : 2 * d] + gh[d : 2 * d])
        n = np.tanh(gi[2 * d :] + r * gh[2 * d :])
        h = (1.0 - z) * n + z * h
        q = Wq @ h + bq
        if prev is None:
            near = np.zeros((C, 4))
        else:
            dist = np.linalg.norm(cpos - cpos[prev], axis=1)
            near = np.column_stack([np.exp(-dist / 8.0), np.exp(-dist / 32.0), dist / 256.0, A[prev]])
        phi = np.column_stack([near, np.minimum(free, 3.0) / 3.0, static])
        lg = K @ q / math.sqrt(d) + phi @ (Wa @ h + ba)
        lg[visited] = -np.inf
        stop = float(q @ stop_key) / math.sqrt(d) + float(Wsb @ h) + bsb
        j = int(np.argmax(lg))
        if t > 0 and stop > lg[j]:
            return np.asarray(nodes, np.int64), np.asarray(widths), np.asarray(pens, bool), False
        zz = np.concatenate([h, hc[j]])
        wv = float(np.logaddexp(0.0, width_mlp(zz)[0])) * cfg.width_scale_px
        pv = bool(penup_mlp(zz)[0] > 0)
        nodes.append(j)
        widths.append(wv)
        pens.append(pv)
        x = np.concatenate([hc[j], [float(pv), wv / cfg.width_scale_px]])
        prev = j
        visited[j] = True
        free -= A[j]
    return np.asarray(nodes, np.int64), np.asarray(widths), np.asarray(pens, bool), True
