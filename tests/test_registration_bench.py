"""``horyon bench registration`` runs end to end on a tiny setting, saves and resumes."""

from __future__ import annotations

import json
from pathlib import Path

from horyon.cli import main


def test_bench_registration_tiny_run_saves_and_resumes(tmp_path: Path, capsys) -> None:
    out = tmp_path / "bench.json"
    argv = ["bench", "registration", "--trials", "3", "--sizes", "150", "--outlier-ratios", "0.5",
            "--noise-mm", "1", "--threads", "1", "--output", str(out)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    for method in ("kabsch", "ransac", "sc2", "open3d"):
        assert method in text
    saved = json.loads(out.read_text())
    row = saved["results"]["N=150 outliers=0.5 noise=1mm"]
    assert row["sc2"]["trials"] == 3 and 0.0 <= row["sc2"]["success"] <= 1.0
    assert row["sc2"]["ms_p90"] >= row["sc2"]["ms_median"] > 0
    before = out.read_text()
    assert main(argv) == 0  # resumes: nothing recomputed, file unchanged
    assert out.read_text() == before
    # other settings never overwrite a saved file
    assert main(argv[:3] + ["4"] + argv[4:]) == 2
    assert "other settings" in capsys.readouterr().err


def test_goal_table_reports_each_goal_row(capsys) -> None:
    argv = ["bench", "registration", "--goal", "--trials", "1", "--threads", "1", "--methods", "cliques", "sc2",
            "kiss-matcher", "--open3d-iterations", "100"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    for row in ("goal N=2000 90 % outliers", "goal N=2000 95 % outliers", "goal N=6000 98 % outliers"):
        assert row in out
    assert "sc2" in out and ("kiss-matcher" in out)  # measured, or named as left out when not installed
