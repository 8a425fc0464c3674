"""method §1 chain extraction: against Pinocchio (an independent implementation) and on synthetic arms."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import robots
from structprior import extract_chain
from tests.conftest import urdf_text


@pytest.mark.parametrize("name", robots.names())
def test_link_lengths_match_pinocchio(name):
    spec = robots.get(name)
    chain = extract_chain(spec.urdf, ee=spec.ee, base=spec.base, q=spec.home)
    model = pin.buildModelFromUrdf(str(spec.urdf))
    data = model.createData()
    q = pin.neutral(model)
    for jname, qi in zip(chain.names, spec.home):
        q[model.joints[model.getJointId(jname)].idx_q] = qi
    pin.framesForwardKinematics(model, data, q)
    pts = [data.oMi[model.getJointId(n)].translation for n in chain.names]
    pts.append(data.oMf[model.getFrameId(spec.ee)].translation)
    base = data.oMf[model.getFrameId(spec.base)]
    pts = np.array([base.actInv(p) for p in pts])
    ref = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert np.allclose(chain.link_lengths, ref, atol=1e-9, rtol=0)
    assert np.allclose(chain.origins, pts, atol=1e-9, rtol=0)


def test_any_serial_arm_with_prismatic_and_fixed(write_urdf):
    text = urdf_text(
        [
            ("j1", "revolute", "base", "a", "0 0 0.1"),
            ("fix", "fixed", "a", "b", "0 0 0.3"),
            ("j2", "prismatic", "b", "c", "0.2 0 0"),
            ("j3", "continuous", "c", "tip", "0 0 0.4"),
        ]
    )
    chain = extract_chain(write_urdf(text))
    assert chain.names == ("j1", "j2", "j3") and chain.base == "base" and chain.ee == "tip"
    assert np.allclose(chain.link_lengths, [np.hypot(0.3, 0.2), 0.4, 0.0])
    assert np.allclose(chain.ranges_deg, [np.degrees(1.0), np.degrees(1.0), 180.0])


def test_mimic_joints_are_not_nodes():
    spec = robots.get("panda")
    chain = extract_chain(spec.urdf, ee="panda_rightfinger")  # finger_joint2 mimics finger_joint1
    assert chain.n == 7 and "panda_finger_joint2" not in chain.names


def test_default_ee_is_deepest_single_leaf():
    chain = extract_chain(robots.get("iiwa").urdf)
    assert chain.ee == "lbr_iiwa_link_7" and chain.base == "lbr_iiwa_link_0"


def test_pinocchio_arm_takes_angles_for_continuous_joints(write_urdf):
    """Pinocchio stores a continuous joint as (cos, sin); PinocchioArm still takes one angle per joint."""
    import numpy as np
    from conftest import urdf_text

    from structprior.kinematics import PinocchioArm

    joints = [
        ("j1", "{t}", "base", "l1", "0 0 0.1"),
        ("j2", "{t}", "l1", "l2", "0.3 0 0"),
        ("tip", "fixed", "l2", "ee", "0.2 0 0"),
    ]
    arms = {}
    for t in ("revolute", "continuous"):
        path = write_urdf(urdf_text([(n, ty.format(t=t), p, c, xyz) for n, ty, p, c, xyz in joints]), f"{t}.urdf")
        arms[t] = PinocchioArm(path, extract_chain(path))
    q = np.array([0.7, -0.4])
    assert np.allclose(arms["continuous"].fk(q), arms["revolute"].fk(q), atol=1e-12)
    assert np.allclose(arms["continuous"].jacobian(q), arms["revolute"].jacobian(q), atol=1e-12)


def test_long_serial_chain_is_linear(write_urdf):
    """Issue 10, class 2: 2000 joints took minutes (yourdfpy re-multiplied the path per frame)."""
    import time

    n = 2000
    path = write_urdf(urdf_text([(f"j{i}", "revolute", f"l{i}", f"l{i + 1}", "0 0 0.1") for i in range(n)]))
    t0 = time.perf_counter()
    chain = extract_chain(path)
    assert time.perf_counter() - t0 < 5.0
    assert chain.n == n and np.allclose(chain.origins[:, 2], 0.1 * np.append(np.arange(1, n + 1), n))  # ee = last child


@pytest.mark.parametrize(
    "joints,ee,words",
    [
        (
            [
                ("j1", "revolute", "base", "a", "0 0 1"),
                ("ja", "revolute", "b", "a2", "0 0 1"),
                ("jb", "revolute", "a2", "b", "0 0 1"),
            ],
            "a2",
            ["cycle"],
        ),
        (
            [
                ("j1", "revolute", "base", "a", "0 0 1"),
                ("j2", "revolute", "a", "b", "0 0 1"),
                ("j3", "revolute", "base", "b", "0 0 1"),
            ],
            None,
            ["'b' has two parents", "j2", "j3"],
        ),
        ([("j1", "revolute", "base", "a", "0 0 1"), ("j1", "revolute", "a", "b", "0 0 1")], None, ["joint 'j1' twice"]),
        ([("j1", "revolute", "base", "a", "nan 0 1"), ("j2", "revolute", "a", "b", "0 0 1")], None, ["j1", "xyz"]),
    ],
)
def test_broken_trees_are_named(write_urdf, joints, ee, words):
    from structprior import StructPriorError

    with pytest.raises(StructPriorError) as exc:
        extract_chain(write_urdf(urdf_text(joints)), ee=ee)
    assert all(w in str(exc.value) for w in words), str(exc.value)


def test_zero_axis_and_immovable_joint_are_refused(write_urdf):
    from structprior import StructPriorError

    text = urdf_text([("j1", "revolute", "base", "a", "0 0 0.3"), ("j2", "revolute", "a", "b", "0 0 0.3")])
    with pytest.raises(StructPriorError, match="j1.*zero <axis"):
        extract_chain(write_urdf(text.replace('<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>', 1)))
    with pytest.raises(StructPriorError, match="j1.*cannot move"):
        extract_chain(write_urdf(text.replace('lower="-1" upper="1"', 'lower="0.2" upper="0.2"', 1)))
