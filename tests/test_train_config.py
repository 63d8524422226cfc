"""Training recipe parsing: YAML sections, key=value overrides, type checks, shipped recipes."""

from __future__ import annotations

from pathlib import Path

import pytest

from horyon.errors import HoryonInputError
from horyon.train.config import TrainConfig, load_train_config, parse_overrides

REPO = Path(__file__).resolve().parents[1]


def test_parse_overrides_nested_and_typed():
    out = parse_overrides(["optim.lr=3e-4", "trainer.devices=4", "data.prompt_variants=[standard, generic]", "cache.enabled=true", "output_dir=runs/x"])
    assert out == {
        "optim": {"lr": "3e-4"},  # YAML 1.1 keeps this a string; the config coerces it
        "trainer": {"devices": 4},
        "data": {"prompt_variants": ["standard", "generic"]},
        "cache": {"enabled": True},
        "output_dir": "runs/x",
    }


def test_overrides_apply_over_file(tmp_path):
    f = tmp_path / "r.yaml"
    f.write_text("optim:\n  lr: 1.0e-4\n  batch_size: 8\nmodel:\n  crop_size: 192\n")
    cfg = load_train_config(f, ["optim.lr=1e-3", "model.crop_size=64", "loss.tau_px=10", "trainer.devices=auto"])
    assert cfg.optim.lr == pytest.approx(1e-3) and isinstance(cfg.optim.lr, float)
    assert cfg.optim.batch_size == 8
    assert cfg.model == {"crop_size": 64}
    assert cfg.loss == {"tau_px": 10.0} and isinstance(cfg.loss["tau_px"], float)
    assert cfg.trainer.devices == "auto"
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize(
    "override, words",
    [
        ("optim.lr=fast", "optim.lr"),
        ("optim.nope=1", "unknown key optim.nope"),
        ("nosection.x=1", "unknown key nosection"),
        ("cache.enabled=3", "true or false"),
        ("optim.batch_size=2.5", "integer"),
        ("data.prompt_variants=[shouting]", "prompt_variants"),
        ("augment.flip_mode=diagonal", "flip_mode"),
        ("augment.hflip_p=1.5", "hflip_p"),
        ("augment.blur_sigma_px=-1", "blur_sigma_px"),
        ("augment.noise_std=0.9", "noise_std"),
        ("data.rename=1.5", "data.rename"),
        ("data.rename_choices=0", "rename_choices"),
        ("model.crop_size=big", "model.crop_size"),
        ("justtext", "key=value"),
    ],
)
def test_bad_overrides_name_the_key(override, words):
    with pytest.raises(HoryonInputError, match=words.replace("[", r"\[")):
        load_train_config(None, [override])


def test_missing_file_is_input_error(tmp_path):
    with pytest.raises(HoryonInputError, match="not found"):
        load_train_config(tmp_path / "none.yaml")


@pytest.mark.parametrize("name, crop, cached, lr", [("lite.yaml", 192, True, 1e-3), ("lite-gpu.yaml", 384, False, 1e-4)])
def test_shipped_recipes_parse(name, crop, cached, lr):
    from horyon.model.config import HoryonConfig, LossConfig

    cfg = load_train_config(REPO / "configs" / name)
    model = HoryonConfig.from_dict(cfg.model)
    loss = LossConfig.from_dict(cfg.loss)
    assert model.crop_size == crop and cfg.cache.enabled is cached
    assert (cfg.optim.lr, cfg.optim.weight_decay, cfg.optim.lr_min) == (lr, 5e-4, 1e-5)
    # the paper's 20 px at 192² features; 10 px at the CPU recipe's 96²
    assert loss.tau_at(model.feature_size) == pytest.approx(20.0 * model.feature_size / 192)
