"""robots.dh: real arms written from their published DH tables (issue 29's arms no set contains)."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import robots
from robots.auto import derive_spec
from robots.dh import ARMS, DHLink, dh_forward, dh_urdf, write_dh_arms
from robots.similarity import NEAR_DUPLICATE, describe, distance

DH_DIR = Path(robots.__file__).resolve().parent / "dh_arms"


@pytest.mark.parametrize("name", list(ARMS))
def test_the_urdf_moves_its_tool_as_the_dh_table_says(name):
    # a wrong order of Rz/Tz/Tx/Rx, a lost offset or flip, or an origin one link off moves the tool
    rows = ARMS[name][0]
    model = pin.buildModelFromXML(dh_urdf(name, rows))
    data, frame = model.createData(), model.getFrameId("tool0")
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = rng.uniform(-2.0, 2.0, model.nq)
        pin.framesForwardKinematics(model, data, q)
        assert np.allclose(data.oMf[frame].homogeneous, dh_forward(rows, q), atol=1e-5)


def test_a_flipped_joint_turns_the_other_way_and_an_offset_shifts_it():
    row = DHLink(d=0.0, a=1.0, alpha=0.0, lower=-1.0, upper=1.0)
    assert np.allclose(dh_forward((row,), [0.3])[:3, 3], [np.cos(0.3), np.sin(0.3), 0.0])
    flipped = DHLink(d=0.0, a=1.0, alpha=0.0, lower=-1.0, upper=1.0, offset=0.5, flip=True)
    assert np.allclose(dh_forward((flipped,), [0.3])[:3, 3], [np.cos(0.2), np.sin(0.2), 0.0])


def test_the_committed_files_are_the_tables(tmp_path):
    written = write_dh_arms(tmp_path)
    assert [p.stem for p in written] == list(ARMS)
    for p in written:
        assert (DH_DIR / p.name).read_text() == p.read_text(), f"robots/dh_arms/{p.name}: run python -m robots.dh robots/dh_arms"


@cache
def _registered(name: str):
    return describe(robots.get(name) if name in robots.names() else robots.example_arm(name))


@pytest.mark.parametrize("name", list(ARMS))
def test_each_becomes_a_task_and_is_no_near_duplicate_of_any_set_arm(name):
    spec = derive_spec(DH_DIR / f"{name}.urdf", ee="tool0", name=name)
    assert len(spec.home) == len(ARMS[name][0])
    mine = describe(spec)
    arms = [a for s in robots.ARM_SETS.values() for a in s]
    nearest = min(distance(mine, _registered(a)) for a in arms)
    assert nearest > NEAR_DUPLICATE, (name, nearest)


def test_the_puma_is_where_the_textbook_puts_it():
    # Corke, Robotics, Vision and Control: p560.fkine(qz) has t = (0.4521, −0.1500, 0.4318) from the
    # shoulder; the toolbox's current model adds its 0.672 m base (d1)
    assert np.allclose(dh_forward(ARMS["puma560"][0], [0.0] * 6)[:3, 3], [0.4521, -0.15005, 0.4318 + 0.672], atol=1e-4)


def test_the_writer_refuses_a_file_for_a_folder_and_writes_through_no_link(tmp_path, capsys):
    from robots.dh import main

    afile = tmp_path / "afile"
    afile.write_text("keep")
    assert main([str(afile)]) == 2 and afile.read_text() == "keep"
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot create" in err and "Traceback" not in err
    out, target = tmp_path / "arms", tmp_path / "target.txt"
    out.mkdir()
    target.write_text("keep")
    (out / "kr5.urdf").symlink_to(target)
    assert main([str(out)]) == 2 and target.read_text() == "keep" and not (out / "puma560.urdf").exists()
    assert "not a regular file" in capsys.readouterr().err
