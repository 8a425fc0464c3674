"""The arm sets of the evidence (issue 26): disjoint, and no arm of one set a near-duplicate of an
arm of another (robots.similarity), so a validation or test arm is never a training arm in disguise."""

from __future__ import annotations

import itertools
from functools import cache

import numpy as np
import pytest

import robots
from robots.similarity import NEAR_DUPLICATE, describe, distance


@cache
def descriptor(name: str):
    return describe(robots.get(name) if name in robots.names() else robots.example_arm(name))


def test_the_sets_are_disjoint_and_name_known_arms():
    arms = [a for s in robots.ARM_SETS.values() for a in s]
    assert len(arms) == len(set(arms))
    known = set(robots.names()) | set(robots.EXAMPLE_ARMS)
    assert set(arms) <= known
    assert set(robots.TRAIN_ARMS) <= set(robots.ARM_SETS["train"])
    assert robots.arm_set("kinova_j2s6s200") == "test" and robots.arm_set("no_such_arm") is None


def test_no_arm_is_a_near_duplicate_of_an_arm_in_another_set():
    close = []
    for (sa, arms_a), (sb, arms_b) in itertools.combinations(robots.ARM_SETS.items(), 2):
        for a, b in itertools.product(arms_a, arms_b):
            d = distance(descriptor(a), descriptor(b))
            if d < NEAR_DUPLICATE:
                close.append(f"{a} ({sa}) ~ {b} ({sb}): {d:.3f}")
    assert not close, f"near-duplicates across sets (threshold {NEAR_DUPLICATE}): {close}"


def test_a_scaled_copy_is_at_distance_zero_and_a_different_design_is_not(tmp_path):
    """The measure normalises reach: UR5's URDF with every joint origin ×2 is the same arm (its spec
    derived afresh, home pose and all); iiwa is not UR5."""
    from lxml import etree

    ur5 = robots.get("ur5")
    tree = etree.parse(str(ur5.urdf))
    for origin in tree.iter("origin"):
        if origin.getparent().tag == "joint" and origin.get("xyz"):
            origin.set("xyz", " ".join(str(2 * float(v)) for v in origin.get("xyz").split()))
    for mesh in tree.iter("mesh"):  # the meshes are not read here; keep them out of the copy
        mesh.getparent().getparent().getparent().remove(mesh.getparent().getparent())
    big = tmp_path / "ur5_x2.urdf"
    tree.write(str(big))
    scaled = describe(robots.derive_spec(big, base=ur5.base, ee=ur5.ee, name="ur5_x2"))
    assert distance(descriptor("ur5"), scaled) == pytest.approx(0.0, abs=1e-9)
    assert distance(descriptor("ur5"), descriptor("iiwa")) > 2 * NEAR_DUPLICATE
    assert distance(descriptor("ur5"), descriptor("ur10")) < NEAR_DUPLICATE / 2  # UR5's scaled relative


def test_the_descriptor_reads_the_axis_pattern():
    """iiwa's consecutive axes are all perpendicular; UR5's shoulder–elbow–wrist-1 are parallel."""
    assert np.allclose(descriptor("iiwa").axes, 0.0, atol=1e-6)
    ur5 = descriptor("ur5").axes
    assert ur5.max() == pytest.approx(1.0, abs=1e-6) and ur5.min() == pytest.approx(0.0, abs=1e-6)


def test_evaluating_on_a_test_arm_is_logged(tmp_path, monkeypatch, capsys):
    """A test arm is spent by looking at it: `evaluate dls --robot TEST_ARM` appends the use to the log."""
    import json

    import tools.common
    from tools.evaluate import main as evaluate_main

    log = tmp_path / "test_log.jsonl"
    monkeypatch.setattr(tools.common, "TEST_LOG", log)
    assert evaluate_main(["dls", "--robot", "so101", "--episodes", "1"]) == 0 and not log.exists()  # validation
    assert evaluate_main(["dls", "--robot", "kinova_j2s6s200", "--episodes", "1"]) == 0
    row = json.loads(log.read_text())
    assert row["test_arms"] == ["kinova_j2s6s200"] and row["targets"] == "validation"
    assert row["command"][:2] == ["evaluate", "dls"]


def test_recipe_c_generated_arms_are_no_held_arm_in_disguise(tmp_path):
    """The generator's training arms (recipe C of benchmarks/procedural_recipe.sh, one arm seed) stay
    clear of every validation and test arm."""
    from robots.auto import derive_spec
    from robots.procedural import write_random_arms

    paths = write_random_arms(tmp_path, 12, seed=0, six_share=0.67, planar_share=1.0, reach=(0.6, 1.6))
    held = [*robots.VALIDATION_ARMS, *robots.TEST_ARMS]
    close = [(p.stem, n) for p in paths for n in held
             if distance(describe(derive_spec(p, ee="tool0")), descriptor(n)) < NEAR_DUPLICATE]  # fmt: skip
    assert not close
