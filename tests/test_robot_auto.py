"""robots.auto: any serial URDF becomes a RobotSpec (derive_spec, resolve, to_dict/from_dict)."""

from __future__ import annotations

import json
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import robots
from robots import RobotSpec, derive_spec, resolve
from robots.auto import HOME_SIGMA_MIN, sample_workspace, task_dim
from structprior.chain import extract_chain
from structprior.errors import StructPriorError
from structprior.kinematics import PinocchioArm
from structprior.prior import chain_reach
from tests.conftest import urdf_text

IIWA = robots.HERE / "iiwa7.urdf"


def _erd(rel: str) -> Path:
    p = robots.example_robot_data_share() / "example-robot-data" / "robots" / rel
    assert p.is_file(), p
    return p


ERD_ARMS = [("ur_description/urdf/ur5_robot.urdf", "tool0", 6), ("panda_description/urdf/panda.urdf", "panda_hand", 7)]


def _one_line(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert msg and "\n" not in msg
    return msg


@pytest.fixture(scope="module")
def iiwa() -> RobotSpec:
    return derive_spec(IIWA)


def _kin(spec: RobotSpec):
    chain = extract_chain(spec.urdf, ee=spec.ee, base=spec.base)
    return chain, PinocchioArm(spec.urdf, chain)


def _box_share(spec: RobotSpec, points: np.ndarray) -> float:
    lo, hi = np.array(spec.target_low), np.array(spec.target_high)
    return float(np.mean(np.all((points >= lo) & (points <= hi), axis=1)))


def test_iiwa_derived(iiwa):
    reg = robots.get("iiwa")
    chain, kin = _kin(iiwa)
    assert chain.n == 7 and len(iiwa.home) == 7
    assert (iiwa.name, iiwa.base, iiwa.ee) == ("iiwa7", reg.base, reg.ee)
    assert np.all(chain.lower <= iiwa.home) and np.all(np.array(iiwa.home) <= chain.upper)
    sv = kin.singular_values(np.array(iiwa.home))
    assert task_dim(kin, chain) == 3 and sv[2] >= HOME_SIGMA_MIN * chain_reach(chain)
    assert all(lo < hi for lo, hi in zip(iiwa.target_low, iiwa.target_high))
    assert _box_share(iiwa, sample_workspace(kin, chain)) > 0.05
    assert iiwa.velocity_bound == 1.5 and iiwa.workspace_scale is None
    assert iiwa.package_dirs == (robots.HERE,)
    _same_fk_as_yourdfpy(iiwa, kin)


def test_deterministic(iiwa):
    assert derive_spec(IIWA) == iiwa


@pytest.mark.parametrize("rel,ee,n", ERD_ARMS)
def test_example_robot_data_arms(rel, ee, n):
    spec = derive_spec(_erd(rel), ee=ee)
    chain, kin = _kin(spec)
    assert chain.n == n and spec.ee == ee
    assert _box_share(spec, sample_workspace(kin, chain)) > 0.05
    share = robots.example_robot_data_share()
    assert spec.package_dirs[0] == share and spec.package_dirs[-1] == spec.urdf.parent
    uris = re.findall(r'filename="package://([^"]+)"', spec.urdf.read_text())
    assert uris
    for rel_uri in uris:  # every package:// mesh exists under some derived package dir
        assert any((d / rel_uri).is_file() for d in spec.package_dirs), rel_uri


def test_pybullet_loads_derived_ur5():
    import pybullet

    spec = derive_spec(_erd(ERD_ARMS[0][0]), ee="tool0")
    c = pybullet.connect(pybullet.DIRECT)
    try:
        for d in spec.package_dirs:
            pybullet.setAdditionalSearchPath(str(d), physicsClientId=c)
        body = pybullet.loadURDF(str(spec.urdf), useFixedBase=True, physicsClientId=c)
        shapes = pybullet.getVisualShapeData(body, physicsClientId=c)
        meshes = [v[4].decode() for v in shapes if v[2] == pybullet.GEOM_MESH]
        links = {pybullet.getJointInfo(body, i, physicsClientId=c)[12].decode() for i in range(10)}
    finally:
        pybullet.disconnect(c)
    assert meshes and all(Path(m).is_file() for m in meshes)
    assert spec.ee in links and (spec.package_dirs[0] / "example-robot-data").is_dir()


def test_find_package_dirs(tmp_path):
    share = tmp_path / "share"
    (share / "pkg_a" / "meshes").mkdir(parents=True)
    (share / "pkg_a" / "urdf").mkdir()
    (share / "pkg_a" / "package.xml").write_text("<package/>")  # a real package: one the loaders may read
    text = urdf_text([("j1", "revolute", "b", "l1", "0 0 0.3"), ("j2", "revolute", "l1", "l2", "0.3 0 0")])
    meshes = (
        '<link name="l2"><visual><geometry><mesh filename="package://pkg_a/meshes/a.obj"/></geometry></visual>'
        '<visual><geometry><mesh filename="package://no_such_pkg_zq/m.obj"/></geometry></visual></link>'
    )
    urdf = share / "pkg_a" / "urdf" / "r.urdf"
    urdf.write_text(text.replace('<link name="l2"/>', meshes))
    assert robots.auto.find_package_dirs(urdf) == (share, urdf.parent)
    # an ancestor folder named in a URI is no package without package.xml: it must not open that tree
    urdf.write_text(
        text.replace('<link name="l2"/>', f'<link name="l2">{meshes.replace("pkg_a", tmp_path.name)}</link>')
    )
    assert robots.auto.find_package_dirs(urdf) == (urdf.parent,)


def test_overrides_applied(iiwa):
    home = robots.get("iiwa").home
    spec = derive_spec(IIWA, name="k", home=list(home), velocity_bound=1.0, target_high=[1, 1, 1], workspace_scale=2)
    assert (spec.name, spec.home, spec.velocity_bound, spec.workspace_scale) == ("k", home, 1.0, 2.0)
    assert spec.target_high == (1.0, 1.0, 1.0) and spec.target_low == iiwa.target_low  # the other corner derived


@pytest.mark.parametrize(
    "kw,word",
    [
        ({"home": (0.0,) * 6}, "home"),
        ({"home": (9.0,) * 7}, "home"),
        ({"home": "0000000"}, "home"),
        ({"target_low": (1, 1, 1), "target_high": (0, 2, 2)}, "target_low"),
        ({"target_low": (0, 0)}, "target_low"),
        ({"velocity_bound": 0}, "velocity_bound"),
        ({"velocity_bound": float("inf")}, "velocity_bound"),
        ({"workspace_scale": -1}, "workspace_scale"),
        ({"urdf": "x.urdf"}, "urdf"),
        ({"colour": "red"}, "colour"),
    ],
)
def test_overrides_validated(kw, word):
    with pytest.raises(StructPriorError) as exc:
        derive_spec(IIWA, **kw)
    assert word in _one_line(exc)


def test_dict_round_trip(iiwa):
    for spec in (iiwa, robots.get("iiwa"), robots.get("ur5")):
        d = json.loads(json.dumps(spec.to_dict()))
        assert isinstance(d["urdf"], str) and isinstance(d["home"], list)
        assert RobotSpec.from_dict(d) == spec


@pytest.mark.parametrize(
    "change,word",
    [
        ({"extra": 1}, "extra"),
        ({"home": [0.0, "a"]}, "home"),
        ({"target_high": [1.0, 1.0]}, "target_high"),
        ({"velocity_bound": True}, "velocity_bound"),
        ({"package_dirs": "/tmp"}, "package_dirs"),
    ],
)
def test_from_dict_validates(change, word):
    d = {**robots.get("iiwa").to_dict(), **change}
    with pytest.raises(StructPriorError) as exc:
        RobotSpec.from_dict(d)
    assert word in _one_line(exc)
    d = robots.get("iiwa").to_dict()
    del d["ee"]
    with pytest.raises(StructPriorError, match="ee"):
        RobotSpec.from_dict(d)


@pytest.mark.parametrize("name", robots.names())
def test_registered_specs_pass_check(name):
    assert robots.check_spec(robots.get(name)) == robots.get(name)


def test_resolve_registered():
    reg = robots.get("iiwa")
    assert resolve("iiwa") == reg
    assert resolve(str(IIWA)) == reg  # a registered robot's URDF keeps its tuned spec
    assert resolve("iiwa", velocity_bound=1.0) == replace(reg, velocity_bound=1.0)
    assert resolve("iiwa", ee=reg.ee) == reg
    with pytest.raises(StructPriorError, match="home"):
        resolve("panda", home=(0.0,) * 6)


def test_resolve_rederives_for_other_ee():
    reg = robots.get("iiwa")
    spec = resolve("iiwa", ee="lbr_iiwa_link_6")
    assert (spec.name, spec.ee, len(spec.home), spec.package_dirs) == ("iiwa", "lbr_iiwa_link_6", 6, reg.package_dirs)


def test_resolve_path_and_nonsense(tmp_path):
    text = urdf_text([("j1", "revolute", "b", "l1", "0 0 0.3"), ("j2", "revolute", "l1", "l2", "0.3 0 0")])
    urdf = tmp_path / "two.urdf"
    urdf.write_text(text)
    assert resolve(urdf, name="two_link") == derive_spec(urdf, name="two_link")
    with pytest.raises(StructPriorError) as exc:
        resolve("nonsense")
    assert _one_line(exc).startswith("'nonsense' is neither a URDF file nor a known robot (iiwa, panda, ur5, ur3,")


def test_planar_arm(write_urdf):
    """A planar 3R arm is rank 2 everywhere: it must still get a non-singular home and a box with z extent."""
    j = [("j1", "revolute", "b", "l1", "0 0 0"), ("j2", "revolute", "l1", "l2", "0.4 0 0")]
    j += [("j3", "revolute", "l2", "l3", "0.3 0 0"), ("tip", "fixed", "l3", "ee", "0.2 0 0")]
    spec = derive_spec(write_urdf(urdf_text(j)))
    chain, kin = _kin(spec)
    assert spec.ee == "ee" and task_dim(kin, chain) == 2
    assert kin.singular_values(np.array(spec.home))[1] >= HOME_SIGMA_MIN * chain_reach(chain)
    assert spec.target_high[2] - spec.target_low[2] >= 0.01 and _box_share(spec, sample_workspace(kin, chain)) > 0.05


def test_continuous_joints(write_urdf):
    j = [("j1", "continuous", "b", "l1", "0 0 0.2"), ("j2", "revolute", "l1", "l2", "0.4 0 0")]
    j += [("tip", "fixed", "l2", "ee", "0.3 0 0")]
    spec = derive_spec(write_urdf(urdf_text(j)))
    _, kin = _kin(spec)
    assert len(spec.home) == 2 and -np.pi <= spec.home[0] <= np.pi
    _same_fk_as_yourdfpy(spec, kin)


def _same_fk_as_yourdfpy(spec: RobotSpec, kin) -> None:
    """Pinocchio (used for the box) and yourdfpy (used by extract_chain) agree on the end-effector at home."""
    chain = extract_chain(spec.urdf, ee=spec.ee, base=spec.base, q=spec.home)
    np.testing.assert_allclose(kin.fk(np.array(spec.home)), chain.origins[-1], atol=1e-9)


@pytest.mark.parametrize(
    "joints,word",
    [
        ([("j", "fixed", "a", "b", "0 0 1")], "actuated"),
        ([("j", "revolute", "a", "b", "0 0 0")], "zero-length"),
    ],
)
def test_unusable_urdf(write_urdf, joints, word):
    with pytest.raises(StructPriorError) as exc:
        derive_spec(write_urdf(urdf_text(joints)))
    assert word in _one_line(exc)


def test_branching_needs_ee(write_urdf):
    j = [("j1", "revolute", "b", "l1", "0 0 0.3"), ("f1", "revolute", "l1", "t1", "0.2 0 0")]
    j += [("f2", "revolute", "l1", "t2", "-0.2 0 0")]
    with pytest.raises(StructPriorError) as exc:
        derive_spec(write_urdf(urdf_text(j)))
    assert "--ee" in _one_line(exc)
    assert derive_spec(write_urdf(urdf_text(j)), ee="t1").ee == "t1"
