"""`structprior inspect RUN --figure biases.png`: what a GT policy's attention biases hold, as one labelled
matplotlib figure for a paper.

Per layer, one block of three rows, one column per head, P (the prior, shared by every layer) left of
the block's first row:

- α_h P — the prior term of head h's bias (method §4), on the colour scale of P;
- tanh Δ_h — the learned term, on its own symmetric scale (after a short training it is ~100× smaller
  than α_h P: on P's scale it would read as blank), its RMS in the title;
- the mean attention of head h over every step of the inspected episodes, on [0, the layer's largest].

Row i (the query joint) is down, column j across, as in every matrix here (method §4).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tools.viz import bias_parts  # noqa: E402
from tools.viz_panels import axis_labels  # noqa: E402

CELL_IN = 0.28  # inches per matrix cell: a 7-joint matrix is ~2 in, labels at 7 pt stay legible


def mean_attention(actor, episodes) -> list[np.ndarray]:
    """Per layer, (H, N, N): each head's attention averaged over every observation the policy acted on."""
    from tools.viz import _attention

    per_layer = None
    for ep in episodes:
        maps = _attention(actor, ep.arrays()["obs"][:-1]) or []
        sums = [m.sum(0) for m in maps]
        counts = [len(m) for m in maps]
        per_layer = [(s, c) for s, c in zip(sums, counts)] if per_layer is None else \
            [(a + s, k + c) for (a, k), s, c in zip(per_layer, sums, counts)]
    return [s / max(c, 1) for s, c in per_layer or []]


def _show(ax, m: np.ndarray, labels, cmap: str, lo: float, hi: float, title: str, left: bool, bottom: bool):
    im = ax.imshow(m, cmap=cmap, vmin=lo, vmax=hi, interpolation="nearest")
    rows, cols = labels
    n = len(rows)
    ax.set_xticks(range(n), cols if bottom else [], fontsize=6, rotation=90 if max(map(len, cols)) > 2 else 0)
    ax.set_yticks(range(n), rows if left else [], fontsize=6)
    ax.tick_params(length=0)
    ax.set_title(title, fontsize=7, pad=3)
    return im


def biases_figure(actor, names, attention: list[np.ndarray], robot: str = "") -> plt.Figure:
    """The figure (see the module docstring); ``attention`` from :func:`mean_attention`."""
    parts = bias_parts(actor)
    layers, heads, n = len(parts), parts[0][0].shape[0], parts[0][0].shape[1]
    P = actor.biases[0].P.detach().cpu().numpy()
    rows, cols, legend = axis_labels(names)
    labels = (legend or rows, cols)  # a figure has room for "k name" down the rows
    signed = max(float(np.abs(P).max()), max(float(np.abs(prior).max()) for _, prior, _ in parts)) or 1.0
    side = n * CELL_IN + 0.5
    fig, axes = plt.subplots(3 * layers, heads + 1, figsize=((heads + 1) * side + 1.2, 3 * layers * side + 0.6),
                             squeeze=False, constrained_layout=True)
    for layer, (_, prior, learned) in enumerate(parts):
        top = max(float(attention[layer].max()), 1e-6) if attention else 1.0
        lim = max(float(np.abs(learned).max()), 1e-9)
        rows = [(prior, "coolwarm", -signed, signed, "α_h P"), (learned, "coolwarm", -lim, lim, "tanh Δ_h"),
                (attention[layer] if attention else None, "viridis", 0.0, top, "mean attention")]
        for k, (mats, cmap, lo, hi, what) in enumerate(rows):
            r = 3 * layer + k
            first = axes[r, 0]
            if k == 0:
                im_p = _show(first, P, labels, "coolwarm", -signed, signed, "P (prior)", True, False)
            else:
                first.axis("off")
            for h in range(heads):
                ax = axes[r, h + 1]
                if mats is None:
                    ax.axis("off")
                    continue
                alpha = float(actor.biases[layer].alpha[h].detach())
                extra = {"α_h P": f", α = {alpha:.2f}", "tanh Δ_h": f", RMS {np.sqrt(np.mean(mats[h] ** 2)):.1e}"}.get(what, "")
                im = _show(ax, mats[h], labels, cmap, lo, hi, f"L{layer} · head {h}: {what}{extra}", h == 0,
                           r == 3 * layers - 1 or k == 2)
            if mats is not None:
                fig.colorbar(im, ax=axes[r, 1:], shrink=0.8, pad=0.01)
    fig.colorbar(im_p, ax=axes[0, 0], shrink=0.8, pad=0.02, location="left")
    fig.suptitle(f"GT attention biases B_h = α_h P + tanh Δ_h{f' · {robot}' if robot else ''} "
                 "(row i attends to column j)", fontsize=9)
    return fig


def write_biases_figure(actor, names, episodes, path: str | Path, fmt: str | None = None, robot: str = "") -> None:
    """Save the figure to ``path`` as ``fmt`` (png, pdf, svg; default: the suffix's)."""
    fig = biases_figure(actor, names, mean_attention(actor, episodes), robot)
    fig.savefig(path, dpi=200, format=fmt)
    plt.close(fig)
