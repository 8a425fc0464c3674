"""Multi-head attention over a handful of tokens (one per joint), with its backward written out.

    S = Q Kᵀ / √d_h + B,   P = softmax(S),   O = P V                      (per head)
    dV = Pᵀ dO,   dP = dO Vᵀ,   dS = P ⊙ (dP − rowsum(dP ⊙ P)),   dQ = dS K / √d_h,
    dK = dSᵀ Q / √d_h,   dB = dS summed over the axes B was broadcast along

With N ≤ ~10 tokens every product here is a tiny matrix (7 × 32 for iiwa), so on a CPU the cost is
not FLOPs but the number of kernels and copies. ``torch.nn.functional.scaled_dot_product_attention``
falls back to its unfused math path when the mask needs a gradient (GT's learned bias does), and
autograd then records ~25 kernels per layer, with a cat of three transposed gradients at the end.
This function takes the packed projection ``qkv`` (B, N, 3·H·d_h) as it leaves the Linear layer
and hands back the packed gradient: one layout copy each way, softmax and its backward in place.
Measured: 4.1 → 2.8 ms forward + backward per layer at batch 128 on one CPU core
(``benchmarks/bench_update.py`` shows what it does to a whole actor update). On CUDA the fused
kernels of ``scaled_dot_product_attention`` win, and :func:`attention` uses them.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def attention(qkv: torch.Tensor, heads: int, bias: torch.Tensor | None = None) -> torch.Tensor:
    """(B, N, 3·H·d_h) packed q ‖ k ‖ v → (B, N, H·d_h); ``bias`` broadcasts to (B, H, N, N)."""
    if qkv.device.type == "cpu":
        return ShortSequenceAttention.apply(qkv, bias, heads)
    return fused_attention(qkv, heads, bias)


def fused_attention(qkv: torch.Tensor, heads: int, bias: torch.Tensor | None = None) -> torch.Tensor:
    """The same attention through torch's ``scaled_dot_product_attention`` (what a GPU runs; on the
    CPU it gives the same numbers, which the tests check)."""
    b, n, three_d = qkv.shape
    d = three_d // 3
    q, k, v = (z.view(b, n, heads, d // heads).transpose(1, 2) for z in qkv.split(d, -1))
    out = F.scaled_dot_product_attention(q, k, v, attn_mask=bias)
    return out.transpose(1, 2).reshape(b, n, d)


class ShortSequenceAttention(torch.autograd.Function):
    """Softmax attention for short sequences; see the module docstring for the equations."""

    @staticmethod
    def forward(ctx, qkv: torch.Tensor, bias: torch.Tensor | None, heads: int) -> torch.Tensor:
        b, n, three_d = qkv.shape
        d = three_d // 3
        dh = d // heads
        # one copy to (3, B·H, N, d_h): every product below then reads contiguous matrices
        qkv5 = qkv.view(b, n, 3, heads, dh).permute(2, 0, 3, 1, 4).reshape(3, b * heads, n, dh)
        q, k, v = qkv5.unbind(0)
        scale = dh**-0.5
        s = torch.bmm(q, k.transpose(1, 2)).view(b, heads, n, n).mul_(scale)
        if bias is not None:
            s.add_(bias)
        s.sub_(s.amax(-1, keepdim=True)).exp_()  # softmax in place (max-shifted, so exp cannot overflow)
        p = s.div_(s.sum(-1, keepdim=True)).view(b * heads, n, n)
        out = torch.bmm(p, v)
        ctx.save_for_backward(qkv5, p)
        ctx.shape = (b, n, heads, dh, scale)
        ctx.bias_shape = None if bias is None or not ctx.needs_input_grad[1] else bias.shape
        return out.view(b, heads, n, dh).transpose(1, 2).reshape(b, n, d)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        qkv5, p = ctx.saved_tensors
        b, n, heads, dh, scale = ctx.shape
        q, k, v = qkv5.unbind(0)
        do = grad_out.reshape(b, n, heads, dh).transpose(1, 2).reshape(b * heads, n, dh)
        grad = torch.empty_like(qkv5)  # dQ, dK, dV written in place, packed like qkv5
        torch.bmm(p.transpose(1, 2), do, out=grad[2])
        dp = torch.bmm(do, v.transpose(1, 2))
        ds = dp.sub_((dp * p).sum(-1, keepdim=True)).mul_(p)  # the softmax backward, in place
        grad_bias = None if ctx.bias_shape is None else ds.view(b, heads, n, n).sum_to_size(ctx.bias_shape)
        ds = ds * scale  # not in place: grad_bias may be ds itself (a bias of the full shape)
        torch.bmm(ds, k, out=grad[0])
        torch.bmm(ds.transpose(1, 2), q, out=grad[1])
        grad_qkv = grad.view(3, b, heads, n, dh).permute(1, 3, 0, 2, 4).reshape(b, n, 3 * heads * dh)
        return grad_qkv, grad_bias, None
