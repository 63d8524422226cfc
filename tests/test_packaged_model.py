import torch

from horyon.model import load_model
from horyon.weights import default_checkpoint_path


def test_packaged_checkpoint_loads_without_a_path():
    path = default_checkpoint_path()
    assert path is not None and path.stat().st_size < 25 * 1024 * 1024
    model = load_model(path)
    assert model.config.family == "lite"
    S = model.config.crop_size
    with torch.no_grad():
        out = model(torch.rand(1, 3, S, S), ["yellow plastic duck"])
    assert out.features.shape == (1, model.config.feature_dim, S // 2, S // 2)
    assert torch.allclose(out.features.norm(dim=1), torch.ones(1, S // 2, S // 2), atol=1e-4)
    assert out.mask_logits.shape == (1, 1, S // 2, S // 2)


def test_configs_lite_yaml_is_the_recipe_of_the_packaged_checkpoint():
    """`horyon train --config configs/lite.yaml` reruns the shipped model's recipe (only where it writes differs:
    output_dir, and cache.dir, which locates the encoder cache and does not change what is trained).

    The stored recipe is read through TrainConfig, so options added after the checkpoint was trained take
    their defaults, which must be the behaviour it was trained with (new options default to off).
    """
    import json
    from pathlib import Path

    from horyon.model import read_checkpoint
    from horyon.train.config import TrainConfig, load_train_config

    shipped = TrainConfig.from_dict(json.loads(read_checkpoint(default_checkpoint_path())[2]["train_config"])).to_dict()
    recipe = load_train_config(Path(__file__).parents[1] / "configs" / "lite.yaml").to_dict()
    for cfg in (shipped, recipe):
        cfg.pop("output_dir"), cfg["cache"].pop("dir")
    assert recipe == shipped


def test_packaged_localiser_loads_and_is_the_recipe_of_configs_localiser_yaml():
    """`horyon train-localiser --config configs/localiser.yaml` reruns the shipped localiser's recipe
    (only output_dir, where it writes, may differ); the file stays small (≤ 10 MB)."""
    import json
    from pathlib import Path

    from horyon.localise.self_localise import load_localiser_model
    from horyon.weights import default_localiser_path
    from horyon.model.localiser import read_localiser_checkpoint
    from horyon.train.localiser import LocaliserTrainConfig, load_localiser_config

    path = default_localiser_path()
    assert path is not None and path.stat().st_size <= 10 * 1024 * 1024
    model = load_localiser_model(path)
    S = model.config.image_size
    with torch.no_grad():
        logits = model(torch.rand(1, 3, S, S), ["yellow plastic duck"]).mask_logits
    assert logits.shape == (1, 1, S // 4, S // 4)
    meta = read_localiser_checkpoint(path)[2]
    shipped = LocaliserTrainConfig.from_dict(json.loads(meta["recipe"])).to_dict()
    recipe = load_localiser_config(Path(__file__).parents[1] / "configs" / "localiser.yaml").to_dict()
    for cfg in (shipped, recipe):
        cfg.pop("output_dir")
    assert recipe == shipped and float(meta["train_wall_s"]) > 0


def test_packaged_region_scorer_is_the_recipe_of_configs_region_scorer_yaml():
    """`horyon train-region-scorer --config configs/region_scorer.yaml` reruns the shipped region
    scorer's recipe (only where it ran may differ: output_dir, threads); the file is small (≤ 10 MB)."""
    import json
    from pathlib import Path

    import numpy as np

    from horyon.localise.self_localise import load_region_scorer
    from horyon.model.horyon import read_head
    from horyon.train.region_scorer import RegionScorerTrainConfig, load_region_scorer_config
    from horyon.weights import default_region_scorer_path

    path = default_region_scorer_path()
    assert path is not None and path.stat().st_size <= 10 * 1024 * 1024
    scorer = load_region_scorer(path)
    probs = scorer.probabilities(np.zeros((3, scorer.config.descriptor_dim), np.float32), "yellow plastic duck")
    assert probs.shape == (4,) and np.isclose(probs.sum(), 1.0)
    meta = read_head(path, weights=False)[1]
    shipped = RegionScorerTrainConfig.from_dict(json.loads(meta["recipe"])).to_dict()
    recipe = load_region_scorer_config(Path(__file__).parents[1] / "configs" / "region_scorer.yaml").to_dict()
    for cfg in (shipped, recipe):
        cfg.pop("output_dir")
        cfg.pop("threads")
    assert recipe == shipped and float(meta["train_wall_s"]) > 0
