"""benchmarks/results.py: a benchmark's table lands in its RESULTS.md block with the command that made it."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from results import recorded  # noqa: E402


def test_recorded_block_keeps_the_command_without_the_record_flag(tmp_path, monkeypatch, capfd):
    path = tmp_path / "RESULTS.md"
    path.write_text("# Results\n\n## x\n\n<!-- results:bench_x -->\nold\n<!-- /results:bench_x -->\n\nnotes stay\n")
    monkeypatch.setattr(sys, "argv", ["benchmarks/bench_x.py", "--out", "runs/x", "--record", "bench_x", "--fast"])
    with recorded("bench_x", True, path):
        print("row 1\nrow 2")
    text = path.read_text()
    assert "Command: `.venv/bin/python benchmarks/bench_x.py --out runs/x --fast`" in text
    assert "row 1\nrow 2" in text and "old" not in text and text.endswith("notes stay\n")
    assert "row 1" in capfd.readouterr().out  # the table is printed as well


def test_recorded_without_record_writes_nothing(tmp_path, monkeypatch):
    path = tmp_path / "RESULTS.md"
    path.write_text("# Results\n")
    monkeypatch.setattr(sys, "argv", ["benchmarks/bench_x.py"])
    with recorded("bench_x", False, path):
        print("row")
    assert path.read_text() == "# Results\n"
