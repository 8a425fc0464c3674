"""Rerun recordings, read back with rerun-sdk's own reader: what the viewer needs to show them.

Each kind of recording must carry a default blueprint with the expected views, put every 3-D
entity in a frame of the robot (else the viewer draws nothing: "no transform path"), and log what
should animate on the timeline the blueprint opens on.
"""

from __future__ import annotations

import numpy as np
import pytest
import rerun.urdf as rru
import torch
from conftest import quick_train as train_main

import robots
from structprior import StructuralPrior
from tools.structprior_cli import main as sp_main
from tools.viz_read import (
    columns,
    depth_images,
    frames,
    labels,
    read_blueprint,
    read_recording,
    sequence_range,
    tensor_values,
)

SPATIAL = ("Points3D:positions", "LineStrips3D:strips", "Asset3D:blob", "Mesh3D:vertex_positions")


def _views(rrd) -> dict[str, dict]:
    return {v["origin"]: v for v in read_blueprint(rrd)["views"]}


def _text(batches: list) -> str:
    return "".join(str(v) for rb in batches if "TextDocument:text" in rb.schema.names
                   for v in rb.column("TextDocument:text").to_pylist())


def _positions(batches: list, col: str = "Points2D:positions") -> np.ndarray:
    """Every point (or strip vertex) an entity's rows hold, as an (n, d) array."""
    out = []
    for rb in batches:
        if col in rb.schema.names:
            for row in rb.column(col).to_pylist():
                for p in row or []:
                    out.extend(p if col.startswith("LineStrips") else [p])
    return np.array(out, dtype=float)


def _link_frames(spec: robots.RobotSpec) -> set[str]:
    tree = rru.UrdfTree.from_file_path(spec.urdf)
    return {j.child_link for j in tree.joints()} | {tree.root_link().name}


def assert_every_3d_entity_has_a_robot_frame(ents: dict, spec: robots.RobotSpec) -> None:
    links = _link_frames(spec)
    spatial = [e for e, b in ents.items() if columns(b) & set(SPATIAL)]
    assert spatial
    for e in spatial:
        fr = frames(ents[e])
        assert fr and fr <= links, f"{e} is in frames {fr or 'none'}, not in the robot's links"


def test_prior_recording(tmp_path, capsys):
    rrd = tmp_path / "p.rrd"
    assert sp_main(["build", "iiwa", "--out", str(tmp_path / "p.json"), "--rerun", str(rrd)]) == 0
    ents = read_recording(rrd)
    prior = StructuralPrior.load(tmp_path / "p.json")
    vmax = max(np.abs(getattr(prior, k)).max() for k in "DCSP")
    for key in ("D", "C", "S", "P"):
        (logged,) = tensor_values(ents[f"/prior/{key}"])
        assert np.allclose(logged, getattr(prior, key), atol=1e-12)
        assert "EncodedImage:blob" in columns(ents[f"/prior/heatmap/{key}"])  # a PNG, not a float image
        (rng,) = [r for rb in ents[f"/prior/{key}"] if "Tensor:value_range" in rb.schema.names
                  for r in rb.column("Tensor:value_range").to_pylist()]
        assert np.allclose(rng[0], [-vmax, vmax])  # one colour scale for all four
    assert {"/prior/w", "/chain/joint_origins", "/chain/links", "/prior/joints"} <= set(ents)
    assert any(p.startswith("/lbr_iiwa/visual_geometries/lbr_iiwa_link_7") for p in ents)  # the URDF model
    assert not any("collision" in p for p in ents)  # visual meshes only
    assert_every_3d_entity_has_a_robot_frame(ents, robots.get("iiwa"))
    views = _views(rrd)
    assert views["/"]["kind"] == "3D" and "- /prior/**" in views["/"]["contents"]
    for key in "DCSP":
        assert views[f"prior/heatmap/{key}"]["kind"] == "2D" and views[f"prior/{key}"]["kind"] == "Tensor"
    assert views["prior/joints"]["kind"] == "TextDocument" and views["prior/w"]["kind"] == "BarChart"


def test_prior_recording_shows_the_arm_at_q_ref(tmp_path, capsys):
    """The chain is measured at q_ref, so the meshes are posed there too, not at q = 0."""
    rrd = tmp_path / "p.rrd"
    assert sp_main(["build", "iiwa", "--out", str(tmp_path / "p.json"), "--rerun", str(rrd)]) == 0
    prior = StructuralPrior.load(tmp_path / "p.json")
    batches = read_recording(rrd)["/transforms"]
    quat = [r[0] for rb in batches for r in rb.column("Transform3D:quaternion").to_pylist()]
    child = [c[0] for rb in batches for c in rb.column("Transform3D:child_frame").to_pylist()]
    logged = dict(zip(child, quat))
    tree = rru.UrdfTree.from_file_path(robots.get("iiwa").urdf)
    moved = 0
    for name, q in zip(prior.joint_names, prior.source["q_ref"]):
        joint = tree.get_joint_by_name(name)
        want = joint.compute_transform(q, clamp=False).quaternion.as_arrow_array().to_pylist()[0]
        zero = joint.compute_transform(0.0, clamp=False).quaternion.as_arrow_array().to_pylist()[0]
        assert np.allclose(logged[joint.child_link], want, atol=1e-6)
        moved += not np.allclose(want, zero, atol=1e-6)
    assert moved == 3  # iiwa's q_ref bends joints 2, 4 and 6


def test_training_recording(tmp_path):
    run = tmp_path / "gt"
    args = ["--steps", "400", "--warmup", "200", "--batch-size", "16", "--eval-every", "200", "--eval-episodes", "1"]
    assert train_main(["--actor", "gt", "--device", "cpu", "--out", str(run), "--rerun", *args]) == 0
    rrd = run / "recording.rrd"
    ents = read_recording(rrd)
    for path in ("/train/return", "/train/critic_loss", "/eval/success/policy", "/eval/rmse/dls",
                 "/eval/max_deviation/policy", "/bias/layer1/alpha/head3"):
        assert path in ents, path
    from tools.evaluate import load_policy

    policy, _, _ = load_policy(str(run))
    with torch.no_grad():
        B = policy.actor.structural_biases().numpy()
    for layer in range(2):
        for h in range(4):
            logged = tensor_values(ents[f"/bias/layer{layer}/head{h}"])
            assert len(logged) == 3 and np.allclose(logged[-1], B[layer, h], atol=1e-6)  # start + 2 evaluations
            # its two parts apart, summing to it (issue 31): the prior's α_h P and the learned tanh Δ_h
            prior = tensor_values(ents[f"/bias/layer{layer}/prior/head{h}"])[-1]
            learned = tensor_values(ents[f"/bias/layer{layer}/learned/head{h}"])[-1]
            assert np.allclose(prior + learned, B[layer, h], atol=1e-6) and np.abs(learned).max() < 1
            assert f"/bias/layer{layer}/learned_rms/head{h}" in ents
    # each evaluation's rollout in its own subtree, on its own stretch of control_step
    r1, r2 = (sequence_range(ents[f"/rollouts/eval_{s:09d}/ee_path"], "control_step") for s in (200, 400))
    assert r1 == (0, 200) and r2 == (201, 401)
    # on `step` the newest evaluation's task shows (issue 31): its whole path at its step, target and
    # reference too, and its subtree is cleared there only when the next evaluation comes
    for s in (200, 400):
        sub = f"/rollouts/eval_{s:09d}"
        for part in ("ee_path", "target", "reference", "p_ref"):
            assert sequence_range(ents[f"{sub}/{part}"], "step") == (s, s), (sub, part)
    assert sequence_range(ents["/rollouts/eval_000000200"], "step") == (400, 400)  # cleared by the next
    assert sequence_range(ents["/rollouts/eval_000000400"], "step") is None  # the newest stays
    att = tensor_values(ents["/attention/layer0/head2"])
    assert len(att) == 400 and att[0].shape == (7, 7) and np.allclose(att[0].sum(-1), 1.0, atol=1e-5)
    assert_every_3d_entity_has_a_robot_frame(ents, robots.get("iiwa"))
    # the labelled panel per layer (issue 31): parts down (B_h, α_h P, tanh Δ_h), heads across, one range
    for layer in range(2):
        panel = f"/bias_panel/layer{layer}"
        for h in range(4):
            shown = [depth_images(ents[f"{panel}/r{r}c{h}"])[-1] for r in range(3)]
            assert len(depth_images(ents[f"{panel}/r0c{h}"])) == 3  # start + 2 evaluations, on `step`
            assert np.allclose(shown[0][0], B[layer, h], atol=1e-6)
            assert np.allclose(shown[1][0] + shown[2][0], B[layer, h], atol=1e-5)
            assert {rng for _, rng in shown} == {shown[0][1]} and shown[0][1][0] == -shown[0][1][1]
        assert labels(ents[f"{panel}/labels/i0"]) == [str(k) for k in range(1, 8)]  # iiwa joints 1…7
        assert labels(ents[f"{panel}/labels/rows"]) == ["B_h", "α_h P", "tanh Δ_h"]
        assert labels(ents[f"{panel}/labels/heads"]) == [f"head {h}" for h in range(4)]
    ranges = {depth_images(ents[f"/bias_panel/layer{layer}/r0c0"])[-1][1] for layer in range(2)}
    assert len(ranges) == 1  # both layers on one scale
    bp = read_blueprint(rrd)
    assert bp["timeline"] == "step"
    assert "Tabs" not in bp["containers"] and "Grid" in bp["containers"]  # every view in sight, no click needed
    views = {v["origin"]: v for v in bp["views"]}
    for origin in ("train/return", "train/critic_loss", "train/actor_loss", "eval/success", "eval/tracked",
                   "eval/rmse", "eval/max_deviation", "bias/layer0/alpha", "bias/layer1/learned_rms"):
        assert views[origin]["kind"] == "TimeSeries", origin
    for layer in range(2):
        assert views[f"bias_panel/layer{layer}"]["kind"] == "2D"
        assert views[f"bias_panel/layer{layer}"]["name"].startswith(f"layer {layer}: B_h")


@pytest.mark.parametrize("robot", robots.names())
def test_inspect_dls_every_robot(robot, tmp_path, capsys):
    out = tmp_path / f"{robot}.rrd"
    assert sp_main(["inspect", "dls", "--robot", robot, "--episodes", "2", "--out", str(out)]) == 0
    ents = read_recording(out)
    assert "/transforms" in ents and not any("attention" in p or "collision" in p for p in ents)
    assert any("visual_geometries" in p for p in ents)
    T = 200
    for e in range(2):  # each episode its own subtree and stretch of control_step; target from its first step
        assert sequence_range(ents[f"/episodes/episode_{e}/ee_path"], "control_step") == (e * (T + 1), e * (T + 1) + T)
        assert sequence_range(ents[f"/episodes/episode_{e}/target"], "control_step")[0] == e * (T + 1)
    assert sequence_range(ents["/transforms"], "control_step") == (0, 2 * (T + 1) - 1)
    assert_every_3d_entity_has_a_robot_frame(ents, robots.get(robot))
    bp = read_blueprint(out)
    assert bp["timeline"] == "control_step" and "Tabs" not in bp["containers"]
    assert any(v["kind"] == "3D" for v in bp["views"])


@pytest.mark.parametrize("robot", ["panda", "ur5"])
def test_inspect_saved_gt_policy_on_other_arms(robot, tmp_path, capsys):
    run = tmp_path / robot
    args = ["--steps", "200", "--warmup", "200", "--eval-every", "200", "--eval-episodes", "1"]
    assert train_main(["--robot", robot, "--actor", "gt", "--device", "cpu", "--out", str(run), *args]) == 0
    out = tmp_path / "i.rrd"
    assert sp_main(["inspect", str(run), "--out", str(out)]) == 0
    ents = read_recording(out)
    n = len(robots.get(robot).home)
    (att,) = {a.shape for a in tensor_values(ents["/attention/layer1/head3"])}
    assert att == (n, n) and "/bias/layer0/head0" in ents
    # a saved policy's biases are static: visible at every time, not only on log_time
    assert sequence_range(ents["/bias/layer0/head0"], "log_time") is None
    views = _views(out)
    for layer in range(2):  # attention over the biases, a labelled panel per layer
        assert views[f"attention_panel/layer{layer}"]["kind"] == views[f"bias_panel/layer{layer}"]["kind"] == "2D"
    maps = depth_images(ents["/attention_panel/layer1/r0c3"])
    assert len(maps) == 200 and all(np.allclose(m.sum(-1), 1.0, atol=1e-5) for m, _ in maps)
    top = max(float(m.max()) for h in range(4) for m, _ in depth_images(ents[f"/attention_panel/layer1/r0c{h}"]))
    assert {rng for _, rng in maps} == {(0.0, top)}  # one range per layer: [0, its largest weight in the episode]
    assert len(labels(ents["/attention_panel/layer0/labels/j"])) == 4 * n
    # Panda's and UR5's joint names are long: numbers on the axes, "k name" beside the grid
    legend = labels(ents["/bias_panel/layer0/labels/legend"])
    assert labels(ents["/bias_panel/layer0/labels/i0"]) == [str(k) for k in range(1, n + 1)]
    assert [x.split(" ", 1)[0] for x in legend] == [str(k) for k in range(1, n + 1)] and all(len(x) > 3 for x in legend)
    assert "| 0 |" in _text(ents["/metrics"])  # the episodes table
    for layer in range(2):  # every label and the colour bar's values inside the extent the panel opens at
        for panel in ("bias_panel", "attention_panel"):
            (x0, x1), (y0, y1) = views[f"{panel}/layer{layer}"]["bounds"].values()
            pts = np.vstack([_positions(b) for e, b in ents.items() if e.startswith(f"/{panel}/layer{layer}/labels")])
            assert ((pts[:, 0] > x0) & (pts[:, 0] < x1) & (pts[:, 1] > y0) & (pts[:, 1] < y1)).all(), panel
    # the camera frames the task: the base, the path and the target all within 35° of where it looks
    cam = views["/"]
    eye, look = np.array(cam["eye"]), np.array(cam["look"])
    path = np.vstack([_positions(ents["/episodes/episode_0/ee_path"], "LineStrips3D:strips"),
                      _positions(ents["/episodes/episode_0/target"], "Points3D:positions"), [[0.0, 0.0, 0.0]]])
    axis = (look - eye) / np.linalg.norm(look - eye)
    rays = (path - eye) / np.linalg.norm(path - eye, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip(rays @ axis, -1, 1))).max() < 35


def test_matrix_views_put_row_i_down_column_j_across(tmp_path, capsys):
    """Attention, B_h and the raw prior tensors all read like P's heatmap: i down (dim 0), j across (dim 1)."""
    out = tmp_path / "p.rrd"
    assert sp_main(["build", "iiwa", "--out", str(tmp_path / "p.json"), "--rerun", str(out)]) == 0
    tensor_views = [v for v in read_blueprint(out)["views"] if v["kind"] == "Tensor"]
    assert len(tensor_views) == 4 and all(v["slice"] == {"width": 1, "height": 0} for v in tensor_views)


def test_inspect_figure_of_the_biases(tmp_path, capsys):
    """`inspect RUN --figure F.png` (issue 31, item 5): P, α_h P, tanh Δ_h and the mean attention per layer and head."""
    from PIL import Image

    from tools.evaluate import load_policy
    from tools.viz_figure import biases_figure, mean_attention

    run = tmp_path / "gt"
    args = ["--steps", "200", "--warmup", "200", "--eval-every", "200", "--eval-episodes", "1"]
    assert train_main(["--actor", "gt", "--device", "cpu", "--out", str(run), *args]) == 0
    fig_path = tmp_path / "biases.png"
    assert sp_main(["inspect", str(run), "--episodes", "2", "--out", str(tmp_path / "i.rrd"),
                    "--figure", str(fig_path)]) == 0
    with Image.open(fig_path) as im:
        assert im.format == "PNG" and im.width > 1000 and im.height > 1000
    policy, _, _ = load_policy(str(run))
    from envs import TrackingEnv
    from envs.evaluation import run_episodes

    env = TrackingEnv(robots.get("iiwa"))
    episodes, names = run_episodes(env, policy, 2), env.chain.names
    env.close()
    att = mean_attention(policy.actor, episodes)
    assert len(att) == 2 and att[0].shape == (4, 7, 7) and np.allclose(att[1].sum(-1), 1.0, atol=1e-5)
    fig = biases_figure(policy.actor, names, att, "iiwa")
    titles = {ax.get_title() for ax in fig.axes}
    for layer in range(2):
        for h in range(4):
            alpha = float(policy.actor.biases[layer].alpha[h])
            assert f"L{layer} · head {h}: α_h P, α = {alpha:.2f}" in titles
            assert f"L{layer} · head {h}: mean attention" in titles
            assert any(t.startswith(f"L{layer} · head {h}: tanh Δ_h, RMS") for t in titles)
    assert "P (prior)" in titles


@pytest.mark.parametrize("argv, says", [
    (["inspect", "dls", "--figure", "F.png"], "has none"),
    (["inspect", "dls", "--figure", "F.txt"], "name a .png, .pdf, .svg file"),
    (["inspect", "dls", "--out", "same.png", "--figure", "same.png"], "one would overwrite the other"),
])
def test_inspect_figure_refusals(argv, says, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert sp_main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert not list(tmp_path.iterdir())  # nothing written


def _strip_points(batches: list) -> list[int]:
    """Number of points of every line strip logged to an entity."""
    out = []
    for rb in batches:
        for name in (n for n in rb.schema.names if n.endswith("LineStrips3D:strips")):
            for row in rb.column(name).to_pylist():
                out += [len(strip) for strip in row or []]
    return out


def test_inspect_draws_any_trajectory_and_the_preview_points(tmp_path, capsys):
    """A curved reference is drawn whole (T + 1 points, not the chord to the goal); a policy whose
    observation previews the path gets the K points ahead at every control step."""
    out = tmp_path / "eight.rrd"
    assert sp_main(["inspect", "dls", "--trajectory", "figure8", "--episodes", "1", "--out", str(out)]) == 0
    assert _strip_points(read_recording(out)["/episodes/episode_0/reference"]) == [201]
    run = tmp_path / "run"
    assert train_main(["--robot", "iiwa", "--task", "tracking", "--trajectory", "arc", "--set", "task.preview=2",
                        "--steps", "200", "--warmup", "100", "--eval-episodes", "1", "--device", "cpu",
                        "--out", str(run)]) == 0  # fmt: skip
    out = tmp_path / "gt.rrd"
    assert sp_main(["inspect", str(run), "--episodes", "1", "--out", str(out)]) == 0
    ents = read_recording(out)
    assert _strip_points(ents["/episodes/episode_0/reference"]) == [201]
    sizes = [len(r) for rb in ents["/episodes/episode_0/preview"] for n in rb.schema.names
             if n.endswith("Points3D:positions") for r in rb.column(n).to_pylist() if r]  # fmt: skip
    assert len(sizes) == 201 and set(sizes) == {2}
