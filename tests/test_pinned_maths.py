"""Every formula of docs/method.md §2–§4, §6 and §7, pinned by a number computed by hand on a tiny case.

Each expected value below is written from the method document's formula with explicit arithmetic
(numpy on literal inputs at most), never with the code's own helpers. The settings are chosen so
that each term matters: weights that all differ (swapping two changes the value), clips and
thresholds both active and inactive, boundaries hit exactly (values that are exact in binary, so a
``<`` for ``<=`` shows), time indices whose off-by-one changes the answer.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from agents import NetConfig, make_actor
from agents.actors import EncoderLayer, GatedGraphLayer, GraphEncoder, ReadoutHead, sinusoidal_encoding
from agents.attention import ShortSequenceAttention, attention
from envs.evaluation import summarize
from envs.kinematic_env import KinematicTrackingVectorEnv
from envs.metrics import EpisodeRecorder, distance_to_segment, episode_metrics, stability_metrics
from envs.task import (
    Snapshot,
    TaskConfig,
    episode_end,
    make_task,
    observation_layout,
    observe,
    reference_point,
    reward,
    sample_targets,
    target_ok,
)
from structprior import StructPriorError, build_prior
from structprior.chain import Chain, Joint
from structprior.layout import ObsField, ObsLayout
from structprior.nn import NodeFeatureEncoder
from structprior.prior import adjacency, node_weights, path_distance, symmetry

# --- a tiny hand-made 4-joint chain (method §1 quantities given directly) ------------------------
R_DEG = [90.0, 30.0, 100.0, 40.0]  # half ranges r_i
ORIGINS = [[0, 0, 0.1], [0, 0, 0.3], [0.3, 0, 0.3], [0.3, 0, 0.6], [0.3, 0.4, 0.6]]  # o_1..o_4, o_ee
L_M = [0.2, 0.3, 0.3, 0.4]  # l_k = ||o_{k+1} − o_k||; l_4 = 0.4 must never enter D
REACH = 0.1 + 0.2 + 0.3 + 0.3 + 0.4  # ||o_1|| + Σ l_k
# D_ij = |c_i − c_j| / (l_1 + l_2 + l_3), c = [0, 0.2, 0.5, 0.8]
D_HAND = np.array([[0, 0.2, 0.5, 0.8], [0.2, 0, 0.3, 0.6], [0.5, 0.3, 0, 0.3], [0.8, 0.6, 0.3, 0]]) / 0.8
# C_ij = r_i r_j / 100² off the diagonal
C_HAND = np.array(
    [
        [0, 90 * 30, 90 * 100, 90 * 40],
        [30 * 90, 0, 30 * 100, 30 * 40],
        [100 * 90, 100 * 30, 0, 100 * 40],
        [40 * 90, 40 * 30, 40 * 100, 0],
    ]
) / (100.0 * 100.0)
# distinct r: 30, 40, 90, 100; gaps 10, 50, 10 → cut between 40 and 90: large {1, 3}, small {2, 4}
S_HAND = np.array([[0, 0, 0.1, 0], [0, 0, 0, 0.1], [0.1, 0, 0, 0], [0, 0.1, 0, 0]])
P_HAND = np.array(
    [
        [0.0, 0.27 - 0.25, 0.9 - 0.625 + 0.1, 0.36 - 1.0],
        [0.27 - 0.25, 0.0, 0.3 - 0.375, 0.12 - 0.75 + 0.1],
        [0.9 - 0.625 + 0.1, 0.3 - 0.375, 0.0, 0.4 - 0.375],
        [0.36 - 1.0, 0.12 - 0.75 + 0.1, 0.4 - 0.375, 0.0],
    ]
)
W_HAND = np.array([0.6 + 0.6 * 60 / 70, 0.6, 1.2, 0.6 + 0.6 * 10 / 70])  # w_i = 0.6 + 0.6 (r_i − 30)/(100 − 30)


def hand_chain(r_deg=R_DEG, origins=ORIGINS) -> Chain:
    joints = tuple(
        Joint(f"j{i}", "revolute", f"l{i}", f"l{i + 1}", -math.radians(r), math.radians(r), 1.0, 10.0)
        for i, r in enumerate(r_deg)
    )
    return Chain(joints, "l0", f"l{len(r_deg)}", np.array(origins, dtype=float))


@pytest.fixture(scope="module")
def tiny_prior():
    return build_prior(hand_chain())


def _set_params(module: torch.nn.Module, seed: int, scale: float = 1.0) -> None:
    """Every parameter (LayerNorm affines included) drawn from N(0, scale²), so no default hides a term."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=gen, dtype=p.dtype) * scale)


def _ln(x, gamma, beta):
    """LayerNorm by hand: population variance, ε = 1e-5 (torch's default)."""
    mu = x.mean(-1, keepdims=True)
    var = ((x - mu) ** 2).mean(-1, keepdims=True)
    return (x - mu) / np.sqrt(var + 1e-5) * gamma + beta


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().double().numpy()


def _softmax(s):
    e = np.exp(s - s.max(-1, keepdims=True))
    return e / e.sum(-1, keepdims=True)


def _leaky(x):
    return np.where(x > 0, x, 0.01 * x)


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


# --- §2 structural prior -------------------------------------------------------------------------
def test_adjacency_rows_by_hand():
    """§2 A_ij = Â_ij / Σ_k Â_ik with Â the chain and its self-loops: interior rows 1/3, end rows 1/2."""
    t = 1 / 3
    want = [[0.5, 0.5, 0, 0, 0], [t, t, t, 0, 0], [0, t, t, t, 0], [0, 0, t, t, t], [0, 0, 0, 0.5, 0.5]]
    assert np.allclose(adjacency(5), want, atol=1e-15, rtol=0)
    assert np.allclose(adjacency(2), [[0.5, 0.5], [0.5, 0.5]], atol=1e-15, rtol=0)


def test_tiny_chain_prior_every_matrix_by_hand(tiny_prior):
    """§2 D (prefix sums over l_1..l_{N−1}), C (r_i r_j / r_max², C_ii = 0), S (widest gap), P = C − D + S,
    w, and the `urdf` preset's defaults v_max = 1.5 and ρ_max = chain_reach = ||o_1|| + Σ l_k."""
    p = tiny_prior
    assert np.allclose(p.l, L_M, atol=1e-12, rtol=0) and np.allclose(p.r, R_DEG, atol=1e-9, rtol=0)
    assert np.allclose(p.D, D_HAND, atol=1e-12, rtol=0)
    assert np.allclose(p.C, C_HAND, atol=1e-12, rtol=0)
    assert np.array_equal(p.S, S_HAND)
    assert np.allclose(p.P, P_HAND, atol=1e-12, rtol=0)
    assert np.allclose(p.w, W_HAND, atol=1e-12, rtol=0)
    assert np.allclose(p.A, adjacency(4)) and p.A.shape == (4, 4)
    assert p.velocity_bound == 1.5 and p.workspace_scale == pytest.approx(REACH, abs=1e-12)
    assert p.cumulative_angle_scale == 3.0
    given = build_prior(hand_chain(), velocity_bound=2.5, workspace_scale=0.7)
    assert given.velocity_bound == 2.5 and given.workspace_scale == 0.7


def test_path_distance_never_reads_the_last_link_and_refuses_a_point_chain():
    """§2 D_ij = Σ_{k=min}^{max−1} l_k / Σ_{k=1}^{N−1} l_k: l_N never enters; all-zero lengths are an error."""
    assert np.allclose(path_distance(np.array([0.2, 0.3, 0.3, 100.0])), D_HAND, atol=1e-12, rtol=0)
    assert np.allclose(path_distance(np.array([1.0, 3.0, 0.0])), [[0, 0.25, 1], [0.25, 0, 0.75], [1, 0.75, 0]])
    with pytest.raises(StructPriorError, match="zero length"):
        path_distance(np.zeros(3))


def test_symmetry_gap_rule_at_its_boundary():
    """§2 categories: the widest gap counts when it is ≥ 10° (a gap of exactly 10° splits, 9.999° does not);
    the cut is at the widest gap, not the first one ≥ 10°; S_ij = 0.1 for i ≠ j in the same category."""
    same_13 = np.array([[0, 0, 0.1], [0, 0, 0], [0.1, 0, 0]])
    assert np.array_equal(symmetry(np.array([20.0, 30.0, 20.0])), same_13)  # gap 10 exactly: split
    assert np.array_equal(symmetry(np.array([20.0, 29.999, 20.0])), np.zeros((3, 3)))
    assert np.array_equal(symmetry(np.array([50.0, 50.0, 50.0])), np.zeros((3, 3)))
    # gaps 15, 35, 10: the cut is the 35° one, so {10, 25} vs {60, 70}
    want = np.array([[0, 0.1, 0, 0], [0.1, 0, 0, 0], [0, 0, 0, 0.1], [0, 0, 0.1, 0]])
    assert np.array_equal(symmetry(np.array([10.0, 25.0, 60.0, 70.0])), want)


def test_node_weights_at_the_equal_range_boundary():
    """§2 w_i = 0.6 + 0.6 (r_i − r_min)/(r_max − r_min), and w = 1 when r_max − r_min ≤ 1e-9 (≤, not <)."""
    assert np.array_equal(node_weights(np.array([1e-9, 2e-9])), [1.0, 1.0])  # span exactly 1e-9
    assert np.allclose(node_weights(np.array([1e-9, 3e-9, 2e-9])), [0.6, 1.2, 0.9], atol=1e-9, rtol=0)
    assert np.allclose(node_weights(np.array([10.0, 40.0, 20.0])), [0.6, 1.2, 0.6 + 0.6 * 10 / 30])


def test_paper_preset_uses_the_printed_values_and_its_defaults():
    """§2 presets: `paper` takes the printed l, r (7 joints only), v_max 1.5 and ρ_max 1.2 unless given."""
    chain7 = hand_chain([50.0] * 7, [[0, 0, 0.1 * (k + 1)] for k in range(8)])
    p = build_prior(chain7, "paper")
    assert p.velocity_bound == 1.5 and p.workspace_scale == 1.2
    assert np.allclose(p.l, [0.1329, 0.0878, 0.1514, 0.0906, 0.1223, 0.1411, 0.0804])
    assert np.array_equal(p.r, [170, 120, 170, 120, 170, 120, 175])
    assert p.w[6] == pytest.approx(1.2) and p.w[1] == pytest.approx(0.6)
    assert p.D[1, 3] == pytest.approx((0.0878 + 0.1514) / (0.1329 + 0.0878 + 0.1514 + 0.0906 + 0.1223 + 0.1411))
    q = build_prior(chain7, "paper", velocity_bound=2.0, workspace_scale=0.9)
    assert q.velocity_bound == 2.0 and q.workspace_scale == 0.9
    u = build_prior(chain7)  # urdf preset: all ranges equal → S = 0, w = 1; reach = 0.8
    assert np.array_equal(u.S, np.zeros((7, 7))) and np.array_equal(u.w, np.ones(7))
    assert u.workspace_scale == pytest.approx(0.8, abs=1e-12)
    with pytest.raises(StructPriorError, match="7-joint"):
        build_prior(hand_chain(), "paper")


# --- §3 node features ----------------------------------------------------------------------------
def _tracking_state(layout: ObsLayout, values: dict) -> torch.Tensor:
    s = torch.full((1, layout.dim), 99.0)  # any field not written (the junk) holds garbage
    for name, v in values.items():
        s[0, layout.slice(name)] = torch.tensor(v, dtype=torch.float32)
    return s


def test_node_features_by_hand_with_non_default_scales_and_shuffled_fields(tiny_prior):
    """§3 x̃_i = [q_i, q̇_i/v_max, Σ_{k≤i} q_k/(N·3.0 from the prior), ρ/ρ_max, ĝ_x, ĝ_y] (+ a_prev,i/v_max,
    ε_ref/5, φ with the tracking fields) ‖ e_i, read by field name: the field order and extra fields do not matter."""
    prior = replace(tiny_prior, velocity_bound=2.0, workspace_scale=0.8, cumulative_angle_scale=2.5)
    q, qd = [0.1, -0.3, 0.7, 0.2], [1.0, -0.5, 0.3, 2.0]
    p_ee, goal = [0.25, 0.5, 0.125], [0.45, 0.1, 0.525]  # v = (0.2, −0.4, 0.4), ρ = 0.6
    a_prev, ref_err, phase = [0.4, -1.2, 0.0, 1.0], [2.5, -10.0, 0.75], [0.3]
    cum = np.array([0.1, -0.2, 0.5, 0.7]) / (4 * 2.5)
    rho, gx, gy = 0.6 / 0.8, 0.2 / 0.6, -0.4 / 0.6
    # the paper layout, and the same fields shuffled with a junk field: identical features
    paper = observation_layout(TaskConfig(), 4)
    shuffled = ObsLayout(
        tuple(ObsField(n, k, "", "") for n, k in (("goal", 3), ("junk", 2), ("qd", 4), ("p_ee", 3), ("q", 4)))
    )
    base = {"q": q, "qd": qd, "p_ee": p_ee, "goal": goal}
    want = np.stack([q, np.array(qd) / 2.0, cum, [rho] * 4, [gx] * 4, [gy] * 4], axis=1)
    for layout in (paper, shuffled):
        enc = NodeFeatureEncoder(prior, layout)
        x = enc(_tracking_state(layout, base))[0]
        assert x.shape == (4, 7)
        assert np.allclose(_np(x[:, :6]), want, atol=1e-6, rtol=0)
        assert torch.equal(x[:, 6], enc.identity[:, 0])
    # tracking extras: the first three columns stay in place; the doc and the code order the rest
    # differently (see the report), so the rest is compared as a set of values per node
    track = observation_layout(make_task("tracking"), 4)
    enc = NodeFeatureEncoder(prior, track)
    extras = {"a_prev": a_prev, "ref_err": ref_err, "phase": phase}
    x = _np(enc(_tracking_state(track, base | extras))[0])
    assert x.shape == (4, 12)
    assert np.allclose(x[:, :3], want[:, :3], atol=1e-6, rtol=0)
    for i in range(4):
        rest = [rho, gx, gy, a_prev[i] / 2.0, 2.5 / 5, -10.0 / 5, 0.75 / 5, 0.3]
        assert np.allclose(np.sort(x[i, 3:11]), np.sort(rest), atol=1e-6, rtol=0)
    assert np.allclose(x[:, 11], _np(enc.identity[:, 0]))


def test_goal_direction_clamp_is_active_below_epsilon_only(tiny_prior):
    """§3 ĝ = v / max(ρ, 1e-6): at v = 0 it is 0 (no NaN); below ε it is v/ε; above ε the unit vector."""
    enc = NodeFeatureEncoder(tiny_prior, observation_layout(TaskConfig(), 4))

    def g_hat(v):
        s = torch.zeros(1, 14, dtype=torch.float64)
        s[0, 11:14] = torch.tensor(v, dtype=torch.float64)  # goal = v, p_ee = 0
        return _np(enc.double().raw(s)[0, 0, 3:6])

    assert np.array_equal(g_hat([0.0, 0.0, 0.0]), [0.0, 0.0, 0.0])
    rho_scale = 1 / REACH
    assert np.allclose(g_hat([3e-7, -4e-7, 0.0]), [5e-7 * rho_scale, 0.3, -0.4], atol=1e-9, rtol=0)
    assert np.allclose(g_hat([3e-6, -4e-6, 0.0]), [5e-6 * rho_scale, 0.6, -0.8], atol=1e-9, rtol=0)
    assert np.allclose(g_hat([0.0, 0.3, 0.4]), [0.5 * rho_scale, 0.0, 0.6], atol=1e-12, rtol=0)


# --- §4 attention and actors ---------------------------------------------------------------------
B_LITERAL = np.array(
    [
        [[0.0, 2.0, -1.0], [0.5, 0.0, 3.0], [-2.0, 1.0, 0.0]],
        [[1.0, -3.0, 0.0], [0.0, 0.25, -1.5], [2.5, 0.0, -0.5]],
    ]
)


def _attention_by_hand(qkv, bias, heads):
    """softmax(Q_h K_hᵀ/√d_h + B_h) V_h per head, packed [q ‖ k ‖ v] with head h at columns h·d_h…"""
    b, n, three_d = qkv.shape
    d = three_d // 3
    dh = d // heads
    out, probs = np.zeros((b, n, d)), np.zeros((b, heads, n, n))
    for bi in range(b):
        for h in range(heads):
            cols = slice(h * dh, (h + 1) * dh)
            q, k, v = qkv[bi, :, :d][:, cols], qkv[bi, :, d : 2 * d][:, cols], qkv[bi, :, 2 * d :][:, cols]
            p = _softmax(q @ k.T / math.sqrt(dh) + bias[h])
            probs[bi, h] = p
            out[bi, :, cols] = p @ v
    return out, probs


def test_fused_attention_and_its_backward_by_hand():
    """§4 Attn_h = softmax(Q_h K_hᵀ/√d_h + B_h) V_h (B added, per head, query row × key column), and the
    written-out backward dV = Pᵀ dO, dS = P ⊙ (dP − rowsum(dP ⊙ P)), dQ = dS K/√d_h, dK = dSᵀ Q/√d_h,
    dB = dS summed over the batch B was broadcast along."""
    rng = np.random.default_rng(0)
    b, n, heads, dh = 2, 3, 2, 4
    qkv_np = rng.normal(size=(b, n, 3 * heads * dh)) * 1.5
    g_np = rng.normal(size=(b, n, heads * dh))
    want, probs = _attention_by_hand(qkv_np, B_LITERAL, heads)
    qkv = torch.tensor(qkv_np, requires_grad=True)
    bias = torch.tensor(B_LITERAL, requires_grad=True)
    out = ShortSequenceAttention.apply(qkv, bias, heads)
    assert np.allclose(_np(out), want, atol=1e-12, rtol=0)
    assert np.allclose(_np(attention(qkv, heads, bias)), want, atol=1e-12, rtol=0)
    no_bias, _ = _attention_by_hand(qkv_np, np.zeros_like(B_LITERAL), heads)
    assert np.allclose(_np(attention(qkv, heads, None)), no_bias, atol=1e-12, rtol=0)
    d_qkv, d_bias = torch.autograd.grad(out, (qkv, bias), torch.tensor(g_np))
    d = heads * dh
    want_dqkv, want_db = np.zeros_like(qkv_np), np.zeros_like(B_LITERAL)
    for bi in range(b):
        for h in range(heads):
            cols = slice(h * dh, (h + 1) * dh)
            q, k, v = qkv_np[bi, :, :d][:, cols], qkv_np[bi, :, d : 2 * d][:, cols], qkv_np[bi, :, 2 * d :][:, cols]
            p, do = probs[bi, h], g_np[bi][:, cols]
            dp = do @ v.T
            ds = p * (dp - (dp * p).sum(-1, keepdims=True))
            want_db[h] += ds
            want_dqkv[bi, :, cols] = ds @ k / math.sqrt(dh)
            want_dqkv[bi, :, d + h * dh : d + (h + 1) * dh] = ds.T @ q / math.sqrt(dh)
            want_dqkv[bi, :, 2 * d + h * dh : 2 * d + (h + 1) * dh] = p.T @ do
    assert np.allclose(_np(d_qkv), want_dqkv, atol=1e-12, rtol=0)
    assert np.allclose(_np(d_bias), want_db, atol=1e-12, rtol=0)


def test_encoder_layer_by_hand():
    """§4 Pre-LN encoder layer: [Q,K,V] = LN₁(x) W_qkv + b; x ← x + w ⊙ (W_o[Attn_1‖Attn_2] + b_o);
    x ← x + W_f2 LeakyReLU₀.₀₁(W_f1 LN₂(x) + b_f1) + b_f2; attention_map = softmax(QKᵀ/√d_h + B)."""
    layer = EncoderLayer(d=4, heads=2, ff=3).double()
    _set_params(layer, 1)
    rng = np.random.default_rng(1)
    x_np = rng.normal(size=(1, 3, 4))
    w = np.array([0.6, 0.9, 1.2])
    P = {k: _np(v) for k, v in layer.named_parameters()}
    h1 = _ln(x_np, P["norm1.weight"], P["norm1.bias"])
    qkv = h1 @ P["qkv.weight"].T + P["qkv.bias"]
    att, probs = _attention_by_hand(qkv, B_LITERAL, 2)
    x1 = x_np + w[:, None] * (att @ P["out.weight"].T + P["out.bias"])
    pre = _ln(x1, P["norm2.weight"], P["norm2.bias"]) @ P["ff.0.weight"].T + P["ff.0.bias"]
    assert (pre < 0).any() and (pre > 0).any()  # both sides of the LeakyReLU are exercised
    want = x1 + _leaky(pre) @ P["ff.2.weight"].T + P["ff.2.bias"]
    x = torch.tensor(x_np)
    bias, wt = torch.tensor(B_LITERAL), torch.tensor(w)
    assert np.allclose(_np(layer(x, bias, wt)), want, atol=1e-10, rtol=0)
    assert np.allclose(_np(layer.attention_map(x, bias)), probs, atol=1e-12, rtol=0)
    # no node weights: w = 1
    plain = x_np + (att @ P["out.weight"].T + P["out.bias"])
    pre = _ln(plain, P["norm2.weight"], P["norm2.bias"]) @ P["ff.0.weight"].T + P["ff.0.bias"]
    assert np.allclose(_np(layer(x, bias)), plain + _leaky(pre) @ P["ff.2.weight"].T + P["ff.2.bias"], atol=1e-10)


def test_sinusoidal_encoding_by_hand():
    """§4 E_pos[p, 2i] = sin(p / 10000^{2i/d}), E_pos[p, 2i+1] = cos(p / 10000^{2i/d}); here d = 4."""
    want = [[math.sin(p), math.cos(p), math.sin(p / 100), math.cos(p / 100)] for p in range(3)]
    assert np.allclose(_np(sinusoidal_encoding(3, 4)), want, atol=1e-6, rtol=0)


SMALL_NET = NetConfig(
    mlp_hidden=8, gnn_hidden=6, gnn_layers=1, d_model=8, heads=2, ff_dim=8, layers=2, head_hidden=8, critic_hidden=8
)


def test_gt_bias_is_alpha_p_plus_tanh_delta_per_layer_and_reaches_its_layer(tiny_prior):
    """§4 B^ℓ_h = α^ℓ_h P + tanh(Δ^ℓ_h) (α init 1, Δ init 0, so B = P at first); each layer ℓ gets its own
    B^ℓ and the prior's node weights w."""
    torch.manual_seed(0)
    layout = observation_layout(TaskConfig(), 4)
    actor = make_actor("gt", tiny_prior, SMALL_NET, 1.5, layout)
    fresh = _np(actor.structural_biases())
    assert fresh.shape == (2, 2, 4, 4) and np.allclose(fresh, np.broadcast_to(P_HAND, (2, 2, 4, 4)), atol=1e-6)
    alpha = np.array([[0.5, -2.0], [3.0, 0.25]])
    delta = np.random.default_rng(2).normal(size=(2, 2, 4, 4)) * 3  # |Δ| up to ~9: tanh saturates
    with torch.no_grad():
        for ell, b in enumerate(actor.biases):
            b.alpha.copy_(torch.tensor(alpha[ell]))
            b.delta.copy_(torch.tensor(delta[ell]))
    want = alpha[:, :, None, None] * P_HAND + np.tanh(delta)
    assert np.allclose(_np(actor.structural_biases()), want, atol=1e-6, rtol=0)
    seen = []
    for layer in actor.layers:
        layer.forward = (lambda f: lambda x, bias=None, w=None: seen.append((bias, w)) or f(x, bias, w))(layer.forward)
    actor.encode(torch.randn(3, layout.dim))
    assert len(seen) == 2
    for ell, (bias, w) in enumerate(seen):
        assert np.allclose(_np(bias), want[ell], atol=1e-6, rtol=0)
        assert np.allclose(_np(w), W_HAND, atol=1e-6, rtol=0)


def test_graph_stage_readout_fusion_and_bound_by_hand(tiny_prior):
    """§4 h⁰ = LReLU(W₂ LReLU(W₁x + b₁) + b₂); m = W_m(A h) + b_m, z = σ(W_z[h‖m] + b_z), h ← LN(z⊙h + (1−z)⊙m);
    readout W₂ ELU(W₁[mean_i f ‖ max_i f] + b₁) + b₂; fusion f = LN(β⊙g + (1−β)⊙t), β = σ(W_c[g‖t] + b_c),
    g = W_g h + b_g, t = LN(z); a = a_max tanh(u)."""
    rng = np.random.default_rng(3)
    enc = GraphEncoder(tiny_prior, in_dim=5, d=3, layers=1).double()
    _set_params(enc, 4)
    x = rng.normal(size=(2, 4, 5))
    P = {k: _np(v) for k, v in enc.named_parameters()}
    h = _leaky(
        _leaky(x @ P["node_mlp.0.weight"].T + P["node_mlp.0.bias"]) @ P["node_mlp.2.weight"].T + P["node_mlp.2.bias"]
    )
    a_hand = np.array([[0.5, 0.5, 0, 0], [1 / 3, 1 / 3, 1 / 3, 0], [0, 1 / 3, 1 / 3, 1 / 3], [0, 0, 0.5, 0.5]])
    m = (a_hand @ h) @ P["layers.0.w_m.weight"].T + P["layers.0.w_m.bias"]
    z = _sigmoid(np.concatenate([h, m], -1) @ P["layers.0.w_z.weight"].T + P["layers.0.w_z.bias"])
    want = _ln(z * h + (1 - z) * m, P["layers.0.norm.weight"], P["layers.0.norm.bias"])
    assert np.allclose(_np(enc(torch.tensor(x))), want, atol=1e-6, rtol=0)  # A is a float32 buffer
    # a lone gated layer, with a non-symmetric A, to see that A multiplies h from the left
    layer = GatedGraphLayer(3).double()
    _set_params(layer, 5)
    A = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0.5, 0, 0, 0.5], [0, 0, 0, 1.0]])
    Q = {k: _np(v) for k, v in layer.named_parameters()}
    h = rng.normal(size=(1, 4, 3))
    m = (A @ h) @ Q["w_m.weight"].T + Q["w_m.bias"]
    z = _sigmoid(np.concatenate([h, m], -1) @ Q["w_z.weight"].T + Q["w_z.bias"])
    want = _ln(z * h + (1 - z) * m, Q["norm.weight"], Q["norm.bias"])
    assert np.allclose(_np(layer(torch.tensor(h), torch.tensor(A))), want, atol=1e-10, rtol=0)
    # readout head
    head = ReadoutHead(3, 4, 2).double()
    _set_params(head, 6)
    H = {k: _np(v) for k, v in head.named_parameters()}
    f = rng.normal(size=(2, 4, 3))
    pre = np.concatenate([f.mean(1), f.max(1)], -1) @ H["mlp.0.weight"].T + H["mlp.0.bias"]
    assert (pre < 0).any()  # the ELU's negative branch is used
    elu = np.where(pre > 0, pre, np.exp(pre) - 1)
    assert np.allclose(_np(head(torch.tensor(f))), elu @ H["mlp.2.weight"].T + H["mlp.2.bias"], atol=1e-10, rtol=0)
    # gated fusion and the bound a = a_max tanh(u)
    torch.manual_seed(0)
    actor = make_actor("gt", tiny_prior, SMALL_NET, 1.25, observation_layout(TaskConfig(), 4)).double()
    _set_params(actor, 7, scale=0.5)
    F = {k: _np(v) for k, v in actor.named_parameters()}
    hg, zz = rng.normal(size=(2, 4, 6)), rng.normal(size=(2, 4, 8))
    t = _ln(zz, F["norm.weight"], F["norm.bias"])
    g = hg @ F["local.weight"].T + F["local.bias"]
    beta = _sigmoid(np.concatenate([g, t], -1) @ F["gate.weight"].T + F["gate.bias"])
    want = _ln(beta * g + (1 - beta) * t, F["fuse_norm.weight"], F["fuse_norm.bias"])
    assert np.allclose(_np(actor.fuse(torch.tensor(hg), torch.tensor(zz))), want, atol=1e-10, rtol=0)
    s = torch.tensor(rng.normal(size=(3, 14)) * 3)
    u = _np(actor.preact(s))
    assert np.allclose(_np(actor(s)), 1.25 * np.tanh(u), atol=1e-12, rtol=0)


# --- §6 the task ---------------------------------------------------------------------------------
def test_reference_point_by_hand_with_the_clip_active_and_not():
    """§6 p_ref(t) = p_0 + min(t/T, 1)(g − p_0), for an int t, an array t and a tensor t (E, 1); T = 4."""
    p0, g = np.array([1.0, 2.0, -1.0]), np.array([3.0, -2.0, 1.0])
    for t, frac in ((0, 0.0), (1, 0.25), (3, 0.75), (4, 1.0), (9, 1.0)):
        assert np.allclose(reference_point(p0, g, t, 4), p0 + frac * (g - p0), atol=1e-15, rtol=0)
    ts = np.array([[1.0], [6.0]])
    assert np.allclose(reference_point(p0, g, ts, 4), [p0 + 0.25 * (g - p0), g])
    tt = torch.tensor([[2.0], [5.0]], dtype=torch.float64)
    got = reference_point(torch.tensor(p0).expand(2, 3), torch.tensor(g).expand(2, 3), tt, 4)
    assert np.allclose(_np(got), [p0 + 0.5 * (g - p0), g], atol=1e-15, rtol=0)


SPREAD = TaskConfig(
    w_goal=0.2,
    w_track=0.5,
    w_success=0.7,
    w_track_lin=0.11,
    w_smooth=0.13,
    goal_exp_scale=7.0,
    track_exp_scale=3.0,
    track_lin_scale=0.2,
    success_threshold=0.0625,
)


def test_reward_every_term_with_distinct_weights_and_the_success_boundary():
    """§6 r = Σ_k w_k r_k: r_goal = −tanh(d) + exp(−κ_g d), r_track = exp(−κ_t e), r_track_lin = −e/s,
    r_success = 1[d < threshold] (strict), r_smooth = −mean_i(Δa_i²)/a_max²; all weights and scales differ."""
    # case A: d = 0.05 < 0.0625 (success), e = 0.12, Δa = (1, −2, 0), a_max = 2
    pa, ga, ra = np.array([0.5, 0.0, 0.0]), np.array([0.5, 0.03, 0.04]), np.array([0.5, 0.0, 0.12])
    a, a_prev = np.array([1.0, -1.0, 0.5]), np.array([0.0, 1.0, 0.5])
    terms_a = {
        "r_goal": -math.tanh(0.05) + math.exp(-7 * 0.05),
        "r_track": math.exp(-3 * 0.12),
        "r_track_lin": -0.12 / 0.2,
        "r_success": 1.0,
        "r_smooth": -(1 + 4 + 0) / 3 / 4,
    }
    hand_a = (
        0.2 * terms_a["r_goal"]
        + 0.5 * terms_a["r_track"]
        + 0.11 * terms_a["r_track_lin"]
        + 0.7 * 1.0
        + 0.13 * terms_a["r_smooth"]
    )
    r, parts = reward(SPREAD, pa, ra, ga, a, a_prev, 2.0)
    assert r == pytest.approx(hand_a, abs=1e-12)
    assert parts["distance"] == pytest.approx(0.05, abs=1e-15)
    for k, v in terms_a.items():
        assert parts[k] == pytest.approx(v, abs=1e-12), k
    # case B: d = 0.0625 exactly (no success: strict <), on the reference (e = 0), no action change
    pb, gb = np.array([0.5625, 0.0, 0.0]), np.array([0.5, 0.0, 0.0])
    hand_b = 0.2 * (-math.tanh(0.0625) + math.exp(-7 * 0.0625)) + 0.5 * 1.0
    r, parts = reward(SPREAD, pb, pb, gb, a, a, 2.0)
    assert parts["r_success"] == 0.0 and r == pytest.approx(hand_b, abs=1e-12)
    # both at once as a torch batch (the twin's path)
    t = lambda *xs: torch.tensor(np.stack(xs))  # noqa: E731
    r, parts = reward(SPREAD, t(pa, pb), t(ra, pb), t(ga, gb), t(a, a), t(a_prev, a), 2.0)
    # 1e-7: r_success is a float32 tensor even for float64 inputs (bool * 1.0), so 0.7 r_success is rounded
    assert np.allclose(_np(r), [hand_a, hand_b], atol=1e-7, rtol=0)
    assert _np(parts["r_success"]).tolist() == [1.0, 0.0]


def test_paper_and_tracking_rewards_compute_only_their_terms():
    """§6 a zero-weight term is not computed: `paper` = 0.3 r_goal + 0.4 r_track + 0.3 r_success;
    `tracking` = exp(−50 e) − e/0.1 m + 0.1 r_smooth, with w_goal = w_success = 0."""
    p, p_ref, g = np.array([0.4, 0.1, 0.3]), np.array([0.42, 0.1, 0.3]), np.array([1.0, 1.0, 1.0])
    a, a_prev = np.array([0.3, -0.6]), np.zeros(2)
    d = math.sqrt(0.36 + 0.81 + 0.49)
    r, parts = reward(TaskConfig(), p, p_ref, g, a, a_prev, 1.5)
    assert set(parts) == {"distance", "r_goal", "r_track", "r_success"}
    assert r == pytest.approx(0.3 * (-math.tanh(d) + math.exp(-10 * d)) + 0.4 * math.exp(-5 * 0.02), abs=1e-12)
    r, parts = reward(make_task("tracking"), p, p_ref, g, a, a_prev, 1.5)
    assert set(parts) == {"distance", "r_track", "r_track_lin", "r_smooth"}
    smooth = -(0.09 + 0.36) / 2 / 1.5**2  # = −0.1
    assert r == pytest.approx(math.exp(-50 * 0.02) - 0.02 / 0.1 + 0.1 * smooth, abs=1e-12)


def test_episode_end_boundaries():
    """§6 success = d < threshold (strict); terminated = success ∧ terminate_on_success; truncated after
    episode_steps steps (t ≥ steps) unless terminated; numpy scalars and torch batches alike."""
    cfg = TaskConfig(episode_steps=5, success_threshold=0.0625)
    cases = [((0.0625, 4), (False, False, False)), ((0.06, 4), (True, False, False)), ((0.5, 5), (False, False, True))]
    cases += [((0.5, 6), (False, False, True)), ((0.06, 5), (True, False, True))]
    for (d, t), want in cases:
        assert tuple(bool(x) for x in episode_end(cfg, d, t)) == want, (d, t)
    ends = replace(cfg, terminate_on_success=True)
    assert tuple(bool(x) for x in episode_end(ends, 0.06, 5)) == (True, True, False)
    assert tuple(bool(x) for x in episode_end(ends, 0.0625, 5)) == (False, False, True)
    d = torch.tensor([0.0625, 0.06, 0.5, 0.06], dtype=torch.float64)
    t = torch.tensor([4, 4, 5, 5])
    s, te, tr = episode_end(ends, d, t)
    assert s.tolist() == [False, True, False, True] and te.tolist() == [False, True, False, True]
    assert tr.tolist() == [False, False, True, False]


def test_observe_paper_and_tracking_fields_by_hand():
    """§6 paper s = [q, q̇, p_ee, g]; tracking adds φ = t/T (T the reference horizon, not the episode length),
    ref_err = 100 (p_ref(t+1) − p_ee) in cm (t+1: the point the next reward measures), a_prev."""
    cfg = make_task("tracking", reference_horizon=4, episode_steps=7)
    q, qd, a_prev = np.array([0.1, -0.2]), np.array([0.3, 0.4]), np.array([0.5, -0.5])
    p, g, p0 = np.array([0.1, 0.2, 0.3]), np.array([0.5, 0.6, 0.7]), np.array([0.1, 0.2, 0.1])
    paper = observe(TaskConfig(), Snapshot(q, qd, p, g, p0, 1, a_prev))
    assert paper.dtype == np.float32
    assert np.array_equal(paper, np.array([0.1, -0.2, 0.3, 0.4, 0.1, 0.2, 0.3, 0.5, 0.6, 0.7], dtype=np.float32))
    # t = 1: p_ref(2) = p0 + (2/4)(g − p0) = (0.3, 0.4, 0.4); t = 3, 4: p_ref(4) = p_ref(5) = g
    for t, phase, ref in ((1, 0.25, [20, 20, 10]), (3, 0.75, [40, 40, 40]), (4, 1.0, [40, 40, 40]), (6, 1.5, [40] * 3)):
        obs = observe(cfg, Snapshot(q, qd, p, g, p0, t, a_prev))
        want = np.concatenate([q, qd, p, g, [phase], ref, a_prev])
        assert obs.dtype == np.float32 and np.allclose(obs, want, atol=1e-5, rtol=0), t
    tt = lambda x: torch.tensor(np.stack([x, x]))  # noqa: E731
    obs = observe(cfg, Snapshot(tt(q), tt(qd), tt(p), tt(g), tt(p0), torch.tensor([1, 3]), tt(a_prev)))
    assert obs.dtype == torch.float32
    assert np.allclose(_np(obs[:, 10:14]), [[0.25, 20, 20, 10], [0.75, 40, 40, 40]], atol=1e-5, rtol=0)


def test_target_ok_boundaries_are_inclusive():
    """§6 targets: target_low ≤ p ≤ target_high (faces included) and ||p − p_ee(home)|| ≥ min distance (≥)."""
    cfg = TaskConfig(min_target_distance=0.25)
    low, high, home = np.zeros(3), np.ones(3), np.full(3, 0.5)
    pts = [
        ([0.5, 0.5, 0.75], True),  # exactly 0.25 from home
        ([0.5, 0.5, 0.7], False),  # 0.2 from home
        ([1.0, 0.0, 0.5], True),  # on two faces
        ([0.0, 0.0, 0.0], True),  # a corner
        ([1.0000001, 0.5, 0.0], False),
        ([0.5, -1e-9, 0.0], False),
    ]
    p = np.array([x for x, _ in pts])
    want = [ok for _, ok in pts]
    assert np.asarray(target_ok(cfg, p, low, high, home)).tolist() == want
    assert target_ok(cfg, torch.tensor(p), torch.zeros(3), torch.ones(3), torch.full((3,), 0.5)).tolist() == want


def test_sample_targets_keeps_the_first_good_draws_in_order():
    """§6 sample_targets: FK of the draws, the first k that pass target_ok in draw order; none in
    max_target_tries draws is an error."""
    cfg = TaskConfig(min_target_distance=0.25, max_target_tries=512)
    xs = [0.5, 1.5, 0.75, 0.7, 0.1, 0.2]  # ok: 0.75 (exactly 0.25 from home), 0.1, 0.2
    draws = []

    def draw(m):
        draws.append(m)
        return np.array([[xs[j % len(xs)], 0.5, 0.5] for j in range(m)])

    got = sample_targets(cfg, 2, draw, lambda qs: qs, np.zeros(3), np.ones(3), np.full(3, 0.5))
    assert np.array_equal(got, [[0.75, 0.5, 0.5], [0.1, 0.5, 0.5]]) and draws == [256]
    draws.clear()
    with pytest.raises(ValueError, match="unreachable"):
        sample_targets(cfg, 1, draw, lambda qs: qs + 5.0, np.zeros(3), np.ones(3), np.full(3, 0.5))
    assert draws == [256, 256]  # ⌈512 / 256⌉ rounds


def test_twin_step_by_hand():
    """§6 twin: a ← clip(a, ±a_max); q′ = clip(q + aΔt, limits), Δt = 10/240; q̇ = (q′ − q)/Δt; the reward at
    p_ref(t) for the step count t after the action, a_prev = the clipped action (0 after reset); truncation."""
    cfg = make_task("tracking", reference_horizon=4, episode_steps=2)
    env = KinematicTrackingVectorEnv("ur5", 2, config=cfg, dtype=torch.float64)
    env.reset(seed=0)
    lower, upper = _np(env.lower), _np(env.upper)
    env.q[0, 0] = upper[0] - 0.01  # joint limit reached within the step: q̇ is the realised 0.24 rad/s
    q = _np(env.q).copy()
    p0, g = _np(env.p0), _np(env.goal)
    act = np.array([[3.0, -0.6, 0.0, 0.0, 0.3, 0.0], [-1e3, 0.2, 0.0, 1.2, 0.0, -1.5]])
    clipped = np.clip(act, -1.5, 1.5)
    dt = 10 / 240
    a_prev = np.zeros((2, 6))
    for t in (1, 2):
        q_new = np.clip(q + clipped * dt, lower, upper)
        obs, r, term, trunc, info = env.step(torch.tensor(act))
        fields = {name: _np(env.layout.get(obs, name)) for name in ("qd", "a_prev", "phase", "ref_err")}
        assert np.allclose(_np(env.q), q_new, atol=1e-12, rtol=0)
        qd = (q_new - q) / dt
        assert np.allclose(fields["qd"], qd, atol=1e-5, rtol=0)
        if t == 1:
            assert qd[0, 0] == pytest.approx(0.01 * 24, abs=1e-9) and qd[1, 0] == pytest.approx(-1.5, abs=1e-9)
        p = _np(env.fk(torch.tensor(q_new)))
        p_ref = p0 + (t / 4) * (g - p0)
        assert np.allclose(_np(info["p_ref"]), p_ref, atol=1e-12, rtol=0)
        e = np.linalg.norm(p - p_ref, axis=1)
        smooth = -((clipped - a_prev) ** 2).mean(1) / 1.5**2
        assert np.allclose(_np(r), np.exp(-50 * e) - e / 0.1 + 0.1 * smooth, atol=1e-5, rtol=0)
        assert np.allclose(fields["a_prev"], clipped, atol=1e-6, rtol=0)
        assert np.allclose(fields["phase"][:, 0], t / 4)
        assert np.allclose(fields["ref_err"], 100 * (p0 + ((t + 1) / 4) * (g - p0) - p), atol=1e-4, rtol=0)
        assert trunc.tolist() == [t == 2] * 2 and term.tolist() == [False, False]
        q, a_prev = q_new, clipped


# --- §7 metrics ----------------------------------------------------------------------------------
def test_distance_to_segment_by_hand():
    """§7 max_deviation's dist(p, [a, b]): the closest point of the segment, clipped at both ends;
    a degenerate segment is its point."""
    a, b = np.array([0.0, 0.0, 0.0]), np.array([2.0, 0.0, 0.0])
    p = np.array([[1.0, 1.0, 0.0], [-1.0, 1.0, 0.0], [3.0, 0.0, 2.0], [0.5, 0.0, 0.0]])
    assert np.allclose(distance_to_segment(p, a, b), [1.0, math.sqrt(2), math.sqrt(5), 0.0], atol=1e-15, rtol=0)
    c = np.array([1.0, 1.0, 1.0])
    assert np.allclose(distance_to_segment(np.array([[1.0, 1.0, 3.0]]), c, c), [2.0])


def test_episode_metrics_time_indices_and_strict_threshold():
    """§7 episode metrics over t = 1..T (row 0, the reset, is never a success, a min distance or an RMSE
    sample), success/time_to_success on d_t < threshold (strict), path length from t = 0, smoothness
    = mean over T−1 of ||a_t − a_{t−1}|| (0 when T = 1)."""
    goal = np.array([1.0, 0.0, 0.0])
    xs = [1.01, 0.5, 0.9375, 0.96875, 0.75]  # d = 0.01 (row 0), 0.5, 0.0625 (the boundary), 0.03125, 0.25
    p_ee = np.array([[x, 0.0, 0.0] for x in xs])
    dev = [1.01, 0.1, 0.2, 0.0, 0.4]  # ||p_ee(t) − p_ref(t)||, row 0 far off
    p_ref = p_ee + np.array([[0.0, y, 0.0] for y in dev])
    actions = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0], [0.0, 0.0]])
    m = episode_metrics(p_ee, p_ref, goal, np.array([1.0, 2.0, 3.0, 4.5]), actions, threshold=0.0625)
    assert m["return"] == 10.5
    assert m["success"] == 1.0 and m["time_to_success"] == 3.0
    assert m["min_distance"] == pytest.approx(0.03125, abs=1e-15)
    assert m["rmse"] == pytest.approx(math.sqrt((0.01 + 0.04 + 0.0 + 0.16) / 4), abs=1e-12)
    assert m["max_deviation"] == pytest.approx(0.5, abs=1e-12)  # [0.5, 0, 0] to the segment 1.01 → 1
    assert m["end_point_error"] == pytest.approx(0.25, abs=1e-15)
    assert m["path_length"] == pytest.approx(0.51 + 0.4375 + 0.03125 + 0.21875, abs=1e-12)
    assert m["action_smoothness"] == pytest.approx((5 + 0 + 5) / 3, abs=1e-12)
    # one step, ending exactly on the threshold: no success, NaN time, smoothness 0
    one = episode_metrics(p_ee[[0, 2]], p_ref[[0, 2]], goal, np.array([2.0]), actions[:1], threshold=0.0625)
    assert one["success"] == 0.0 and math.isnan(one["time_to_success"]) and one["action_smoothness"] == 0.0
    assert one["min_distance"] == one["end_point_error"] == 0.0625 and one["rmse"] == pytest.approx(0.2)


def test_stability_metrics_boundaries():
    """§7 negative_dV_ratio = #{V_{k+1} < V_k}/T (a plateau is not a fall); recovery_step = smallest k with
    ||e_j|| < threshold for all j ≥ k (an error equal to the threshold is not below it), 0 if never reached,
    T if ||e_T|| ≥ threshold; stability_success = ||e_T|| < threshold."""

    def run(errs):
        p_ee = np.array([[0.0, -e, 0.0] for e in errs])
        return stability_metrics(p_ee, np.zeros_like(p_ee), threshold=0.0625)

    s = run([0.25, 0.125, 0.125, 0.0625, 0.03125, 0.03125])
    assert s["negative_dV_ratio"] == pytest.approx(3 / 5)
    assert s["recovery_step"] == 4.0 and s["final_error"] == 0.03125 and s["stability_success"] == 1.0
    s = run([0.03125, 0.0625, 0.03125])
    assert s["recovery_step"] == 2.0 and s["negative_dV_ratio"] == pytest.approx(1 / 2)
    s = run([0.05, 0.01, 0.02])
    assert s["recovery_step"] == 0.0 and s["negative_dV_ratio"] == pytest.approx(1 / 2)
    s = run([0.01, 0.0625])
    assert s["recovery_step"] == 1.0 and s["stability_success"] == 0.0 and s["final_error"] == 0.0625


def test_recorder_reads_fields_by_name_and_forgets_the_last_episode():
    """§7 recorder: p_ee(0..T), p_ref(0..T) (from info), rewards and actions of one episode, read by field
    name from any layout; reset starts over; metrics() = episode and stability metrics at the task's threshold."""
    layout = ObsLayout(tuple(ObsField(n, k, "", "") for n, k in (("goal", 3), ("junk", 1), ("p_ee", 3), ("q", 2))))
    cfg = TaskConfig(success_threshold=0.02)
    rec = EpisodeRecorder(layout, cfg)
    obs = lambda p, g=(1.0, 0.0, 0.0): np.array([*g, 7.0, *p, 0.1, 0.2])  # noqa: E731
    rec.reset(obs([5.0, 5.0, 5.0], (9.0, 9.0, 9.0)), {"p_ref": np.zeros(3)})
    rec.step(np.array([9.0, 9.0]), obs([6.0, 6.0, 6.0]), 100.0, {"p_ref": np.zeros(3)})
    rec.reset(obs([0.0, 0.0, 0.0]), {"p_ref": np.zeros(3)})
    rec.step(np.array([0.5, 0.0]), obs([0.5, 0.0, 0.0]), 1.0, {"p_ref": np.array([0.5, 0.1, 0.0])})
    rec.step(np.array([0.5, 0.3]), obs([0.97, 0.0, 0.0]), 2.0, {"p_ref": np.array([1.0, 0.0, 0.0])})
    arr = rec.arrays()
    assert np.array_equal(arr["goal"], [1.0, 0.0, 0.0]) and arr["actions"].shape == (2, 2)
    assert np.allclose(arr["p_ee"], [[0, 0, 0], [0.5, 0, 0], [0.97, 0, 0]]) and np.allclose(arr["q"], [[0.1, 0.2]] * 3)
    m = rec.metrics()
    assert m["return"] == 3.0 and m["success"] == 0.0 and math.isnan(m["time_to_success"])  # 3 cm ≥ 2 cm
    assert m["rmse"] == pytest.approx(math.sqrt((0.01 + 0.03**2) / 2), abs=1e-12)
    assert m["path_length"] == pytest.approx(0.97) and m["action_smoothness"] == pytest.approx(0.3)
    assert m["min_distance"] == pytest.approx(0.03) and m["end_point_error"] == pytest.approx(0.03)
    assert m["negative_dV_ratio"] == 0.5 and m["recovery_step"] == 2.0 and m["stability_success"] == 0.0
    assert m["final_error"] == pytest.approx(0.03)


def test_summaries_are_population_mean_and_std_without_nans():
    """§7 summaries: mean and population standard deviation (ddof = 0) over episodes, NaN entries left out."""
    rows = [{"a": 1.0, "b": math.nan, "c": math.nan}, {"a": 2.0, "b": 4.0, "c": math.nan}]
    rows.append({"a": 6.0, "b": 8.0, "c": math.nan})
    s = summarize(rows)
    assert s["a"]["mean"] == pytest.approx(3.0) and s["a"]["std"] == pytest.approx(math.sqrt((4 + 1 + 9) / 3))
    assert s["b"]["mean"] == pytest.approx(6.0) and s["b"]["std"] == pytest.approx(2.0)
    assert math.isnan(s["c"]["mean"]) and math.isnan(s["c"]["std"])


def test_recorder_keeps_float64_copies_and_needs_q_p_ee_goal():
    """The recorder stores float64 copies of q, p_ee, p_ref, goal and the actions (metrics are computed in
    float64 from float32 observations), the observation as float32, and an empty episode's actions as (0, N);
    a layout without q, p_ee or goal is refused."""
    layout = ObsLayout((ObsField("q", 2, "rad", ""), ObsField("p_ee", 3, "m", ""), ObsField("goal", 3, "m", "")))
    rec = EpisodeRecorder(layout, TaskConfig())
    obs = np.arange(8, dtype=np.float64) / 7  # float64 in: the stored observation is float32 all the same
    rec.reset(obs, {"p_ref": np.zeros(3, dtype=np.float32)})
    assert rec.arrays()["actions"].shape == (0, 2)
    rec.step(
        np.array([0.5, -0.5], dtype=np.float32), obs.astype(np.float32), 1.0, {"p_ref": np.ones(3, dtype=np.float32)}
    )
    a = rec.arrays()
    for k in ("q", "p_ee", "p_ref", "goal", "actions"):
        assert a[k].dtype == np.float64, k
    assert a["obs"].dtype == np.float32 and a["obs"].shape == (2, 8)
    assert np.array_equal(a["obs"][1], obs.astype(np.float32))
    assert a["actions"].shape == (1, 2)
    for missing in ("q", "p_ee", "goal"):
        fields = tuple(f for f in layout.fields if f.name != missing) + (ObsField("x", 2, "", ""),)
        with pytest.raises(ValueError, match=missing):
            EpisodeRecorder(ObsLayout(fields), TaskConfig())


@pytest.mark.parametrize("bad", [0.0, -0.1, math.inf, math.nan, True])
def test_metrics_refuse_a_success_threshold_that_is_not_a_positive_finite_number(bad):
    p = np.zeros((3, 3))
    with pytest.raises(StructPriorError, match="success threshold must be a finite number > 0"):
        stability_metrics(p, p, bad)


def test_attention_softmax_is_shifted_per_row():
    """Rows whose scores differ by 1000 (a bias of 1000 on one query's row) still give finite, exact attention:
    the softmax subtracts each row's own maximum, not one maximum for all."""
    torch.manual_seed(0)
    b, n, heads, dh = 1, 3, 1, 2
    qkv = torch.randn(b, n, 3 * heads * dh, dtype=torch.float64)
    bias = torch.zeros(heads, n, n, dtype=torch.float64)
    bias[0, 0] = 1000.0  # query 0's row: all keys +1000 (its softmax is unchanged by a constant)
    out = attention(qkv, heads, bias)
    ref = attention(qkv, heads, torch.zeros_like(bias))
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out, ref)
