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
