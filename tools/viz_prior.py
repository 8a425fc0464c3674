"""The prior's recording (``structprior build --rerun PRIOR.rrd``): the robot at the prior's pose
``q_ref`` with the chain's joint origins and links drawn on it; D, C, S and P side by side as
labelled heatmaps on one colour scale (and as raw tensors in a second tab); the joint table and w.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

import robots
from structprior.prior import StructuralPrior
from tools.common import resolve_robot
from tools.viz import (
    COLORS,
    MATRICES,
    heatmap_png,
    log_matrix,
    log_pose,
    log_urdf,
    matrix_view,
    open_recording,
    robot_view,
)


def prior_blueprint(prior: StructuralPrior) -> rrb.Blueprint:
    heat = [rrb.Spatial2DView(origin=f"prior/heatmap/{k}", name=f"{k}: {t}") for k, t in MATRICES.items()]
    raw = [matrix_view(f"prior/{k}", f"{k} (tensor)") for k in MATRICES]
    return rrb.Blueprint(
        rrb.Horizontal(
            robot_view("robot and chain at q_ref", prior.workspace_scale, ["+ /**", "- /prior/**"]),
            rrb.Vertical(
                rrb.Tabs(rrb.Grid(*heat, name="heatmaps"), rrb.Grid(*raw, name="tensors")),
                rrb.Horizontal(
                    rrb.TextDocumentView(origin="prior/joints", name="joints"),
                    rrb.BarChartView(origin="prior/w", name="node weights w"),
                ),
                row_shares=[5, 2],  # the joint table shows every joint of a 7-joint arm
            ),
            column_shares=[2, 3],
        ),
        rrb.TimePanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
    )


def log_prior_recording(prior: StructuralPrior, path: str | Path) -> None:
    """`structprior build ... --rerun PRIOR.rrd`."""
    rec = open_recording(path, "prior", prior_blueprint(prior))
    names = prior.joint_names
    rec.log("prior/joints", rr.TextDocument(_joint_table(prior), media_type="text/markdown"), static=True)
    vmax = max(float(np.abs(getattr(prior, k)).max()) for k in MATRICES) or 1.0
    for key, title in MATRICES.items():
        m = getattr(prior, key)
        log_matrix(rec, f"prior/{key}", m, vmax, static=True)
        png = heatmap_png(m, names, f"{key}: {title}", vmax)
        rec.log(f"prior/heatmap/{key}", rr.EncodedImage(contents=png, media_type="image/png"), static=True)
    rec.log("prior/w", rr.BarChart(prior.w, abscissa=np.arange(1, prior.n + 1)), static=True)  # joints 1…n, as in the table
    urdf = Path(prior.source.get("urdf", ""))
    frame = prior.source.get("base") or "world"
    if urdf.is_file():
        spec, _ = resolve_robot(str(urdf))  # the registry's spec when the URDF is a registered robot's
        # translucent: the chain runs through the links' insides
        tree = log_urdf(rec, urdf, spec.package_dirs if spec else robots.find_package_dirs(urdf), see_through="chain")
        # the chain was measured at q_ref: show the arm there
        log_pose(rec, tree, names, prior.source.get("q_ref", np.zeros(prior.n)))
    origins = prior.origins
    on_base = rr.CoordinateFrame(frame)
    rec.log("chain/joint_origins", rr.Points3D(origins[:-1], labels=list(names), radii=0.02,
                                               colors=COLORS["chain"]), on_base, static=True)
    rec.log("chain/ee", rr.Points3D(origins[-1:], labels=[prior.source.get("ee", "ee")], radii=0.02),
            on_base, static=True)
    rec.log("chain/links", rr.LineStrips3D([origins], radii=0.008, colors=COLORS["chain"]), on_base, static=True)
    rec.flush()
    del rec


def _joint_table(prior: StructuralPrior) -> str:
    rows = [
        f"| {i + 1} | {n} | {prior.joint_types[i]} | {prior.r[i]:.1f} | {prior.l[i] * 1000:.1f} | {prior.w[i]:.2f} |"
        for i, n in enumerate(prior.joint_names)
    ]
    return "| # | joint | type | r ° | l mm | w |\n|---|---|---|---|---|---|\n" + "\n".join(rows)
