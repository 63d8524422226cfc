import json

import pytest

from horyon.cli import main
from horyon.suites import SUITES, load_suite_prompts
from real275_fixture import write_real275_fixture
from test_bop import make_tiny_bop


@pytest.fixture(scope="module")
def bench_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench_root")
    write_real275_fixture(root / "real275")
    for name in ("lm", "ycbv", "tyol"):
        make_tiny_bop(root / name, split="test", n_scenes=2, n_images=2, seed=len(name))
    (root / "lmo").mkdir()  # wrong layout: no test/ split folder
    return root


def test_benchmark_runs_every_dataset_found(bench_root, tmp_path, capsys):
    out = tmp_path / "bench"
    code = main(["benchmark", "--root", str(bench_root), "--method", "gt", "--datasets", "real275,tyol,lm,lmo,ycbv",
                 "--pairs-per-dataset", "6", "--out", str(out), "--no-progress"])
    assert code == 1  # lmo is in the wrong layout: reported, the others still ran
    table = json.loads((out / "benchmark.json").read_text())
    rows = {r["dataset"]: r for r in table["datasets"]}
    for name in ("real275", "tyol", "lm", "ycbv"):
        assert rows[name]["status"] == "done", rows[name]
        assert rows[name]["AR"] == pytest.approx(100.0) and rows[name]["ADD"] == pytest.approx(100.0)
        assert (out / name / "pairs.csv").is_file()
    assert rows["lmo"]["status"] == "error" and "test/" in rows["lmo"]["message"]
    assert table["average"]["AR"] == pytest.approx(100.0)
    md = (out / "benchmark.md").read_text()
    assert "REAL275 AR" in md and "Average AR" in md and "Linemod-Occluded (lmo): error" in md
    # rerun reuses the pair lists and the finished evaluations
    before = (out / "lm" / "pairs.csv").read_text()
    main(["benchmark", "--root", str(bench_root), "--method", "gt", "--datasets", "lm",
          "--pairs-per-dataset", "6", "--out", str(out), "--no-progress"])
    assert (out / "lm" / "pairs.csv").read_text() == before
    assert "reusing" in capsys.readouterr().out


def test_missing_datasets_are_skipped(tmp_path, bench_root):
    out = tmp_path / "b"
    code = main(["benchmark", "--root", str(bench_root), "--method", "gt", "--datasets", "lm",
                 "--pairs-per-dataset", "4", "--out", str(out), "--no-progress"])
    assert code == 0
    code = main(["benchmark", "--root", str(tmp_path / "nothing"), "--method", "gt", "--datasets", "ycbv",
                 "--out", str(tmp_path / "c"), "--no-progress"])
    table = json.loads((tmp_path / "c" / "benchmark.json").read_text())
    assert code == 1 and table["datasets"][0]["status"] == "missing"


def test_shards_merge_into_the_same_table(tmp_path, bench_root):
    out = tmp_path / "s"
    common = ["--root", str(bench_root), "--method", "gt", "--datasets", "real275", "--pairs-per-dataset", "6",
              "--out", str(out), "--no-progress"]
    for i in range(2):
        main(["benchmark", *common, "--shard", f"{i}/2"])
    assert main(["benchmark", "--merge", "--datasets", "real275", "--root", str(bench_root), "--out", str(out)]) == 0
    table = json.loads((out / "benchmark.json").read_text())
    assert table["datasets"][0]["n_pairs"] == 6 and table["datasets"][0]["AR"] == pytest.approx(100.0)


def test_shipped_prompts():
    assert set(SUITES) == {"real275", "tyol", "lm", "lmo", "ycbv"}
    lmo = load_suite_prompts("lmo")
    assert lmo["9"]["standard"] == "Yellow plastic duck" and lmo["9"]["verified"] is True
    lm = load_suite_prompts("lm")
    assert lm["2"] == {"name": "benchvise", "generic": "benchvise", "verified": False}
    assert len(load_suite_prompts("ycbv")) == 21 and len(load_suite_prompts("real275")) == 18


def test_a_datasets_own_prompts_win_and_prompt_free_methods_need_none(tmp_path):
    """Issue 19, item 15: a YCB-V folder with its own described prompts.json, and XFeat† without any."""
    from types import SimpleNamespace

    from horyon.evaluate.runner import _uses_prompts
    from horyon.suites import get_suite
    from horyon.suites.run import prompts_for_dataset

    class Own:
        def prompts(self):
            return {1: {"name": "master chef can", "standard": "blue coffee can with a red lid"}, 99: {"standard": "x"}}

    table = prompts_for_dataset(get_suite("ycbv"), Own(), None)
    assert table["1"]["standard"] == "blue coffee can with a red lid" and table["1"]["generic"] == "master chef can"
    assert table["99"] == {"standard": "x"} and len(table) == 22  # the shipped 21 objects, plus the dataset's own

    class NoPrompts:
        def prompts(self):
            from horyon.errors import HoryonInputError

            raise HoryonInputError("no prompts.json")

    assert prompts_for_dataset(get_suite("ycbv"), NoPrompts(), None)["2"]["generic"] == "cracker box"
    xfeat = SimpleNamespace(correspondences=SimpleNamespace(uses_prompt=False))
    horyon = SimpleNamespace(correspondences=SimpleNamespace(uses_prompt=True))
    assert not _uses_prompts(xfeat, "oracle") and _uses_prompts(xfeat, "self") and _uses_prompts(horyon, "oracle")
