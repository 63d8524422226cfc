"""horyon demo: the shipped sample is a valid generator output and the demo runs end to end offline."""

from __future__ import annotations

import json
import re
from pathlib import Path

from horyon.cli import main
from horyon.cli.demo import DEFAULT_METHOD, demo_data_dir


def test_shipped_sample_is_small_and_complete() -> None:
    root = demo_data_dir()
    size = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    assert size <= 2 * 1024 * 1024
    cfg = json.loads((root / "synth_config.json").read_text())
    assert cfg["scenes"] == 2 and (root / "pairs.csv").read_text().count("\n") >= 2
    assert "Object sources and licences" in (root / "README.md").read_text()


def test_demo_runs_and_writes_pictures(tmp_path: Path, capsys) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"method {DEFAULT_METHOD}" in text and "ground truth T_A→Q" in text
    # the shipped pair is easy: a failure or a wrong pose (AR 0.767 with two ICP stages, 0.723 with one; 0.867 before the ICP refinement) is a regression
    assert "the method failed" not in text and "rotation error" in text
    ar = float(re.search(r"pair AR (\d+\.\d+)", text).group(1))
    assert ar >= 0.6, f"demo pose is wrong: pair AR {ar:.3f} < 0.6"
    assert "ADD(S)-0.1d correct" in text
    for name in ("demo_overlay.png", "demo_matches.png"):
        assert (out / name).stat().st_size > 1000
