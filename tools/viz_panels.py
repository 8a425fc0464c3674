"""Labelled matrix panels in a Rerun 2-D view: a grid of (i, j) matrices — rows of the grid are parts
(B_h, α_h P, tanh Δ_h), columns are heads — with joint names down the left of each grid row and
across the bottom, a title over each matrix and a colour bar, all on one colour range.

Each matrix is a :class:`rerun.DepthImage` (a single-channel float image the viewer colour-maps on a
given range; hovering a cell shows its value) placed by a static ``Transform3D``; the labels are
zero-radius ``Points2D`` with text. Row i of a matrix is image row i (down), column j is image
column j (across), as in every other matrix view here (method §4). Labels and placements are static;
the cells and the colour bar's end values may change over time (``step`` in a training recording).
"""

from __future__ import annotations

import os

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

GAP = 1.2  # cells between neighbouring matrices
TEXT = [225, 225, 225]
BAR_CELLS = 64
LEGEND_LINE = 1.9  # cells between the legend's lines: a line of text is taller than a cell of a small panel
HEAD_COLORS = [[240, 110, 80], [80, 170, 240], [130, 210, 90], [230, 190, 50], [190, 120, 230], [70, 210, 200],
               [240, 140, 180], [170, 170, 170]]  # head h's colour in every plot and panel title


def head_color(h: int) -> list[int]:
    return HEAD_COLORS[h % len(HEAD_COLORS)]


def short_names(names) -> list[str]:
    """Joint names without their shared prefix (``lbr_iiwa_joint_3`` → ``3``, ``panda_joint3`` → ``joint3``)."""
    names = list(names)
    prefix = os.path.commonprefix(names) if len(names) > 1 else ""
    cut = prefix.rfind("_") + 1 if "_" in prefix else 0
    return [n[cut:] or n for n in names]


def axis_labels(names) -> tuple[list[str], list[str], list[str]]:
    """(row labels, column labels, legend): the short joint names on both axes when they are short
    (iiwa: 1…7); else joint numbers on both axes and a legend ``k name`` beside the grid (long names on
    the axes would crowd each other and shrink the matrices)."""
    short = short_names(names)
    if max(len(n) for n in short) <= 3:
        return short, short, []
    numbers = [str(k + 1) for k in range(len(short))]
    tail = os.path.commonprefix([n[::-1] for n in short])[::-1]  # a shared suffix such as "_joint"
    cut = len(tail) if tail.startswith("_") and all(len(n) > len(tail) for n in short) else 0
    return numbers, numbers, [f"{k + 1} {n[: len(n) - cut]}" for k, n in enumerate(short)]


def _at(row: int, col: int, n: int) -> list[float]:
    return [col * (n + GAP), row * (n + GAP), 0.0]


def _left(names) -> tuple[float, float]:
    """x of the row labels' and the row titles' centres (labels are centred on their point; a character
    is ~0.65 cell wide at the size the panels open at)."""
    width = max(len(t) for t in axis_labels(names)[0])
    x_labels = -(0.5 + 0.35 * width)
    return x_labels, 2 * x_labels - 4.0


def _legend_width(names) -> float:
    legend = axis_labels(names)[2]
    return 0.7 * max(map(len, legend)) + 1.0 if legend else 0.0


def panel_bounds(names, rows: int, cols: int) -> rrb.VisualBounds2D:
    """The panel's extent (row titles to colour-bar values), so it opens filling its view."""
    n = len(names)
    bottom = max(rows * (n + GAP) + 4.6, LEGEND_LINE * n + 1.0 if axis_labels(names)[2] else 0.0)
    return rrb.VisualBounds2D(x_range=[_left(names)[1] - 3.0, cols * (n + GAP) + 1.5 + _legend_width(names)],
                              y_range=[-1.6, bottom])


def log_panel_layout(rec: rr.RecordingStream, path: str, names, row_titles: list[str], heads: int) -> None:
    """Static part of a panel: every matrix's place, the heads' names over the top row (in head h's colour),
    each row's title at its left, joint names on the axes, and the colour bar's place under the grid."""
    n, rows = len(names), len(row_titles)
    row_labels, col_labels, legend = axis_labels(names)
    x_labels, x_titles = _left(names)
    for r in range(rows):
        for c in range(heads):
            rec.log(f"{path}/r{r}c{c}", rr.Transform3D(translation=_at(r, c, n)), static=True)
        y0 = _at(r, 0, n)[1]
        rec.log(f"{path}/labels/i{r}", rr.Points2D([[x_labels, y0 + i + 0.5] for i in range(n)], labels=row_labels,
                                                   radii=0.0, colors=TEXT), static=True)
    rec.log(f"{path}/labels/rows", rr.Points2D([[x_titles, _at(r, 0, n)[1] + n / 2] for r in range(rows)],
                                               labels=row_titles, radii=0.0, colors=TEXT), static=True)
    bottom = _at(rows - 1, 0, n)[1] + n + 0.5
    rec.log(f"{path}/labels/j", rr.Points2D([[_at(0, c, n)[0] + j + 0.5, bottom] for c in range(heads)
                                             for j in range(n)], labels=col_labels * heads, radii=0.0, colors=TEXT),
            static=True)
    rec.log(f"{path}/labels/heads", rr.Points2D([[_at(0, c, n)[0] + n / 2, -0.8] for c in range(heads)],
                                                labels=[f"head {c}" for c in range(heads)], radii=0.0,
                                                colors=[head_color(c) for c in range(heads)]), static=True)
    width = heads * (n + GAP) - GAP
    rec.log(f"{path}/scale", rr.Transform3D(translation=[0, bottom + 1.9, 0], scale=[width / BAR_CELLS, 0.6, 1]),
            static=True)
    if legend:  # joint k's name, right of the grid, a line per joint (labels are centred on their point)
        x = width + 0.5 + _legend_width(names) / 2
        rec.log(f"{path}/labels/legend", rr.Points2D([[x, LEGEND_LINE * (i + 0.5)] for i in range(n)], labels=legend,
                                                     radii=0.0, colors=TEXT), static=True)


def log_panel_values(rec: rr.RecordingStream, path: str, mats: list[list[np.ndarray]], lo: float, hi: float,
                     colormap: str, static: bool = False) -> None:
    """The matrices ``mats[row][col]`` on the range [lo, hi] (shared by all of them), and the colour bar."""
    n = mats[0][0].shape[0]
    for r, row in enumerate(mats):
        for c, m in enumerate(row):
            rec.log(f"{path}/r{r}c{c}", rr.DepthImage(np.asarray(m, np.float32), meter=1.0, colormap=colormap,
                                                      depth_range=[lo, hi]), static=static)
    bar = np.linspace(lo, hi, BAR_CELLS, dtype=np.float32)[None, :]
    rec.log(f"{path}/scale", rr.DepthImage(bar, meter=1.0, colormap=colormap, depth_range=[lo, hi]), static=static)
    y = _at(len(mats) - 1, 0, n)[1] + n + 3.6
    width = len(mats[0]) * (n + GAP) - GAP
    rec.log(f"{path}/labels/scale", rr.Points2D([[0, y], [width / 2, y], [width, y]],
                                                labels=[f"{lo:+.2f}", f"{(lo + hi) / 2:+.2f}", f"{hi:+.2f}"],
                                                radii=0.0, colors=TEXT), static=static)


# --- the two panels the recordings use ----------------------------------------------------------------
BIAS_ROWS = ("B_h", "α_h P", "tanh Δ_h")
ATTENTION_ROWS = ("attention",)


def bias_panel(layer: int, names, heads: int) -> rrb.Spatial2DView:
    return rrb.Spatial2DView(origin=f"bias_panel/layer{layer}", name=f"layer {layer}: B_h = α_h P + tanh Δ_h, one scale",
                             visual_bounds=panel_bounds(names, len(BIAS_ROWS), heads))


def attention_panel(layer: int, names, heads: int) -> rrb.Spatial2DView:
    return rrb.Spatial2DView(origin=f"attention_panel/layer{layer}", name=f"layer {layer}: attention, row i → column j",
                             visual_bounds=panel_bounds(names, len(ATTENTION_ROWS), heads))
