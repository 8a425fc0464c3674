"""`python -m tools.plot` draws learning curves from run directories."""

from __future__ import annotations

import json

import matplotlib.pyplot as plt

from tools.plot import main


def test_plot_writes_png(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"actor": "gt", "sim": "pybullet", "seed": 0}))
    rows = [{"step": s, "success": s / 2000, "rmse": 0.2 / s, "return": s / 10} for s in (1000, 2000)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (run / "reference.json").write_text(json.dumps({"success": {"mean": 1.0}, "rmse": {"mean": 1e-3}}))
    out = tmp_path / "c.png"
    assert main([str(run), "--out", str(out)]) == 0
    assert plt.imread(out).shape[1] > 1000
    assert main([str(tmp_path / "nope"), "--out", str(out)]) == 2


def test_plot_against_wall_clock_needs_wall_s(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"actor": "mlp", "sim": "kinematic", "seed": 1}))
    rows = [{"step": s, "success": 0.5, "rmse": 0.1, "return": 1.0} for s in (1000, 2000)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    out = tmp_path / "w.png"
    assert main([str(run), "--x", "wall", "--out", str(out)]) == 2
    assert "wall_s" in capsys.readouterr().err
    rows = [r | {"wall_s": 60.0 * i} for i, r in enumerate(rows, 1)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert main([str(run), "--x", "wall", "--out", str(out)]) == 0
    assert plt.imread(out).shape[1] > 1000
