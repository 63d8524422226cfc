"""Files we write: atomic, and with the permissions the umask gives (issue 19, item 9)."""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest

from horyon.io.images import atomic_write_bytes, atomic_write_text, write_png


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
def test_written_files_follow_the_umask(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        atomic_write_text(tmp_path / "results.json", "{}\n")
        write_png(tmp_path / "viz" / "a.png", np.zeros((4, 4, 3), np.uint8))
        atomic_write_bytes(tmp_path / "state.pt", b"x")
    finally:
        os.umask(old)
    for name in ("results.json", "viz/a.png", "state.pt"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == mode, name
    assert not [p for p in tmp_path.rglob("*.tmp")]  # no temporary file left behind


def test_a_failed_write_leaves_the_old_file(tmp_path):
    target = tmp_path / "results.json"
    atomic_write_text(target, "old\n")

    with pytest.raises(TypeError):
        atomic_write_bytes(target, object())  # type: ignore[arg-type]
    assert target.read_text() == "old\n" and not list(tmp_path.glob(".*.tmp"))


def test_an_unexpected_error_has_its_own_exit_code_and_one_line(monkeypatch, capsys):
    """Issue 19, item 11: a crash is not exit 1 ("no pose found"); the traceback is behind --debug."""
    import horyon.cli.estimate as estimate
    from horyon.cli import UNEXPECTED_ERROR, main

    def crash(args):
        raise RuntimeError("boom")

    monkeypatch.setattr(estimate, "run", crash)
    argv = ["estimate", "--anchor-rgb", "a", "--anchor-depth", "a", "--query-rgb", "q", "--query-depth", "q",
            "--intrinsics", "k", "--prompt", "duck"]
    assert main(argv) == UNEXPECTED_ERROR == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unexpected error: RuntimeError: boom" in err and "--debug" in err
    with pytest.raises(RuntimeError, match="boom"):
        main(["--debug", *argv])


class RunsCode:
    """An object whose unpickling would call ``os.system`` (a crafted ground-truth file)."""

    def __reduce__(self):
        return (os.system, ("touch /nonexistent-horyon-pwned",))


def test_a_pickle_that_would_run_code_is_refused(tmp_path):
    """Issue 19, item 6: REAL275's gts/*.pkl are read with a restricted unpickler."""
    import pickle

    from horyon.errors import HoryonInputError
    from horyon.io.safe_pickle import load_data_pickle

    good = tmp_path / "good.pkl"
    data = {"gt_RTs": np.eye(4)[None].repeat(2, 0), "gt_class_ids": np.array([1, 6]), "names": ["a", ("b", 1.5)]}
    good.write_bytes(pickle.dumps(data, protocol=2))
    back = load_data_pickle(good)
    assert np.array_equal(back["gt_RTs"], data["gt_RTs"]) and back["names"] == ["a", ("b", 1.5)]
    evil = tmp_path / "results_real_test_scene_1_0000.pkl"
    evil.write_bytes(pickle.dumps({"gt_RTs": RunsCode()}))
    with pytest.raises(HoryonInputError, match=r"results_real_test_scene_1_0000.pkl.*(posix|os)\.system is not allowed"):
        load_data_pickle(evil)
    with pytest.raises(HoryonInputError, match="not a readable data pickle"):
        (tmp_path / "cut.pkl").write_bytes(pickle.dumps(data)[:20])
        load_data_pickle(tmp_path / "cut.pkl")


def _predictions(tmp_path, rows):
    from horyon.evaluate.predictions import PRED_HEADER

    path = tmp_path / "pred.csv"
    path.write_text(",".join(PRED_HEADER) + "\n" + "".join(",".join(str(v) for v in r) + "\n" for r in rows))
    return path


@pytest.mark.parametrize(
    "R, message",
    [
        ([0.0] * 9, "not a rotation"),
        ([1, 0, 0, 0, 1, 0, 0, 0, -1], "not a rotation .*det = -1"),  # a mirror
        ([1.1, 0, 0, 0, 1, 0, 0, 0, 1], "not a rotation"),
        ([1, 0, 0, 0, 1, 0, 0, 0, float("nan")], "non-finite"),
    ],
)
def test_evaluate_poses_refuses_what_is_not_a_rotation(tmp_path, R, message):
    """Issue 19, item 4: ``evaluate --poses`` checks every row."""
    from horyon.errors import HoryonInputError
    from horyon.evaluate.predictions import read_predictions

    with pytest.raises(HoryonInputError, match=f"line 2 \\(pair 7\\).*{message}"):
        read_predictions(_predictions(tmp_path, [[7, *R, 10.0, 20.0, 400.0]]))


def test_evaluate_poses_warns_on_metres_and_keeps_lm_o_rotations(tmp_path):
    from horyon.evaluate.predictions import read_predictions

    slightly_off = [1.005, 0, 0, 0, 1, 0, 0, 0, 1]  # as non-orthonormal as stored LM-O rotations get
    with pytest.warns(UserWarning, match="below 10 mm"):
        poses = read_predictions(_predictions(tmp_path, [[1, *slightly_off, 0.01, 0.02, 0.4]]))
    assert poses[1][0, 0] == 1.005
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_predictions(_predictions(tmp_path, [[1, 1, 0, 0, 0, 1, 0, 0, 0, 1, 10.0, 20.0, 400.0]]))


def test_small_input_problems(tmp_path, capsys):
    """Issue 19, item 14: a negative box value is a value, a BOM is not a column, an empty prompt fails first."""
    from horyon.cli import attach_dash_values, main
    from horyon.data.pairs import PAIR_HEADER, read_pairs

    assert attach_dash_values(["estimate", "--anchor-box", "-10,5,20,20", "--query-box", "1,2,3,4"]) == [
        "estimate", "--anchor-box=-10,5,20,20", "--query-box", "1,2,3,4"]
    assert attach_dash_values(["--anchor-box", "--prompt"]) == ["--anchor-box", "--prompt"]
    pairs = tmp_path / "pairs.csv"
    pairs.write_bytes(("\ufeff" + ",".join(PAIR_HEADER) + "\n0,2,3,0,2,5,0,1\n").encode("utf-8"))
    (pair,) = read_pairs(pairs)
    assert pair.im_q == 5 and pair.obj_id == 1
    argv = ["estimate", "--anchor-rgb", "a.png", "--anchor-depth", "a.png", "--query-rgb", "q.png", "--query-depth",
            "q.png", "--intrinsics", "k.json", "--prompt", "  "]
    assert main(argv) == 2 and "--prompt is empty" in capsys.readouterr().err  # before any file or model is read


def test_bad_options_fail_before_the_work(tmp_path, capsys):
    """Issue 19, items 12 and 13: device, crop size, mesh file and an unwritable --out are checked first."""
    import cv2

    from horyon.cli import main
    from horyon.errors import HoryonInputError
    from horyon.render.raycast import load_mesh

    rgb, depth, K = tmp_path / "rgb.png", tmp_path / "depth.png", tmp_path / "K.json"
    cv2.imwrite(str(rgb), np.zeros((48, 64, 3), np.uint8))
    cv2.imwrite(str(depth), np.full((48, 64), 600, np.uint16))
    K.write_text('{"fx": 60, "fy": 60, "cx": 32, "cy": 24}')
    base = ["estimate", "--anchor-rgb", str(rgb), "--anchor-depth", str(depth), "--query-rgb", str(rgb),
            "--query-depth", str(depth), "--intrinsics", str(K), "--prompt", "duck", "--method", "sift"]
    readonly = tmp_path / "ro"
    readonly.mkdir()
    readonly.chmod(0o500)
    a_file = tmp_path / "a-file"
    a_file.write_text("")
    cases = [
        (["--device", "banana"], "not a torch device"),
        (["--crop-size", "100000"], "expected 32–2048"),
        (["--out", str(a_file / "sub" / "r.json")], "cannot write there"),  # under a file: no folder can be made
    ]
    import torch

    if not torch.cuda.is_available():
        cases.append((["--device", "cuda"], "no CUDA device"))
    if os.geteuid() != 0:  # root writes anywhere
        cases.append((["--out", str(readonly / "r.json")], "cannot write there"))
    for extra, message in cases:
        assert main(base + extra) == 2
        assert message in capsys.readouterr().err
    png = tmp_path / "mesh.png"
    cv2.imwrite(str(png), np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(HoryonInputError, match="not a mesh file"):
        load_mesh(png)


def test_one_run_per_folder_and_overwrite_only_in_our_folders(tmp_path):
    """Issue 19, items 7 and 8."""
    from horyon.errors import HoryonInputError
    from horyon.evaluate.run_lock import LOCK_NAME, run_folder_lock
    from horyon.evaluate.run_folder import prepare_outdir

    out = tmp_path / "run"
    with run_folder_lock(out):
        assert (out / LOCK_NAME).read_text().strip() == str(os.getpid())
        with pytest.raises(HoryonInputError, match=r"in use by another run \(pid \d+\)"):
            with run_folder_lock(out):
                pass
        (out / "per_pair.csv").write_text("x\n")
    with run_folder_lock(out):  # released at the end of the block
        pass
    refused = tmp_path / "refused"
    with pytest.raises(ValueError):
        with run_folder_lock(refused):
            raise ValueError("bad input")
    assert not refused.exists()  # nothing written: the folder it made is gone again

    foreign = tmp_path / "photos"
    (foreign / "viz").mkdir(parents=True)
    (foreign / "viz" / "holiday.jpg").write_bytes(b"jpg")
    (foreign / "config.json").write_text('{"camera": "mine"}')
    config = {"pairs_sha256": "x", "crop": "oracle", "mask": "oracle", "score_settings": {}}
    with pytest.raises(HoryonInputError, match="not a horyon evaluation folder"):
        prepare_outdir(foreign, config, overwrite=True)
    assert (foreign / "viz" / "holiday.jpg").is_file()
    ours = tmp_path / "ours"
    prepare_outdir(ours, config, overwrite=False)
    (ours / "viz").mkdir()
    prepare_outdir(ours, {**config, "crop": "self"}, overwrite=True)  # our folder: replaced
    assert not (ours / "viz").exists() and json.loads((ours / "config.json").read_text())["crop"] == "self"


def test_resume_with_other_weights_behind_the_same_path_is_refused(tmp_path):
    """Issue 19, item 5: config.json records the weights' content hash and the package version."""
    from horyon.errors import HoryonInputError
    from horyon.evaluate.run_folder import prepare_outdir, weights_sha256

    ckpt = tmp_path / "head.safetensors"
    ckpt.write_bytes(b"model A")
    base = {"pairs_sha256": "x", "crop": "oracle", "mask": "oracle", "score_settings": {}, "checkpoint": str(ckpt),
            "horyon_version": "0.1.0"}
    out = tmp_path / "run"
    prepare_outdir(out, {**base, "checkpoint_sha256": weights_sha256(str(ckpt), "horyon")}, overwrite=False)
    ckpt.write_bytes(b"model B")  # the file was swapped between the runs
    with pytest.raises(HoryonInputError, match="differs in: checkpoint_sha256"):
        prepare_outdir(out, {**base, "checkpoint_sha256": weights_sha256(str(ckpt), "horyon")}, overwrite=False)
    assert weights_sha256(None, "horyon") is not None and weights_sha256(None, "localiser") is not None  # packaged


def test_a_repeated_header_in_per_pair_csv_is_not_a_row(tmp_path):
    """Issue 19, item 14: a per_pair.csv with a second header line (two files joined) resumes."""
    from horyon.errors import HoryonInputError
    from horyon.evaluate.records import PER_PAIR_HEADER, read_per_pair

    header = ",".join(PER_PAIR_HEADER)
    row = ",".join(["3", *["0"] * (len(PER_PAIR_HEADER) - 1)])
    path = tmp_path / "per_pair.csv"
    path.write_text(f"{header}\n{row}\n{header}\n{row.replace('3', '4', 1)}\n")
    assert [r["pair_id"] for r in read_per_pair(path)] == ["3", "4"]
    path.write_text(f"{header}\n{row.replace('3', 'x', 1)}\n")
    with pytest.raises(HoryonInputError, match="line 2: pair_id 'x' is not an integer"):
        read_per_pair(path)


def test_results_name_no_absolute_local_path(tmp_path):
    """Issue 19, item 10: locations in config.json / results.json are relative to the run folder."""
    from horyon.evaluate.run_folder import LOCATION_KEYS, portable_locations, prepare_outdir

    out = tmp_path / "runs" / "a"
    config = {"pairs_sha256": "x", "crop": "oracle", "mask": "oracle", "score_settings": {},
              "dataset": str(tmp_path / "data" / "lmo"), "pairs": str(tmp_path / "runs" / "pairs.csv"),
              "poses": None, "prompts": str(tmp_path / "data" / "lmo" / "prompts.json"), "method": "xfeat"}
    assert portable_locations(config, out)["pairs"] == "../pairs.csv"
    prepare_outdir(out, config, overwrite=False)
    stored = json.loads((out / "config.json").read_text())
    assert stored["dataset"] == "../../data/lmo" and stored["poses"] is None
    assert not any(str(tmp_path) in str(stored[k]) for k in LOCATION_KEYS)
    assert (out / stored["pairs"]).resolve() == (tmp_path / "runs" / "pairs.csv").resolve()
