"""The four actors of method §4. Each maps s (B, D) → a ∈ [−a_max, a_max]^N and is built from a
:class:`StructuralPrior` and the environment's :class:`ObsLayout`, so it works for any N and any
observation that has the fields q, qd, p_ee and goal (the graph actors read them by name).

MLP      flat state → 256 → 256 → N
GNN      node features → node MLP → 2 gated message-passing layers → readout → head
Trans.   node features → d = 128 + sinusoidal PE → 2 Pre-LN encoder layers (no bias) → readout
GT       GNN stage → d = 128 + PE → 2 Pre-LN layers with B_h = α_h P + tanh(Δ_h) and node
         weights w → gated fusion with the GNN features → readout → head
"""

from __future__ import annotations

import math

import torch
from torch import nn

from agents.attention import attention
from agents.config import NetConfig
from structprior.layout import ObsLayout
from structprior.nn import NodeFeatureEncoder, StructuralAttentionBias
from structprior.prior import StructuralPrior
from structprior.universal import RAW_DIM, W_COLUMN, resolved_rate


def sinusoidal_encoding(n: int, d: int) -> torch.Tensor:
    pos = torch.arange(n, dtype=torch.float32)[:, None]
    freq = torch.exp(torch.arange(0, d, 2, dtype=torch.float32) * (-math.log(10000.0) / d))
    pe = torch.zeros(n, d)
    pe[:, 0::2] = torch.sin(pos * freq)
    pe[:, 1::2] = torch.cos(pos * freq)
    return pe


class BoundedActor(nn.Module):
    """a = a_max · tanh(u), u = ``preact(s)`` ∈ ℝ^N. TD3 reads u too: its regulariser acts on u,
    where a saturated output still has a gradient (method §5)."""

    a_max: float

    def preact(self, s: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return self.a_max * torch.tanh(self.preact(s))


class ReadoutHead(nn.Module):
    """[mean_i f_i ‖ max_i f_i] → 256 (ELU) → N pre-activations u (method §4; the actor squashes)."""

    def __init__(self, d: int, hidden: int, n: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(2 * d, hidden), nn.ELU(), nn.Linear(hidden, n))

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        pooled = torch.cat([f.mean(dim=1), f.amax(dim=1)], dim=-1)
        return self.mlp(pooled)


class GatedGraphLayer(nn.Module):
    """m = W_m (A h); z = σ(W_z [h ‖ m]); h ← LN(z ⊙ h + (1 − z) ⊙ m)."""

    def __init__(self, d: int):
        super().__init__()
        self.w_m = nn.Linear(d, d)
        self.w_z = nn.Linear(2 * d, d)
        self.norm = nn.LayerNorm(d)

    def forward(self, h: torch.Tensor, A: torch.Tensor) -> torch.Tensor:
        m = self.w_m(A @ h)
        z = torch.sigmoid(self.w_z(torch.cat([h, m], dim=-1)))
        return self.norm(z * h + (1 - z) * m)


class GraphEncoder(nn.Module):
    """Node features → node MLP (2 layers, LeakyReLU) → gated layers over the row-normalised A."""

    def __init__(self, prior: StructuralPrior, in_dim: int, d: int, layers: int):
        super().__init__()
        self.register_buffer("A", torch.tensor(prior.A.copy(), dtype=torch.float32))
        self.node_mlp = nn.Sequential(nn.Linear(in_dim, d), nn.LeakyReLU(), nn.Linear(d, d), nn.LeakyReLU())
        self.layers = nn.ModuleList(GatedGraphLayer(d) for _ in range(layers))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.node_mlp(x)
        for layer in self.layers:
            h = layer(h, self.A)
        return h


class EncoderLayer(nn.Module):
    """Pre-LN encoder layer: x + w ⊙ O(Attn(LN x; bias)), then x + FFN(LN x).

    Attention is softmax(Q_h K_hᵀ/√d_h + B_h) V_h for all heads at once (:func:`agents.attention.attention`:
    written out for short sequences on CPU, ``scaled_dot_product_attention`` on CUDA). ``node_weight``
    (w_i) scales node i's attention output after the output projection, before the residual.
    """

    def __init__(self, d: int, heads: int, ff: int):
        super().__init__()
        self.heads, self.d_head = heads, d // heads
        self.norm1, self.norm2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.qkv = nn.Linear(d, 3 * d)
        self.out = nn.Linear(d, d)
        self.ff = nn.Sequential(nn.Linear(d, ff), nn.LeakyReLU(), nn.Linear(ff, d))

    def split_heads(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        b, n, d = x.shape
        q, k, v = (z.view(b, n, self.heads, self.d_head).transpose(1, 2) for z in self.qkv(self.norm1(x)).split(d, -1))
        return q, k, v  # each (B, H, N, d_h)

    def forward(
        self, x: torch.Tensor, bias: torch.Tensor | None = None, node_weight: torch.Tensor | None = None
    ) -> torch.Tensor:
        att = self.out(attention(self.qkv(self.norm1(x)), self.heads, None if bias is None else bias.to(x.dtype)))
        if node_weight is not None:  # (N,) for one arm or (B, N) per sample
            att = att * node_weight[..., None]
        x = x + att
        return x + self.ff(self.norm2(x))

    def attention_map(self, x: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
        """softmax(QKᵀ/√d_h + B) (B, H, N, N), for inspection."""
        q, k, _ = self.split_heads(x)
        logits = q @ k.transpose(-1, -2) / math.sqrt(self.d_head)
        return torch.softmax(logits if bias is None else logits + bias, dim=-1)


class FusedGraphTransformer(BoundedActor):
    """What GT and the robot-agnostic GT share: the gated fusion of the graph stage's features h
    (through ``local``) with the Transformer's output x (through ``norm``),
    β_i = σ(W_c [g_i ‖ t_i] + b_c), f_i = LN(β_i g_i + (1 − β_i) t_i) (method §4)."""

    def init_fusion(self, d_graph: int, d: int) -> None:
        self.norm = nn.LayerNorm(d)
        self.local = nn.Linear(d_graph, d)  # g_i = Linear(h_i)
        self.gate = nn.Linear(2 * d, d)
        self.fuse_norm = nn.LayerNorm(d)

    def fuse(self, h: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        t, g = self.norm(x), self.local(h)
        beta = torch.sigmoid(self.gate(torch.cat([g, t], dim=-1)))
        return self.fuse_norm(beta * g + (1 - beta) * t)


class MLPActor(BoundedActor):
    kind = "mlp"

    def __init__(self, prior: StructuralPrior, net: NetConfig, a_max: float, layout: ObsLayout):
        super().__init__()
        n, h = prior.n, net.mlp_hidden
        self.body = nn.Sequential(nn.Linear(layout.dim, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, n))
        self.a_max = a_max

    def preact(self, s: torch.Tensor) -> torch.Tensor:
        return self.body(s)


class GNNActor(BoundedActor):
    kind = "gnn"

    def __init__(self, prior: StructuralPrior, net: NetConfig, a_max: float, layout: ObsLayout):
        super().__init__()
        self.features = NodeFeatureEncoder(prior, layout)
        self.graph = GraphEncoder(prior, self.features.out_dim, net.gnn_hidden, net.gnn_layers)
        self.head = ReadoutHead(net.gnn_hidden, net.head_hidden, prior.n)
        self.a_max = a_max

    def preact(self, s: torch.Tensor) -> torch.Tensor:
        return self.head(self.graph(self.features(s)))


class TransformerActor(BoundedActor):
    """Unbiased Pre-LN Transformer over joint tokens."""

    kind = "transformer"

    def __init__(self, prior: StructuralPrior, net: NetConfig, a_max: float, layout: ObsLayout):
        super().__init__()
        self.features = NodeFeatureEncoder(prior, layout)
        self.embed = nn.Linear(self.features.out_dim, net.d_model)
        self.register_buffer("pe", sinusoidal_encoding(prior.n, net.d_model))
        self.layers = nn.ModuleList(EncoderLayer(net.d_model, net.heads, net.ff_dim) for _ in range(net.layers))
        self.norm = nn.LayerNorm(net.d_model)
        self.head = ReadoutHead(net.d_model, net.head_hidden, prior.n)
        self.a_max = a_max

    def preact(self, s: torch.Tensor) -> torch.Tensor:
        x = self.embed(self.features(s)) + self.pe
        for layer in self.layers:
            x = layer(x)
        return self.head(self.norm(x))


class GTActor(FusedGraphTransformer):
    """GT-TD3's actor (method §4): GNN stage, structurally biased Transformer, gated fusion."""

    kind = "gt"

    def __init__(self, prior: StructuralPrior, net: NetConfig, a_max: float, layout: ObsLayout):
        super().__init__()
        d = net.d_model
        self.features = NodeFeatureEncoder(prior, layout)
        self.graph = GraphEncoder(prior, self.features.out_dim, net.gnn_hidden, net.gnn_layers)
        self.w_in = nn.Linear(net.gnn_hidden, d)  # Z = H W_in + b
        self.register_buffer("pe", sinusoidal_encoding(prior.n, d))
        self.register_buffer("w", torch.tensor(prior.w.copy(), dtype=torch.float32))
        self.biases = nn.ModuleList(StructuralAttentionBias(prior, net.heads) for _ in range(net.layers))
        self.layers = nn.ModuleList(EncoderLayer(d, net.heads, net.ff_dim) for _ in range(net.layers))
        self.init_fusion(net.gnn_hidden, d)
        self.head = ReadoutHead(d, net.head_hidden, prior.n)
        self.a_max = a_max

    def encode(self, s: torch.Tensor, return_attention: bool = False):
        h = self.graph(self.features(s))
        x = self.w_in(h) + self.pe
        maps = []
        for bias, layer in zip(self.biases, self.layers):
            b = bias()
            if return_attention:
                maps.append(layer.attention_map(x, b))
            x = layer(x, b, self.w)
        f = self.fuse(h, x)
        return (f, maps) if return_attention else f

    def preact(self, s: torch.Tensor) -> torch.Tensor:
        return self.head(self.encode(s))

    def structural_biases(self) -> torch.Tensor:
        """(layers, H, N, N): the current B_h of every layer."""
        return torch.stack([b() for b in self.biases])


class UniversalGTActor(FusedGraphTransformer):
    """The robot-agnostic GT (method §11): one network for any arm of up to M joints.

    It reads the padded observation of ``structprior.universal`` (node features with per-joint
    descriptors, mask, P, A, per sample), so a batch may mix arms of different N. Same stages as
    :class:`GTActor` with three changes: the graph layers use each sample's A; the attention bias
    is B_h = α_h P + β_h A per sample (a per-pair learned Δ_h would bind the network to one
    arm), with padded keys masked out; and a shared per-joint head maps [f_i ‖ mean_j f_j] to
    u_i, so the output has one entry per joint of whichever arm. No positional encoding: a
    joint's chain position is one of its descriptors. Outputs ã = tanh(u) ∈ [−1, 1]^M (a_max 1;
    the robot scales, ``RobotTable.decode``); padded entries are 0.
    """

    kind = "ugt"

    def __init__(self, prior: StructuralPrior | None, net: NetConfig, a_max: float, layout: ObsLayout):
        super().__init__()
        layout.require("nodes", "mask", "P", "A")
        m = layout.slice("mask").stop - layout.slice("mask").start
        self.layout, self.m, self.heads = layout, m, net.heads
        self.node_dim = (layout.slice("nodes").stop - layout.slice("nodes").start) // m
        d, dg = net.d_model, net.gnn_hidden
        self.node_mlp = nn.Sequential(nn.Linear(self.node_dim, dg), nn.LeakyReLU(), nn.Linear(dg, dg), nn.LeakyReLU())
        self.graph_layers = nn.ModuleList(GatedGraphLayer(dg) for _ in range(net.gnn_layers))
        self.w_in = nn.Linear(dg, d)
        self.alpha = nn.Parameter(torch.ones(net.layers, net.heads))  # α_h: scale of P, init 1 as GT's
        self.beta = nn.Parameter(torch.zeros(net.layers, net.heads))  # β_h: scale of A
        self.layers = nn.ModuleList(EncoderLayer(d, net.heads, net.ff_dim) for _ in range(net.layers))
        self.init_fusion(dg, d)
        self.head = nn.Sequential(nn.Linear(2 * d, net.head_hidden), nn.ELU(), nn.Linear(net.head_hidden, 1))
        self.a_max = 1.0

    def unpack(self, s: torch.Tensor):
        b, m, get = s.shape[0], self.m, self.layout.get
        x = get(s, "nodes").reshape(b, m, self.node_dim)
        return x, get(s, "mask"), get(s, "P").reshape(b, m, m), get(s, "A").reshape(b, m, m)

    def attention_biases(self, P: torch.Tensor, A: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """(layers, B, H, M, M): α_h P + β_h A, and −10⁴ on padded keys."""
        key_mask = (mask[:, None, None, :] - 1.0) * 1e4
        return (self.alpha[:, None, :, None, None] * P[None, :, None] + self.beta[:, None, :, None, None] * A[None, :, None]
                + key_mask[None])  # fmt: skip

    def encode(self, s: torch.Tensor, return_attention: bool = False):
        x, mask, P, A = self.unpack(s)
        h = self.node_mlp(x)
        for layer in self.graph_layers:
            h = layer(h, A)
        z = self.w_in(h)
        w = x[..., W_COLUMN] * mask  # the node weight w_i (a descriptor) scales attention outputs
        maps = []
        for bias, layer in zip(self.attention_biases(P, A, mask), self.layers):
            if return_attention:
                maps.append(layer.attention_map(z, bias))
            z = layer(z, bias, w)
        f = self.fuse(h, z)
        return (f, maps) if return_attention else f

    @staticmethod
    def context(f: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """mean_j f_j over the real joints (B, d)."""
        return (f * mask[..., None]).sum(1) / mask.sum(1, keepdim=True).clamp_min(1.0)

    def joint_head(self, f: torch.Tensor, ctx: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """u_i of the shared per-joint head on [f_i ‖ ctx]; padding 0."""
        return self.head(torch.cat([f, ctx[:, None].expand_as(f)], dim=-1)).squeeze(-1) * mask

    def preact(self, s: torch.Tensor) -> torch.Tensor:
        f, mask = self.encode(s), self.layout.get(s, "mask")
        return self.joint_head(f, self.context(f, mask), mask)  # padding: u = 0, a = 0


class TaskSpaceUGTActor(UniversalGTActor):
    """The robot-agnostic GT commanding the hand: issue 29's task-space action parameterisation.

    Same encoder as ``ugt``; two heads read its features f. The hand head maps [mean_j f_j ‖
    (g − p_ee) / reach ‖ ref_err / (5 cm · reach)] to a hand velocity v = reach V_HAND tanh(c) + k ref_err
    (m/s; k = 100 κ a learned feedback gain in 1/s, from net.hand_gain) — in units of the arm's reach, so an arm
    at another scale gets the same command scaled, as DLS's would be — and the per-joint head gives a
    null-space motion q̇₀ = a_max tanh(u_i) (last layer init 0; net.null_space false: none). Each arm's Jacobian —
    the observation's j_i times its reach — maps them to joints, q̇ = J⁺_λ v + (I − J⁺_λ J) q̇₀
    (:func:`~structprior.universal.resolved_rate`), and ã = q̇ / a_max is scaled down as a whole when
    a joint would pass a_max, so the hand keeps its direction. What the network learns — where the
    hand goes next — is the same for every arm; how an arm's joints get it there is its Jacobian's.
    Outputs ã ∈ [−1, 1]^M like ``ugt`` (padding 0), so envs, trainers and exports are unchanged.
    """

    kind = "ugt-task"
    V_HAND = 0.25  # reach/s: the hand head's range (the task's reference moves at ≤ ~0.1 reach/s)
    # 1/s per unit κ: Adam moves κ by ~its learning rate (5e-4) per update, a 400k-step run has ~420
    # updates; at 10 the gain stayed at 0.15/s after 100k steps, at 100 DLS's 8/s is ~160 updates away
    GAIN_SCALE = 100.0

    def __init__(self, prior: StructuralPrior | None, net: NetConfig, a_max: float, layout: ObsLayout):
        super().__init__(prior, net, a_max, layout)
        layout.require("hand")
        self.hand_head = nn.Sequential(nn.Linear(net.d_model + 6, net.head_hidden), nn.ELU(), nn.Linear(net.head_hidden, 3))
        self.kappa, self.null_space = nn.Parameter(torch.tensor(net.hand_gain / self.GAIN_SCALE)), net.null_space
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        f = self.encode(s)
        x, mask, _, _ = self.unpack(s)
        hand = self.layout.get(s, "hand")
        to_goal, ref_err, reach, a_max = hand[:, :3], hand[:, 3:6], hand[:, 6:7], hand[:, 7:8]
        ctx = self.context(f, mask)
        c = self.hand_head(torch.cat([ctx, to_goal / reach, ref_err / (0.05 * reach)], dim=-1))
        v = reach * self.V_HAND * torch.tanh(c) + self.GAIN_SCALE * self.kappa * ref_err
        u = self.joint_head(f, ctx, mask)
        J = (x[..., RAW_DIM : RAW_DIM + 3] * reach[..., None] * mask[..., None]).transpose(1, 2)  # (B, 3, M) m/rad
        a = resolved_rate(J, v, a_max * torch.tanh(u) if self.null_space else torch.zeros_like(u)) / a_max
        return a / a.abs().amax(-1, keepdim=True).clamp_min(1.0)

    def preact(self, s: torch.Tensor) -> torch.Tensor:
        """u with tanh(u) = ã, for TD3's regulariser (method §5)."""
        return torch.atanh(self.forward(s).clamp(-1 + 1e-6, 1 - 1e-6))


ACTORS = {cls.kind: cls for cls in (MLPActor, GNNActor, TransformerActor, GTActor)}  # the paper's four
AGNOSTIC_ACTORS = {c.kind: c for c in (UniversalGTActor, TaskSpaceUGTActor)}  # robot-agnostic (method §11)


def make_actor(kind: str, prior: StructuralPrior, net: NetConfig, a_max: float, layout: ObsLayout) -> nn.Module:
    known = ACTORS | AGNOSTIC_ACTORS
    if kind not in known:
        raise ValueError(f"unknown actor '{kind}'; known: {', '.join(known)}")
    return known[kind](prior, net, a_max, layout)


class TwinCritic(nn.Module):
    """Two independent Q-networks on [s ‖ a] (256, 256, ReLU) (method §5).

    The two MLPs' weights are stacked on a leading axis of size 2 and evaluated with one batched
    matmul per layer: the same two networks as two ``nn.Sequential``s, half the kernel calls.
    ``q1`` evaluates only the first network (the actor's objective).
    """

    def __init__(self, state_dim: int, action_dim: int, hidden: int = 256):
        super().__init__()
        dims = [state_dim + action_dim, hidden, hidden, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(dims[:-1], dims[1:]):
            w, b = torch.empty(2, fan_in, fan_out), torch.empty(2, 1, fan_out)
            for k in range(2):  # nn.Linear's default initialisation, per network
                lin = nn.Linear(fan_in, fan_out)
                w[k], b[k, 0] = lin.weight.detach().T, lin.bias.detach()
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    def _mlp(self, x: torch.Tensor, nets: slice) -> torch.Tensor:
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b[nets], x, w[nets])
            if i < last:
                x = torch.relu(x)
        return x.squeeze(-1)

    def forward(self, s: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sa = torch.cat([s, a], dim=-1)
        q = self._mlp(sa.expand(2, *sa.shape), slice(0, 2))
        return q[0], q[1]

    def q1(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        sa = torch.cat([s, a], dim=-1)
        return self._mlp(sa[None], slice(0, 1))[0]
