"""Method §4 actors: shapes, bounds, gradients into the structural bias, the fused attention formula."""

from __future__ import annotations

import math

import pytest
import torch

import robots
from agents import ACTORS, NetConfig, make_actor
from agents.actors import EncoderLayer
from envs.task import TaskConfig, observation_layout
from structprior import build_prior, extract_chain
from structprior.nn import NodeFeatureEncoder, StructuralAttentionBias


def prior_of(name):
    spec = robots.get(name)
    return build_prior(
        extract_chain(spec.urdf, ee=spec.ee, base=spec.base), "urdf", spec.velocity_bound, spec.workspace_scale
    )


PRIORS = {6: prior_of("ur5"), 7: prior_of("iiwa")}
LAYOUTS = {n: observation_layout(TaskConfig(), n) for n in PRIORS}


@pytest.mark.parametrize("kind", list(ACTORS))
@pytest.mark.parametrize("n", [6, 7])
def test_shapes_and_bounds(kind, n):
    torch.manual_seed(0)
    actor = make_actor(kind, PRIORS[n], NetConfig(), 1.5, LAYOUTS[n])
    s = torch.randn(33, LAYOUTS[n].dim) * 50  # far outside the usual range: tanh must still bound it
    a = actor(s)
    assert a.shape == (33, n) and torch.all(a.abs() <= 1.5) and torch.isfinite(a).all()


def test_gradients_reach_alpha_and_delta():
    torch.manual_seed(0)
    actor = make_actor("gt", PRIORS[7], NetConfig(), 1.5, LAYOUTS[7])
    actor(torch.randn(16, 20)).pow(2).sum().backward()
    for bias in actor.biases:
        assert bias.alpha.grad is not None and bias.alpha.grad.abs().sum() > 0
        assert bias.delta.grad is not None and bias.delta.grad.abs().sum() > 0


def test_fused_attention_equals_explicit_formula():
    torch.manual_seed(0)
    layer = EncoderLayer(d=32, heads=4, ff=64)
    bias_mod = StructuralAttentionBias(PRIORS[7], heads=4)
    with torch.no_grad():
        bias_mod.delta.normal_()
        bias_mod.alpha.copy_(torch.tensor([1.0, -0.5, 2.0, 0.3]))
    B = bias_mod()
    x = torch.randn(5, 7, 32)
    w = torch.linspace(0.6, 1.2, 7)
    # explicit: softmax(Q Kᵀ / √d_h + B) V per head, output projection, node weights, residual, FFN
    q, k, v = layer.split_heads(x)
    att = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(8) + B, dim=-1) @ v
    h = x + layer.out(att.transpose(1, 2).reshape(5, 7, 32)) * w[:, None]
    explicit = h + layer.ff(layer.norm2(h))
    assert torch.allclose(layer(x, B, w), explicit, atol=1e-5)
    assert torch.allclose(B[1], -0.5 * bias_mod.P + torch.tanh(bias_mod.delta[1]))


def test_gt_with_zero_bias_equals_unbiased_attention():
    torch.manual_seed(0)
    actor = make_actor("gt", PRIORS[7], NetConfig(), 1.5, LAYOUTS[7])
    with torch.no_grad():
        for b in actor.biases:
            b.alpha.zero_()
            b.delta.zero_()
    s = torch.randn(8, 20)
    biased = actor(s)
    for layer in actor.layers:  # the same weights, attention called with no mask at all
        layer.forward = (lambda f: lambda x, bias=None, w=None: f(x, None, w))(layer.forward)
    assert torch.allclose(biased, actor(s), atol=1e-6)


def test_node_features_by_hand():
    prior = PRIORS[7]
    enc = NodeFeatureEncoder(prior, observation_layout(TaskConfig(), prior.n))
    q = torch.tensor([0.1, 0.2, 0.3, -0.4, 0.0, 0.5, 0.6])
    qd = torch.full((7,), 0.75)
    p, g = torch.tensor([0.5, 0.0, 0.5]), torch.tensor([0.5, 0.3, 0.9])
    x = enc(torch.cat([q, qd, p, g])[None])[0]
    assert x.shape == (7, 7)
    assert torch.allclose(x[3, :3], torch.tensor([-0.4, 0.5, (0.1 + 0.2 + 0.3 - 0.4) / 21]))
    assert torch.allclose(x[0, 3:6], torch.tensor([0.5 / 1.2, 0.0, 0.6]), atol=1e-6)
    assert torch.equal(x[:, 6], enc.identity[:, 0])


@pytest.mark.parametrize("bias_shape", [None, (4, 7, 7), (3, 4, 7, 7), (3, 1, 1, 7)])
def test_short_sequence_attention_matches_sdpa_values_and_gradients(bias_shape):
    """The hand-written backward (agents.attention) against torch's own attention, in float64:
    the same output and the same gradients for q, k, v and every bias shape the actors pass
    (GT's per-head (H, N, N), the robot-agnostic GT's per-sample one, a key mask)."""
    import torch.nn.functional as F

    from agents.attention import ShortSequenceAttention, attention, fused_attention

    torch.manual_seed(0)
    b, n, heads, dh = 3, 7, 4, 8
    qkv = torch.randn(b, n, 3 * heads * dh, dtype=torch.float64, requires_grad=True)
    bias = None if bias_shape is None else torch.randn(bias_shape, dtype=torch.float64, requires_grad=True)
    inputs = (qkv,) if bias is None else (qkv, bias)

    def reference(qkv, bias=None):
        q, k, v = (z.view(b, n, heads, dh).transpose(1, 2) for z in qkv.split(heads * dh, -1))
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=bias)
        return out.transpose(1, 2).reshape(b, n, heads * dh)

    ours = ShortSequenceAttention.apply(qkv, bias, heads)
    torch.testing.assert_close(ours, reference(*inputs))
    g = torch.randn_like(ours)
    torch.testing.assert_close(
        torch.autograd.grad(ours, inputs, g), torch.autograd.grad(reference(*inputs), inputs, g)
    )
    # the dispatcher: the CPU takes the hand-written function; the GPU path gives the same numbers
    assert type(attention(qkv, heads, bias).grad_fn).__name__ == "ShortSequenceAttentionBackward"
    fused = fused_attention(qkv, heads, bias)
    torch.testing.assert_close(fused, ours)
    again = ShortSequenceAttention.apply(qkv, bias, heads)
    torch.testing.assert_close(torch.autograd.grad(fused, inputs, g), torch.autograd.grad(again, inputs, g))
    assert torch.autograd.gradcheck(lambda *x: ShortSequenceAttention.apply(x[0], x[1] if len(x) > 1 else None, heads), inputs)
