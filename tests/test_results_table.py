"""benchmarks/results_table.py: the synthetic-validation sentence is read from the reports, never typed in."""

import json
from pathlib import Path


def _report(path: Path, instances: int, recall: float, no_box: float) -> None:
    path.write_text(json.dumps({"summary": {"instances": instances, "recall": recall, "no_box": no_box}}))


def test_the_synthetic_sentence_reads_its_numbers_from_the_reports(tmp_path, load_benchmark) -> None:
    table = load_benchmark("results_table")
    _report(tmp_path / "localise_standard.json", 402, 0.7741, 0.1)
    _report(tmp_path / "localise_absent.json", 402, 0.0, 0.7542)
    text = table.synthetic_sentence(tmp_path)
    assert "402 instances" in text and "recall 0.774 with standard prompts" in text
    assert "no box for 0.754 of absent-object prompts" in text
    assert "misleading, unknown: not run" in text  # the missing reports are named, not filled in
    _report(tmp_path / "localise_misleading.json", 402, 0.0021, 0.5)
    _report(tmp_path / "localise_unknown.json", 402, 0.699, 0.2)
    full = table.synthetic_sentence(tmp_path)
    assert "0.002 with misleading ones" in full and "recall 0.699 when the objects' names" in full and "not run" not in full
    assert "not run" in table.synthetic_sentence(None)
