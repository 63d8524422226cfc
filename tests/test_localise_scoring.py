"""Localisation scoring (``horyon bench localise``): records, no box vs box elsewhere, absent-object prompts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from horyon.data.bop import BopDataset
from horyon.data.prompts import Prompts
from horyon.geometry.crop import box_from_mask
from horyon.localise.scoring import box_iou_xywh, evenly_spaced, per_object, score_localiser, summarise
from horyon.core.contracts import Localisation

DEMO = Path(__file__).resolve().parents[1] / "horyon" / "assets" / "demo"


@pytest.fixture
def demo(monkeypatch):
    """The demo set, its frames named "scene/im" so that a scripted localiser knows where it is."""
    ds = BopDataset(DEMO, split="train")
    real_frame = ds.frame

    def named_frame(scene, im):
        f = real_frame(scene, im)
        f.name = f"{scene}/{im}"
        return f

    monkeypatch.setattr(ds, "frame", named_frame)
    return ds, Prompts.from_dict(ds.prompts())


class ScriptedLocaliser:
    """Answers per object: "right" (its GT box), "shifted" (a box elsewhere) or absent from ``answers``
    (no box); records the hints it gets. ``prompts`` maps a prompt back to its object."""

    def __init__(self, ds, prompts: dict[str, int], answers: dict[int, str]) -> None:
        self.ds, self.prompts, self.answers, self.hints = ds, prompts, answers, []

    def __call__(self, frame, prompt, hint):
        self.hints.append(hint)
        obj = self.prompts.get(prompt)
        if obj not in self.answers:
            return Localisation(None, 0.1, "not found")
        scene, im = (int(v) for v in frame.name.split("/"))
        inst = next(i for i in self.ds.instances(scene, im) if i.obj_id == obj)
        x, y, w, h = box_from_mask(self.ds.mask(scene, im, inst.inst))
        return Localisation((x + 2 * w, y, w, h) if self.answers[obj] == "shifted" else (x, y, w, h), 0.9)


def standard(prompts: Prompts) -> dict[str, int]:
    return {prompts.prompt_for(o): o for o in prompts.table}


def test_iou_and_evenly_spaced():
    assert box_iou_xywh((0, 0, 10, 10), (5, 0, 10, 10)) == pytest.approx(50 / 150)
    assert box_iou_xywh((0, 0, 0, 0), (0, 0, 0, 0)) == 0.0
    assert evenly_spaced(list(range(10)), 3) == [0, 3, 6] and evenly_spaced([1, 2], None) == [1, 2]


def test_no_box_and_box_elsewhere_are_told_apart(demo):
    ds, prompts = demo
    # visible enough: obj 1 in both scenes, obj 2 in scene 1 only (see the demo's scene_gt_info.json)
    records = score_localiser(ScriptedLocaliser(ds, standard(prompts), {1: "right", 2: "shifted"}), ds, prompts.prompt_for)
    s = summarise(records)
    assert s["instances"] == 3 and s["recall"] == pytest.approx(2 / 3) and s["box_elsewhere"] == pytest.approx(1 / 3)
    assert s["no_box"] == 0.0 and all(r.seconds >= 0 for r in records)
    by_obj = per_object(records)
    assert by_obj[1]["recall"] == 1.0 and by_obj[1]["instances"] == 2 and by_obj[2]["recall"] == 0.0
    nothing = summarise(score_localiser(ScriptedLocaliser(ds, standard(prompts), {}), ds, prompts.prompt_for))
    assert nothing["no_box"] == 1.0 and nothing["recall"] == 0.0 and nothing["box_elsewhere"] == 0.0
    assert len(score_localiser(ScriptedLocaliser(ds, standard(prompts), {}), ds, prompts.prompt_for, frames=1)) == 3


def test_candidate_recall_tells_a_wrong_choice_from_missing_candidates(demo):
    ds, prompts = demo

    class Choosing(ScriptedLocaliser):
        """Returns the shifted box, having chosen it among the shifted and the right one."""

        def __call__(self, frame, prompt, hint):
            right = super().__call__(frame, prompt, hint).box_xywh
            x, y, w, h = right
            return Localisation((x + 2 * w, y, w, h), 0.9, candidates_xywh=((x + 2 * w, y, w, h), right))

    records = score_localiser(Choosing(ds, standard(prompts), {1: "right", 2: "right"}), ds, prompts.prompt_for)
    s = summarise(records)
    assert s["recall"] == 0.0 and s["candidate_recall"] == 1.0
    assert all(r.best_candidate_iou == pytest.approx(1.0) for r in records)
    plain = summarise(score_localiser(ScriptedLocaliser(ds, standard(prompts), {1: "right"}), ds, prompts.prompt_for))
    assert "candidate_recall" not in plain  # a localiser that shows no candidates


def test_absent_mode_asks_for_objects_not_in_the_image(demo, monkeypatch):
    ds, prompts = demo
    loc = ScriptedLocaliser(ds, standard(prompts), {})
    # both demo objects are annotated in both scenes: nothing is absent, no instance is scored
    assert score_localiser(loc, ds, prompts.prompt_for, absent=True) == []
    monkeypatch.setattr(ds, "object_ids", lambda: [1, 2, 3])
    table = Prompts.from_dict({**{str(k): v for k, v in prompts.table.items()}, "3": {"standard": "green apple"}})
    # a localiser that answers "green apple" with obj 1's box: a box came back, and it cannot be right
    records = score_localiser(ScriptedLocaliser(ds, {"green apple": 1}, {1: "right"}), ds, table.prompt_for, absent=True)
    assert len(records) == 3 and all(r.prompt == "green apple" and r.returned and r.iou == 0.0 for r in records)
    assert summarise(records)["no_box"] == 0.0
    records = score_localiser(loc, ds, table.prompt_for, absent=True)
    assert summarise(records)["no_box"] == 1.0


def test_bench_localise_json_report(tmp_path, demo):
    """``horyon bench localise`` end to end on the demo set with the packaged localiser."""
    from horyon.weights import default_localiser_path

    if default_localiser_path() is None:
        pytest.skip("no packaged localiser in this install")
    from horyon.cli import main

    out = tmp_path / "report.json"
    assert main(["bench", "localise", "--dataset", str(DEMO), "--split", "train", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["summary"]["instances"] == 3 and set(report["per_object"]) == {"1", "2"}
    assert len(report["records"]) == 3 and all(0.0 <= r["iou"] <= 1.0 for r in report["records"])
    assert report["summary"]["candidate_recall"] >= report["summary"]["recall"]  # the depth proposals chosen among
    prompts = tmp_path / "absent.json"
    prompts.write_text(json.dumps({"1": {"standard": "purple umbrella"}, "2": {"standard": "green apple"}}))
    assert main(["bench", "localise", "--dataset", str(DEMO), "--split", "train", "--prompts", str(prompts)]) == 0
    pairs_out = tmp_path / "pairs.json"
    assert main(["bench", "localise", "--dataset", str(DEMO), "--split", "train", "--pairs", str(DEMO / "pairs.csv"),
                 "--json", str(pairs_out)]) == 0
    pair_report = json.loads(pairs_out.read_text())
    assert pair_report["pair_summary"]["pairs"] * 2 == len(pair_report["records"])
    assert pair_report["pair_summary"]["both_candidates_right"] >= pair_report["pair_summary"]["both_found"]
    sets = ["--set", "pair_decision=view", "--set", "cross_view_candidates=2"]
    assert main(["bench", "localise", "--dataset", str(DEMO), "--split", "train", "--pairs", str(DEMO / "pairs.csv"),
                 *sets, "--json", str(pairs_out)]) == 0
    assert json.loads(pairs_out.read_text())["overrides"] == ["pair_decision=view", "cross_view_candidates=2"]
    pairs_csv = ["--pairs", str(DEMO / "pairs.csv")]
    demo_set = ["bench", "localise", "--dataset", str(DEMO), "--split", "train"]
    assert main([*demo_set, *pairs_csv, "--absent"]) == 1  # every demo object is in both views: no pair to ask
    assert main([*demo_set, *pairs_csv, "--absent", "--given-anchor-box"]) == 2
    for bad in ("no_such_key=1", "pair_decision=bogus"):  # an unknown key; a value the localiser refuses
        assert main(["bench", "localise", "--dataset", str(DEMO), "--split", "train", "--set", bad]) == 2
    with pytest.raises(SystemExit):
        main(["bench", "localise"])  # --dataset is required: no dev-machine default
    assert np.isfinite(report["summary"]["median_s"])


def test_pair_summary_counts_pairs_the_pose_stage_can_use():
    from horyon.localise.scoring import LocalisationRecord, summarise_pairs

    def rec(iou, returned=True):
        return LocalisationRecord(1, 0, 1, "p", iou, returned, 0.5, 0.1)

    records = [rec(0.8), rec(0.6), rec(0.9), rec(0.2), rec(0.0, False), rec(0.7)]  # 3 pairs
    s = summarise_pairs(records)
    assert s == {"pairs": 3, "both_found": pytest.approx(1 / 3), "both_returned": pytest.approx(2 / 3),
                 "none_returned": 0.0}
    assert summarise_pairs(records + [rec(0.0, False), rec(0.0, False)])["none_returned"] == pytest.approx(1 / 4)
    with pytest.raises(ValueError):
        summarise_pairs(records[:3])
    shown = [LocalisationRecord(1, 0, 1, "p", 0.0, True, 0.5, 0.1, b) for b in (0.9, 0.6, 0.9, 0.3, None, 0.8)]
    assert summarise_pairs(shown)["both_candidates_right"] == pytest.approx(1 / 3)


def test_absent_pairs_ask_for_an_object_neither_view_shows(demo, monkeypatch):
    from horyon.data.pairs import read_pairs
    from horyon.localise.scoring import score_pairs, summarise_pairs

    ds, prompts = demo
    pairs = read_pairs(DEMO / "pairs.csv")
    silent = ScriptedLocaliser(ds, standard(prompts), {})
    assert score_pairs(silent, ds, pairs, prompts.prompt_for, absent=True) == []  # every demo object is shown
    monkeypatch.setattr(ds, "object_ids", lambda: [1, 2, 3])
    table = Prompts.from_dict({**{str(k): v for k, v in prompts.table.items()}, "3": {"standard": "green apple"}})
    # a localiser that answers "green apple" with obj 1's box: boxes came back, none can be right
    fooled = ScriptedLocaliser(ds, {"green apple": 1}, {1: "right"})
    records = score_pairs(fooled, ds, pairs, table.prompt_for, absent=True)
    assert len(records) == 2 * len(pairs) and all(r.prompt == "green apple" and r.iou == 0.0 for r in records)
    assert all(r.best_candidate_iou is None for r in records)
    s = summarise_pairs(records)
    assert s["both_found"] == 0.0 and s["both_returned"] == 1.0 and s["none_returned"] == 0.0
    assert summarise_pairs(score_pairs(silent, ds, pairs, table.prompt_for, absent=True))["none_returned"] == 1.0
    with pytest.raises(ValueError, match="given anchor box"):
        score_pairs(silent, ds, pairs, table.prompt_for, given_anchor=True, absent=True)
