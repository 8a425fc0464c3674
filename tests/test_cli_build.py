"""`structprior build/show` on good and bad input: each bad input is exit code 2 and one line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from structprior import StructuralPrior
from tests.conftest import urdf_text
from tools.structprior_cli import main

ROOT = Path(__file__).resolve().parents[1]


def run(argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("robot", ["robots/iiwa7.urdf", "panda", "ur5"])
def test_build_works(robot, tmp_path, capsys):
    out = tmp_path / "p.json"
    code, stdout, _ = run(["build", str(ROOT / robot) if "/" in robot else robot, "--out", str(out)], capsys)
    assert code == 0
    prior = StructuralPrior.load(out)
    assert "P = C − D + S" in stdout and prior.joint_names[0] in stdout
    if robot == "ur5":
        assert (prior.S == 0).all()


def test_build_json_and_show(tmp_path, capsys):
    out = tmp_path / "p.json"
    code, stdout, _ = run(["build", "iiwa", "--preset", "paper", "--json", "--out", str(out)], capsys)
    assert code == 0 and json.loads(stdout)["source"]["preset"] == "paper"
    code, stdout, _ = run(["show", str(out)], capsys)
    assert code == 0 and "lbr_iiwa_joint_7" in stdout and "132.9" in stdout


def _bad(capsys, argv, pattern):
    code, _, err = run(argv, capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err
    assert pattern in lines[0], lines[0]


def test_missing_file(capsys, tmp_path):
    _bad(capsys, ["build", str(tmp_path / "none.urdf")], "not found")


def test_unknown_robot_name(capsys):
    _bad(capsys, ["build", "kukka"], "iiwa, panda, ur5")


def test_not_xml(capsys, write_urdf):
    _bad(capsys, ["build", str(write_urdf("this is not < xml"))], "not well-formed XML")


def test_not_a_urdf(capsys, write_urdf):
    _bad(capsys, ["build", str(write_urdf("<?xml version='1.0'?><sdf><model/></sdf>"))], "not a URDF")


def test_no_actuated_joints(capsys, write_urdf):
    p = write_urdf(urdf_text([("f", "fixed", "base", "tip", "0 0 1")]))
    _bad(capsys, ["build", str(p)], "no actuated joints")


def test_tie_lists_candidates(capsys, write_urdf):
    p = write_urdf(
        urdf_text(
            [
                ("j1", "revolute", "base", "a", "0 0 0.3"),
                ("jl", "revolute", "a", "left", "0 0.1 0.1"),
                ("jr", "revolute", "a", "right", "0 -0.1 0.1"),
            ]
        )
    )
    _bad(capsys, ["build", str(p)], "candidates: left, right")


def test_ee_and_base_checks(capsys, write_urdf):
    p = write_urdf(urdf_text([("j1", "revolute", "base", "a", "0 0 0.3"), ("j2", "revolute", "a", "b", "0 0 0.3")]))
    _bad(capsys, ["build", str(p), "--ee", "nope"], "--ee link 'nope' is not in")
    _bad(capsys, ["build", str(p), "--base", "nope"], "--base link 'nope' is not in")
    _bad(capsys, ["build", str(p), "--base", "b", "--ee", "a"], "not connected")


def test_floating_joint_on_chain(capsys, write_urdf):
    p = write_urdf(urdf_text([("fl", "floating", "base", "a", "0 0 0"), ("j2", "revolute", "a", "b", "0 0 0.3")]))
    _bad(capsys, ["build", str(p)], "floating")
    p = write_urdf(urdf_text([("pl", "planar", "base", "a", "0 0 0"), ("j2", "revolute", "a", "b", "0 0 0.3")]))
    _bad(capsys, ["build", str(p)], "planar")


def test_zero_length_chain(capsys, write_urdf):
    p = write_urdf(urdf_text([("j1", "revolute", "base", "a", "0 0 0"), ("j2", "revolute", "a", "b", "0 0 0")]))
    _bad(capsys, ["build", str(p)], "zero length")


def test_xxe_is_refused(capsys, write_urdf, tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("TOPSECRET")
    text = (
        f'<?xml version="1.0"?><!DOCTYPE robot [<!ENTITY x SYSTEM "file://{secret}">]>'
        '<robot name="&x;"><link name="base"/></robot>'
    )
    code, stdout, err = run(["build", str(write_urdf(text))], capsys)
    assert code == 2 and "DOCTYPE" in err and "TOPSECRET" not in stdout + err


def test_entity_bomb_is_refused(capsys, write_urdf):
    ents = '<!ENTITY a "aaaaaaaaaa">' + "".join(
        f'<!ENTITY {chr(98 + i)} "{("&" + chr(97 + i) + ";") * 10}">' for i in range(8)
    )
    text = f'<?xml version="1.0"?><!DOCTYPE robot [{ents}]><robot name="&i;"><link name="base"/></robot>'
    _bad(capsys, ["build", str(write_urdf(text))], "DOCTYPE")


def test_console_script_exit_code(tmp_path):
    """The installed entry point, as a user types it: exit code 2 and no traceback."""
    r = subprocess.run(
        [sys.executable, "-m", "tools.structprior_cli", "build", str(tmp_path / "x.urdf")],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr and "not found" in r.stderr


def test_outputs_checked_before_any_work(capsys, write_urdf, tmp_path):
    p = write_urdf(urdf_text([("j1", "revolute", "base", "a", "0 0 0.3"), ("j2", "revolute", "a", "b", "0 0 0.3")]))
    before = p.read_bytes()
    _bad(capsys, ["build", str(p), "--out", str(p)], "input")
    _bad(capsys, ["build", str(p), "--out", str(tmp_path / "x"), "--rerun", str(tmp_path / "x")], "--rerun")
    _bad(capsys, ["build", str(p), "--out", str(tmp_path)], "directory")
    assert p.read_bytes() == before and not (tmp_path / "x").exists()


def test_names_are_escaped_and_comments_may_mention_entities(capsys, write_urdf):
    text = urdf_text([("j1", "revolute", "base", "a", "0 0 0.3"), ("j2", "revolute", "a", "b", "0 0 0.3")])
    text = text.replace('name="j1"', 'name="j1&#10;forged line\u009b2J"')
    text = text.replace("<robot", '<!-- an <!ENTITY x "y"> in a comment is no DOCTYPE -->\n<robot')
    code, stdout, _ = run(["build", str(write_urdf(text)), "--out", str(write_urdf("", "p.json"))], capsys)
    assert code == 0 and "j1\\nforged line\\x9b2J" in stdout and "\u009b" not in stdout
