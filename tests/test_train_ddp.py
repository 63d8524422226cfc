"""Multi-process training: ``horyon train`` with 2 CPU processes (DDP over gloo) for a few steps."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

TINY = ["model.crop_size=64", "model.feature_dim=8", "model.fusion_dim=32", "model.fusion_layers=1", "model.fusion_heads=2",
        "model.fusion_ffn_dim=32", "model.decoder_channels=[16,16,16]"]


def _train(root: Path, out: Path, steps: int, *extra: str) -> subprocess.CompletedProcess:
    args = [
        str(Path(sys.executable).with_name("horyon")), "train", "--config", str(Path(__file__).resolve().parents[1] / "configs" / "lite.yaml"),
        f"data.root={root}", "data.split=test", "data.num_pairs=8", "data.val_on_train=true", "data.max_val_pairs=2",
        "data.min_matches=10", f"optim.max_steps={steps}", "optim.batch_size=1", "trainer.accelerator=cpu",
        "trainer.devices=2", "trainer.strategy=ddp", "trainer.log_every_n_steps=1", "trainer.checkpoint_every_n_steps=1",
        "trainer.val_every_n_steps=2", "cache.enabled=false", f"output_dir={out}", "trainer.progress_bar=false",
        *TINY, *extra, "--no-progress",
    ]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    return subprocess.run(args, capture_output=True, text=True, timeout=900, env=env)


def test_two_process_cpu_ddp_trains_checkpoints_and_resumes(lmo_s2_root, tmp_path):
    import torch

    out = tmp_path / "run-ddp"
    first = _train(lmo_s2_root, out, 2)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    ckpt = torch.load(out / "checkpoints" / "last.ckpt", weights_only=True)
    assert ckpt["global_step"] == 2
    assert (out / "horyon-head.safetensors").is_file() and (out / "config.yaml").is_file()
    assert [h["step"] for h in json.loads((out / "history.json").read_text())][-1] == 2
    again = _train(lmo_s2_root, out, 3, "--resume")
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert torch.load(out / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 3


def test_the_encoder_cache_is_refused_under_ddp_with_a_clear_message(lmo_s2_root, tmp_path):
    res = _train(lmo_s2_root, tmp_path / "run", 1, "cache.enabled=true")
    assert res.returncode == 2 and "cache.enabled is for single-process" in res.stderr
