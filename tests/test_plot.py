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
