"""The evaluation runner: sanity methods, external poses, failures, resume, config refusal, shards."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_bop import TINY_PROMPTS, make_tiny_bop

from horyon.cli import main
from horyon.data.bop import BopDataset
from horyon.data.pairs import make_pairs, read_pairs, write_pairs
from horyon.errors import HoryonInputError
from horyon.evaluate.runner import EvalOptions, merge_shards, read_per_pair, run_evaluation, write_predictions
from horyon.evaluate.sanity import gt_a2q_mm
from horyon.geometry.pose import invert_pose
from horyon.core.contracts import PoseEstimate

PROMPT_TO_OBJ = {v["standard"]: int(k) for k, v in TINY_PROMPTS.items()}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> tuple[Path, Path]:
    root = make_tiny_bop(tmp_path_factory.mktemp("tiny_bop_eval"), n_scenes=2, n_images=3)
    pairs = root / "pairs.csv"
    write_pairs(pairs, make_pairs(BopDataset(root, split="train_pbr"), 24, seed=0, min_visib=0.0))
    return root, pairs


@pytest.fixture(scope="module")
def lmo_pairs(lmo_s2_root: Path, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("lmo_pairs") / "pairs.csv"
    write_pairs(path, make_pairs(BopDataset(lmo_s2_root), 50, seed=0))
    return path


def _opts(root: Path, pairs: Path, out: Path, **kw) -> EvalOptions:
    kw.setdefault("split", "train_pbr")
    return EvalOptions(dataset=root, pairs=pairs, out=out, progress=False, **kw)


def _scene_im(frame) -> tuple[int, int]:
    scene, im = frame.name.split("/")[-2:]
    return int(scene), int(im)


class FakeMethod:
    """A deterministic stand-in for a pipeline method, reading the GT from the dataset (test only).

    Per pair (from the two images): T_A→Q = GT rotated by 0 … 0.09 rad; every 5th image combination
    reports a failure and every 7th raises; masks are the oracle hint masks. ``interrupt_at`` raises
    KeyboardInterrupt on that call (a user pressing Ctrl-C / a kill).
    """

    name = "fake"

    def __init__(self, dataset: BopDataset, interrupt_at: int | None = None) -> None:
        self.dataset, self.interrupt_at, self.calls = dataset, interrupt_at, 0

    def _pose(self, frame, obj_id: int) -> np.ndarray:
        scene, im = _scene_im(frame)
        return next(i.T_m2c_mm for i in self.dataset.instances(scene, im) if i.obj_id == obj_id)

    def estimate(self, anchor, query, prompt, anchor_hint, query_hint) -> PoseEstimate:
        self.calls += 1
        if self.calls == self.interrupt_at:
            raise KeyboardInterrupt
        (sa, ia), (sq, iq) = _scene_im(anchor), _scene_im(query)
        key = 3 * sa + ia + 5 * sq + iq + PROMPT_TO_OBJ[prompt]
        if key % 5 == 0:
            return PoseEstimate.failure("too few matches")
        if key % 7 == 0:
            raise RuntimeError("boom")
        T = gt_a2q_mm(self._pose(anchor, PROMPT_TO_OBJ[prompt]), self._pose(query, PROMPT_TO_OBJ[prompt]))
        T[:3, :3] = Rotation.from_rotvec([0, 0, 0.03 * (key % 4)]).as_matrix() @ T[:3, :3]
        T[:3, 3] /= 1000.0
        return PoseEstimate(T, True, mask_anchor=anchor_hint.mask, mask_query=query_hint.mask)


def _expected_failures(pairs) -> tuple[int, int]:
    keys = [3 * p.scene_a + p.im_a + 5 * p.scene_q + p.im_q + p.obj_id for p in pairs]
    return sum(k % 5 == 0 for k in keys), sum(k % 5 != 0 and k % 7 == 0 for k in keys)


# --- lmo-s2 -----------------------------------------------------------------------------------------


def test_gt_scores_100_on_lmo_s2(lmo_s2_root: Path, lmo_pairs: Path, tmp_path: Path) -> None:
    res = run_evaluation(_opts(lmo_s2_root, lmo_pairs, tmp_path / "gt", method="gt", split="test"))
    assert res["AR"] == 100.0 and res["ADD"] == 100.0
    assert res["AR_VSD"] == res["AR_MSSD"] == res["AR_MSPD"] == 100.0
    assert res["n_pairs"] == 50 and res["n_failed"] == 0 and res["mIoU"] is None
    saved = json.loads((tmp_path / "gt" / "results.json").read_text())
    assert set(saved) >= {"AR", "AR_VSD", "AR_MSSD", "AR_MSPD", "ADD", "mIoU", "n_pairs", "n_failed", "config", "per_object"}
    assert len(saved["per_object"]) == 8 and all(o["AR"] == 100.0 for o in saved["per_object"])
    assert "| all | 100.0 | 100.0 | - |" in (tmp_path / "gt" / "results.md").read_text()


def test_identity_matches_direct_scoring(lmo_s2_root: Path, lmo_pairs: Path, tmp_path: Path) -> None:
    from horyon.evaluate.scoring import ObjectEvalModel, score_pose, summarise

    res = run_evaluation(_opts(lmo_s2_root, lmo_pairs, tmp_path / "id", method="identity", split="test", limit=20))
    ds = BopDataset(lmo_s2_root)
    direct = []
    for p in read_pairs(lmo_pairs)[:20]:
        model = ObjectEvalModel.from_parts(ds.model_mesh(p.obj_id), ds.object_info(p.obj_id))
        T_a, T_q = ds.instances(2, p.im_a)[p.inst_a].T_m2c_mm, ds.instances(2, p.im_q)[p.inst_q].T_m2c_mm
        frame = ds.frame(2, p.im_q)
        direct.append(score_pose(model, T_a, T_q, ds.depth_mm(2, p.im_q), frame.intrinsics.K, frame.width))
    want = summarise(direct)
    for key in ("AR", "AR_VSD", "AR_MSSD", "AR_MSPD", "ADD"):
        assert res[key] == pytest.approx(want[key], abs=1e-12)
    rows = read_per_pair(tmp_path / "id" / "per_pair.csv")
    for row, s in zip(rows, direct):
        assert float(row["e_mspd"]) == s.e_mspd and float(row["e_mssd"]) == s.e_mssd and float(row["e_add"]) == s.e_add
        assert np.array_equal([float(row[f"e_vsd_tau{k:02d}"]) for k in range(5, 51, 5)], s.e_vsd)
        assert [float(row[c]) for c in ("r11", "r22", "r33", "tx_mm")] == [1.0, 1.0, 1.0, 0.0]
    # the formulas, independently of the scoring code, for asymmetric objects: identity ⇒
    # MSPD = max ‖π(T_A x) − π(T_Q x)‖ and ADD = mean ‖(T_A − T_Q) x‖ over the model points
    checked = 0
    for row, p in zip(rows, read_pairs(lmo_pairs)[:20]):
        if row["add_type"] != "add":
            continue
        T_a, T_q = ds.instances(2, p.im_a)[p.inst_a].T_m2c_mm, ds.instances(2, p.im_q)[p.inst_q].T_m2c_mm
        x = np.c_[ds.model_mesh(p.obj_id).vertices, np.ones(len(ds.model_mesh(p.obj_id).vertices))]
        K = ds.intrinsics(2, p.im_q, 640, 480).K
        proj = lambda T: (x @ T[:3].T @ K.T)[:, :2] / (x @ T[:3].T @ K.T)[:, 2:]  # noqa: E731
        assert float(row["e_mspd"]) == pytest.approx(np.linalg.norm(proj(T_a) - proj(T_q), axis=1).max(), rel=1e-9)
        if row["e_add"] != "inf":
            assert float(row["e_add"]) == pytest.approx(np.linalg.norm(x @ (T_a - T_q).T, axis=1).mean(), rel=1e-9)
        checked += 1
    assert checked >= 10


def test_killed_cli_run_resumes_to_identical_results(lmo_s2_root: Path, tmp_path: Path) -> None:
    pairs = tmp_path / "pairs.csv"
    write_pairs(pairs, make_pairs(BopDataset(lmo_s2_root), 60, seed=1))
    args = ["evaluate", "--dataset", str(lmo_s2_root), "--pairs", str(pairs), "--method", "gt", "--no-progress"]
    assert main(args + ["--out", str(tmp_path / "full")]) == 0
    killed = tmp_path / "killed"
    cmd = [sys.executable, "-c", "import sys; from horyon.cli import main; sys.exit(main(sys.argv[1:]))", *args, "--out", str(killed)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, "OMP_NUM_THREADS": "1"})
    deadline = time.time() + 60
    while time.time() < deadline and len(read_per_pair(killed / "per_pair.csv")) < 5:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_done = len(read_per_pair(killed / "per_pair.csv"))
    assert 5 <= n_done < 60 and not (killed / "results.json").exists()
    assert main(args + ["--out", str(killed)]) == 0
    assert (killed / "results.json").read_bytes() == (tmp_path / "full" / "results.json").read_bytes()


# --- tiny rendered dataset --------------------------------------------------------------------------


def test_failing_pairs_are_counted_with_zeros(tiny, tmp_path: Path) -> None:
    root, pairs = tiny
    res = run_evaluation(_opts(root, pairs, tmp_path / "o"), method=FakeMethod(BopDataset(root, split="train_pbr")))
    n_fail, n_raise = _expected_failures(read_pairs(pairs))
    assert n_fail > 0 and n_raise > 0
    assert res["n_pairs"] == 24 and res["n_failed"] == n_fail + n_raise
    assert res["failure_reasons"] == {"RuntimeError": n_raise, "too few matches": n_fail}
    assert {r["reason"] for r in read_per_pair(tmp_path / "o" / "per_pair.csv") if r["failed"] == "1"} == {
        "RuntimeError: boom", "too few matches"}
    rows = read_per_pair(tmp_path / "o" / "per_pair.csv")
    for r in rows:
        if r["failed"] == "1":
            assert r["ar"] == "0.0" and r["add_correct"] == "0" and r["r11"] == "" and r["e_mssd"] == "inf"
    # oracle masks come back as "predicted": IoU 100 per successful view, 0 for failed pairs
    assert res["mIoU"] == pytest.approx(100.0 * (24 - res["n_failed"]) / 24)
    ok = [r for r in rows if r["failed"] == "0"]
    ar_ok = np.mean([float(r["ar"]) for r in ok])
    assert res["AR"] == pytest.approx(100.0 * ar_ok * len(ok) / 24)  # failures pull the mean down, never dropped


def test_interrupted_run_resumes_to_identical_results(tiny, tmp_path: Path) -> None:
    root, pairs = tiny
    ds = BopDataset(root, split="train_pbr")
    run_evaluation(_opts(root, pairs, tmp_path / "full"), method=FakeMethod(ds))
    out = tmp_path / "resumed"
    with pytest.raises(KeyboardInterrupt):
        run_evaluation(_opts(root, pairs, out), method=FakeMethod(ds, interrupt_at=9))
    assert len(read_per_pair(out / "per_pair.csv")) == 8 and not (out / "results.json").exists()
    with (out / "per_pair.csv").open("a") as fh:
        fh.write("8,1,0,0,1,1,0,1,0,")  # a row cut short by a kill mid-write
    run_evaluation(_opts(root, pairs, out, limit=15), method=FakeMethod(ds))  # a partial pass in between
    assert json.loads((out / "results.json").read_text())["complete"] is False
    res = run_evaluation(_opts(root, pairs, out), method=FakeMethod(ds))
    assert res["complete"] and len(read_per_pair(out / "per_pair.csv")) == 24
    assert (out / "results.json").read_bytes() == (tmp_path / "full" / "results.json").read_bytes()


def test_different_config_refuses_unless_overwrite(tiny, tmp_path: Path) -> None:
    root, pairs = tiny
    out = tmp_path / "o"
    run_evaluation(_opts(root, pairs, out, method="identity"))
    with pytest.raises(HoryonInputError, match="differs in: method"):
        run_evaluation(_opts(root, pairs, out, method="gt"))
    base = ["evaluate", "--dataset", str(root), "--split", "train_pbr", "--pairs", str(pairs), "--out", str(out), "--no-progress"]
    assert main(base + ["--method", "identity", "--prompt-type", "generic"]) == 2
    assert json.loads((out / "config.json").read_text())["method"] == "identity"
    res = run_evaluation(_opts(root, pairs, out, method="gt", overwrite=True))
    assert res["AR"] == 100.0 and res["ADD"] == 100.0 and len(read_per_pair(out / "per_pair.csv")) == 24


def test_a_run_records_its_libraries_versions_without_locking_the_folder_to_them(tiny, tmp_path: Path) -> None:
    from importlib.metadata import version

    import torch

    root, pairs = tiny
    out = tmp_path / "o"
    run_evaluation(_opts(root, pairs, out, method="identity", limit=4))
    cfg_path = out / "config.json"
    cfg = json.loads(cfg_path.read_text())
    assert cfg["environment"]["numpy"] == version("numpy") and cfg["environment"]["torch"] == version("torch")
    assert cfg["environment"]["torch_threads"] == str(torch.get_num_threads())
    cfg["environment"]["numpy"] = "0.0.1"  # the folder was started under other versions: it still resumes
    cfg["environment"]["torch_threads"] = str(torch.get_num_threads() + 1)  # ... and another thread count
    cfg_path.write_text(json.dumps(cfg))
    with pytest.warns(UserWarning, match=r"other versions \(or thread counts\) of numpy, torch_threads"):
        res = run_evaluation(_opts(root, pairs, out, method="identity"))
    assert res["complete"] and len(read_per_pair(out / "per_pair.csv")) == 24


def test_shards_merge_to_the_single_run(tiny, tmp_path: Path) -> None:
    root, pairs = tiny
    ds = BopDataset(root, split="train_pbr")
    single = run_evaluation(_opts(root, pairs, tmp_path / "single"), method=FakeMethod(ds))
    shard_dirs = [tmp_path / f"s{i}" for i in range(3)]
    for i, d in enumerate(shard_dirs):
        res = run_evaluation(_opts(root, pairs, d, shard=(i, 3)), method=FakeMethod(ds))
        assert res["n_pairs"] == 8
    merged = tmp_path / "merged"
    assert main(["evaluate", "--merge", *map(str, reversed(shard_dirs)), "--out", str(merged)]) == 0
    assert (merged / "results.json").read_bytes() == (tmp_path / "single" / "results.json").read_bytes()
    strip = lambda rows: [{k: v for k, v in r.items() if k != "seconds"} for r in rows]  # noqa: E731
    assert strip(read_per_pair(merged / "per_pair.csv")) == strip(read_per_pair(tmp_path / "single" / "per_pair.csv"))
    assert single["n_pairs"] == 24
    with pytest.raises(HoryonInputError, match="shards 0..n-1"):
        merge_shards(shard_dirs[:2], tmp_path / "m2")
    odd = tmp_path / "odd"
    run_evaluation(_opts(root, pairs, odd, shard=(2, 3), prompt_type="generic"), method=FakeMethod(ds))
    with pytest.raises(HoryonInputError, match="configs differ in prompt_type"):
        merge_shards([*shard_dirs[:2], odd], tmp_path / "m3")


def test_a_merge_of_shards_run_under_other_versions_records_each_shard_s(tiny, tmp_path: Path) -> None:
    root, pairs = tiny
    ds = BopDataset(root, split="train_pbr")
    shard_dirs = [tmp_path / f"s{i}" for i in range(2)]
    for i, d in enumerate(shard_dirs):
        run_evaluation(_opts(root, pairs, d, shard=(i, 2)), method=FakeMethod(ds))
    merge_shards(shard_dirs, tmp_path / "same")
    same = json.loads((tmp_path / "same" / "config.json").read_text())
    assert "shard_environments" not in same  # one environment: nothing more to record
    cfg_path = shard_dirs[1] / "config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["environment"]["numpy"] = "0.0.1"  # shard 1 ran on another machine
    cfg_path.write_text(json.dumps(cfg))
    with pytest.warns(UserWarning, match="different library versions or thread counts"):
        merge_shards(shard_dirs, tmp_path / "mixed")
    mixed = json.loads((tmp_path / "mixed" / "config.json").read_text())
    assert mixed["shard_environments"]["1/2"]["numpy"] == "0.0.1"
    assert mixed["shard_environments"]["0/2"] == same["environment"] == mixed["environment"]
    scores = [json.loads((tmp_path / name / "results.json").read_text()) for name in ("mixed", "same")]
    assert scores[0]["config"].pop("shard_environments")["1/2"]["numpy"] == "0.0.1"
    assert scores[0] == scores[1]  # the same scores and config otherwise


def test_external_poses(tiny, tmp_path: Path) -> None:
    root, pairs = tiny
    ds = BopDataset(root, split="train_pbr")
    poses = {}
    for p in read_pairs(pairs)[1:]:  # pair 0 has no prediction
        T_a = ds.instances(p.scene_a, p.im_a)[p.inst_a].T_m2c_mm
        T_q = ds.instances(p.scene_q, p.im_q)[p.inst_q].T_m2c_mm
        poses[p.pair_id] = T_q @ invert_pose(T_a)
    preds = tmp_path / "predictions.csv"
    write_predictions(preds, poses)
    assert preds.read_text().splitlines()[0] == "pair_id,r11,r12,r13,r21,r22,r23,r31,r32,r33,tx_mm,ty_mm,tz_mm"
    res = run_evaluation(_opts(root, pairs, tmp_path / "o", poses=preds))
    assert res["n_failed"] == 1 and res["failure_reasons"] == {"no prediction for this pair": 1}
    assert res["AR"] == pytest.approx(100.0 * 23 / 24) and res["ADD"] == pytest.approx(100.0 * 23 / 24)
    bad = tmp_path / "bad.csv"
    bad.write_text("pair_id,r11\n0,1\n")
    with pytest.raises(HoryonInputError, match="header must be exactly"):
        run_evaluation(_opts(root, pairs, tmp_path / "b", poses=bad))
    with pytest.raises(HoryonInputError, match="exactly one of --method"):
        run_evaluation(_opts(root, pairs, tmp_path / "c"))


def test_unknown_method_is_a_clear_error(tiny, tmp_path: Path) -> None:
    root, pairs = tiny
    args = ["evaluate", "--dataset", str(root), "--split", "train_pbr", "--pairs", str(pairs), "--no-progress"]
    with pytest.raises(SystemExit) as exc:  # argparse: the choices come from the method registry
        main(args + ["--method", "nonesuch", "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    assert not (tmp_path / "o" / "per_pair.csv").exists()


class RecordingMethod:
    """Records what the runner hands a method; always fails (so nothing is scored)."""

    name = "recorder"

    def __init__(self) -> None:
        self.seen: list[tuple] = []

    def estimate(self, anchor, query, prompt, anchor_hint, query_hint) -> PoseEstimate:
        self.seen.append((prompt, anchor_hint, query_hint))
        return PoseEstimate.failure("recorded")


def test_method_gets_prompt_and_oracle_hints(tiny, tmp_path: Path) -> None:
    root, pairs = tiny
    ds = BopDataset(root, split="train_pbr")
    rec = RecordingMethod()
    run_evaluation(_opts(root, pairs, tmp_path / "a", prompt_type="generic", limit=6), method=rec)
    for p, (prompt, ha, hq) in zip(read_pairs(pairs), rec.seen):
        assert prompt == TINY_PROMPTS[str(p.obj_id)]["generic"]
        gt = ds.mask(p.scene_a, p.im_a, p.inst_a)
        assert np.array_equal(ha.mask, gt) and hq.mask.shape == gt.shape
        v, u = np.nonzero(gt)
        assert ha.box_xywh == (u.min(), v.min(), u.max() - u.min() + 1, v.max() - v.min() + 1)
    rec = RecordingMethod()
    run_evaluation(_opts(root, pairs, tmp_path / "b", crop="none", mask="predicted", limit=3), method=rec)
    assert all(ha.box_xywh is None and ha.mask is None and hq.mask is None for _, ha, hq in rec.seen)
    prompts = tmp_path / "prompts.json"
    prompts.write_text(json.dumps({"1": TINY_PROMPTS["1"]}))  # object 2 has none
    with pytest.raises(HoryonInputError, match="no prompts for object 2"):
        run_evaluation(_opts(root, pairs, tmp_path / "c", prompts=prompts), method=RecordingMethod())
    assert not (tmp_path / "c").exists()  # refused before writing anything


def test_viz_pairs_writes_pictures(tiny, tmp_path: Path) -> None:
    root, pairs = tiny
    run_evaluation(_opts(root, pairs, tmp_path / "o", viz_pairs=2, limit=4), method=FakeMethod(BopDataset(root, split="train_pbr")))
    names = sorted(p.name for p in (tmp_path / "o" / "viz").iterdir())
    assert {n.split("_")[0] for n in names} == {"000000", "000001"} and any(n.endswith("_overlay.png") for n in names)


def test_parse_shard() -> None:
    from horyon.evaluate.runner import parse_shard

    assert parse_shard("0/3") == (0, 3) and parse_shard("2/3") == (2, 3)
    for bad in ("3/3", "-1/2", "1", "a/b", "0/0"):
        with pytest.raises(HoryonInputError, match="--shard"):
            parse_shard(bad)
