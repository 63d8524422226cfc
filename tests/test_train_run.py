"""Encoder cache, a 2-step Lightning training smoke run on CPU, checkpoint resume (tiny model, crop 64)."""

from __future__ import annotations

import dataclasses
import json
import warnings

import numpy as np
import pytest
import torch

from horyon.errors import HoryonInputError
from horyon.train.augment import flip_maps
from horyon.train.config import AugmentConfig, CacheConfig, DataConfig, load_train_config
from horyon.train.data import PairDataset, ViewLoader, collate_pairs, view_key
from horyon.train.metrics import lift_flat

CROP = 64
TINY = dict(crop_size=CROP, feature_dim=8, fusion_dim=32, fusion_layers=1, fusion_heads=2, fusion_ffn_dim=32, decoder_channels=(16, 16, 16))


@pytest.fixture(scope="module")
def lmo(lmo_s2_root):
    from horyon.data.bop import BopDataset
    from horyon.data.pairs import make_pairs

    ds = BopDataset(lmo_s2_root, "test")
    return ds, list(make_pairs(ds, 2, seed=3, min_visib=0.5))


@pytest.fixture(scope="module")
def encoder_model():
    from horyon.model.config import HoryonConfig
    from horyon.model.horyon import HoryonModel

    return HoryonModel(HoryonConfig(**TINY))


def _dataset(lmo, augment=None, train=True, features=None, views=None, **data):
    ds, pairs = lmo
    cfg = dataclasses.replace(DataConfig(), **data)
    return PairDataset(views or ViewLoader(ds, CROP), pairs, ds.prompts(), cfg, augment, 500, features=features, train=train)


def _max_3d_error(item) -> float:
    pa, va = lift_flat(item["idx_a"], item["depth_a"], item["K_a"])
    pq, vq = lift_flat(item["idx_q"], item["depth_q"], item["K_q"])
    assert va.all() and vq.all()
    T = item["T_a2q_m"]
    return float(torch.linalg.norm(pa @ T[:3, :3].T + T[:3, 3] - pq, dim=1).max())


def test_encoder_cache_build_resume_and_flips(lmo, encoder_model, tmp_path):
    from horyon.train.cache import EncoderCache, build_cache, cache_fingerprint

    ds, pairs = lmo
    loader = ViewLoader(ds, CROP)
    views = sorted({v for p in pairs for v in (p.view_a, p.view_q)})
    prompts = sorted({ds.prompts()[p.obj_id]["standard"] for p in pairs})
    cc, aug = CacheConfig(enabled=True, copies=2, views_per_shard=2), AugmentConfig()
    fp = cache_fingerprint(encoder_model.config.to_dict(), 1.1, cc, aug, "lmo", 0)
    build_cache(encoder_model, loader, views[:2], prompts, tmp_path, cc, aug, fp, progress=False)
    shards = sorted((tmp_path / "shards").iterdir())
    mtimes = [p.stat().st_mtime_ns for p in shards]
    # resume: cached views are not re-encoded; the missing ones go to new shards
    cache = build_cache(encoder_model, loader, views, prompts, tmp_path, cc, aug, fp, progress=False)
    assert [p.stat().st_mtime_ns for p in shards] == mtimes
    assert set(cache.index) == {view_key(v) for v in views}

    geo = loader(views[0])
    rgb = torch.from_numpy(geo.rgb).permute(2, 0, 1).float()[None] / 255
    enc = encoder_model.encode(rgb, [prompts[0]])
    maps = cache.image_maps(view_key(views[0]), 0)
    assert torch.allclose(maps["fusion"].float(), enc.fusion_map[0], atol=2e-2, rtol=1e-2)
    assert torch.allclose(maps["s2"].float(), enc.skips[2][0], atol=2e-2, rtol=1e-2)
    assert not torch.equal(cache.image_maps(view_key(views[0]), 1)["s2"], maps["s2"])  # copy 1 is jittered
    assert torch.allclose(cache.text(prompts[0]), enc.text[0][enc.text_mask[0]], atol=1e-5)
    cached_geo = EncoderCache(tmp_path).views(views[0])
    assert np.array_equal(cached_geo.mask, geo.mask) and np.array_equal(cached_geo.depth_m, geo.depth_m)

    # cached training items: a flip mirrors the cached maps exactly; matches stay consistent in 3D
    plain = _dataset(lmo, None, train=False, features=cache, views=cache.views)[0]
    d = _dataset(lmo, AugmentConfig(hflip_p=1.0, vflip_p=0.0), features=cache, views=cache.views, prompt_variants=["standard"])
    it = d[0]
    assert it["K_a"][0, 0] < 0
    assert torch.equal(it["mask_a"], flip_maps(plain["mask_a"], True))
    same = [c for c in range(2) if torch.equal(flip_maps(cache.image_maps(it["view_a"], c)["s4"], True), it["enc_a"]["s4"])]
    assert len(same) == 1
    assert _max_3d_error(it) < 0.005 + 1e-9
    b = collate_pairs([it, d[1]])
    assert b["enc_a"]["fusion"].dtype == torch.float32 and b["text_a"].shape[0] == 2 and b["text_mask_a"].any(1).all()

    other = dataclasses.replace(cc, copies=3)
    with pytest.raises(HoryonInputError, match="other settings"):
        build_cache(encoder_model, loader, views, prompts, tmp_path, other, aug,
                    cache_fingerprint(encoder_model.config.to_dict(), 1.1, other, aug, "lmo", 0), progress=False)


@pytest.mark.parametrize("option, fp_key, value", [
    ({"blur_sigma_px": 1.5, "noise_std": 0.03}, "degrade", [1.5, 0.03]),
    ({"camera_look": 1.0}, "camera_look", 1.0),
])
def test_camera_augmentation_is_baked_into_jittered_copies_and_fingerprinted(lmo, encoder_model, tmp_path, option, fp_key, value):
    from horyon.train.cache import build_cache, cache_fingerprint

    ds, pairs = lmo
    loader = ViewLoader(ds, CROP)
    views = [pairs[0].view_a]
    prompts = [ds.prompts()[pairs[0].obj_id]["standard"]]
    cc = CacheConfig(enabled=True, copies=2, views_per_shard=2)
    plain_aug, option_aug = AugmentConfig(), AugmentConfig(**option)
    fp_plain = cache_fingerprint(encoder_model.config.to_dict(), 1.1, cc, plain_aug, "lmo", 0)
    fp_option = cache_fingerprint(encoder_model.config.to_dict(), 1.1, cc, option_aug, "lmo", 0)
    assert fp_key not in fp_plain and fp_option[fp_key] == value  # caches built before the option stay valid
    plain = build_cache(encoder_model, loader, views, prompts, tmp_path / "plain", cc, plain_aug, fp_plain, progress=False)
    augmented = build_cache(encoder_model, loader, views, prompts, tmp_path / "augmented", cc, option_aug, fp_option, progress=False)
    key = view_key(views[0])
    assert torch.equal(plain.image_maps(key, 0)["s2"], augmented.image_maps(key, 0)["s2"])  # copy 0 stays clean
    assert not torch.equal(plain.image_maps(key, 1)["s2"], augmented.image_maps(key, 1)["s2"])  # the option changed copy 1
    assert loader(views[0]).crop_px_per_src_px > 0


def _cfg(root, out, steps, cached=False, extra=()):
    over = [f"data.root={root}", "data.split=test", "data.num_pairs=4", "data.val_on_train=true", "data.max_val_pairs=2",
            "data.min_matches=10", f"optim.max_steps={steps}", "optim.batch_size=2", "trainer.accelerator=cpu",
            "trainer.log_every_n_steps=1", "trainer.checkpoint_every_n_steps=1", "trainer.val_every_n_steps=2",
            f"cache.enabled={str(cached).lower()}", "cache.copies=2", f"output_dir={out}", "trainer.progress_bar=false", *extra]
    over += [f"model.{k}={list(v) if isinstance(v, tuple) else v}" for k, v in TINY.items()]
    return load_train_config(None, over)


def test_renamed_prompts_are_in_the_encoder_cache(lmo_s2_root, encoder_model, tmp_path):
    from horyon.data.bop import BopDataset
    from horyon.data.pairs import read_pairs
    from horyon.train.data import renamed_prompts
    from horyon.train.run import train

    out = tmp_path / "run"
    res = train(_cfg(lmo_s2_root, out, 2, True, ["data.rename=1.0", "data.rename_choices=2"]), progress=False,
                encoder=encoder_model.encoder)
    assert res.global_step == 2  # every renamed prompt drawn was found in the cache
    cached = set(json.loads((out / "cache" / "text.json").read_text()))
    prompts = BopDataset(lmo_s2_root, "test").prompts()
    for obj in {p.obj_id for p in read_pairs(out / "pairs_train.csv")}:
        for variant in ("standard", "generic"):
            renamed = renamed_prompts(prompts, obj, variant, 2)
            assert len(renamed) == 2 and set(renamed) <= cached


class _CountSteps:
    def __new__(cls):
        from lightning.pytorch.callbacks import Callback

        class Counter(Callback):
            n = 0

            def on_train_batch_end(self, *args) -> None:
                self.n += 1

        return Counter()


@pytest.mark.parametrize("cached", [False, True])
def test_two_step_training_then_resume(lmo_s2_root, encoder_model, tmp_path, cached):
    from safetensors.torch import load_file

    from horyon.model.horyon import HoryonModel, read_checkpoint
    from horyon.train.run import train

    out = tmp_path / "run"
    res = train(_cfg(lmo_s2_root, out, 2, cached), progress=False, encoder=encoder_model.encoder)
    assert res.global_step == 2 and res.head_path.is_file()
    steps = [h["step"] for h in res.history]
    assert steps == [0, 2]  # step 0: before any update
    for h in res.history:
        assert 0.0 <= h["precision"] <= 1.0 and 0.0 <= h["miou"] <= 1.0 and np.isfinite(h["loss"])

    ckpt = torch.load(out / "checkpoints" / "last.ckpt", weights_only=True)  # plain data only
    assert ckpt["global_step"] == 2
    assert not any(k.startswith("model.encoder.") for k in ckpt["state_dict"])
    head_from_ckpt = {k[len("model.head."):]: v for k, v in ckpt["state_dict"].items() if k.startswith("model.head.")}
    _, head, meta = read_checkpoint(res.head_path)
    assert head.keys() == head_from_ckpt.keys() and all(torch.equal(head[k], head_from_ckpt[k]) for k in head)
    assert meta["global_step"] == "2"
    HoryonModel.load(res.head_path, encoder=encoder_model.encoder)  # loads strictly

    with pytest.raises(HoryonInputError, match="already holds a run"):
        train(_cfg(lmo_s2_root, out, 2, cached), progress=False, encoder=encoder_model.encoder)
    with pytest.raises(HoryonInputError, match="differs"):
        train(_cfg(lmo_s2_root, out, 4, cached, ["optim.lr=1e-3"]), resume=True, progress=False, encoder=encoder_model.encoder)

    counter = _CountSteps()
    res2 = train(_cfg(lmo_s2_root, out, 4, cached), resume=True, progress=False, extra_callbacks=[counter], encoder=encoder_model.encoder)
    assert res2.global_step == 4 and counter.n == 2  # continued from step 2, not from 0
    assert {0, 2, 4} <= {h["step"] for h in res2.history}
    head2 = load_file(str(res2.head_path))
    assert any(not torch.equal(head2[k], head[k]) for k in head)


def test_ema_head_is_validated_exported_and_resumed(lmo_s2_root, encoder_model, tmp_path):
    from horyon.model.horyon import read_checkpoint
    from horyon.train.run import train

    out = tmp_path / "run"
    ema = ["optim.ema_decay=0.5", "optim.ema_start_step=1", "optim.lr=1e-2"]
    res = train(_cfg(lmo_s2_root, out, 3, True, ema), progress=False, encoder=encoder_model.encoder)
    ckpt = torch.load(out / "checkpoints" / "last.ckpt", weights_only=True)
    sd = ckpt["state_dict"]
    assert int(sd["ema.n_averaged"]) == 3  # steps 1, 2, 3 (the first copies the weights)
    trained = {k[len("model.head."):]: v for k, v in sd.items() if k.startswith("model.head.")}
    averaged = {k[len("ema.module."):]: v for k, v in sd.items() if k.startswith("ema.module.")}
    _, head, _ = read_checkpoint(res.head_path)
    assert head.keys() == averaged.keys() and all(torch.equal(head[k], averaged[k]) for k in head)  # export = EMA
    assert any(not torch.equal(trained[k], averaged[k]) for k in trained)  # lr 1e-2: the EMA lags the weights

    res2 = train(_cfg(lmo_s2_root, out, 4, True, ema), resume=True, progress=False, encoder=encoder_model.encoder)
    sd2 = torch.load(out / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    assert res2.global_step == 4 and int(sd2["ema.n_averaged"]) == 4  # the average was resumed, not restarted
    # one EMA step: avg4 = 0.5 avg3 + 0.5 w4
    w4 = {k[len("model.head."):]: v for k, v in sd2.items() if k.startswith("model.head.")}
    k = next(iter(w4))
    assert torch.allclose(sd2[f"ema.module.{k}"], 0.5 * averaged[k] + 0.5 * w4[k], atol=1e-6)


def test_cli_reports_bad_config(tmp_path, capsys):
    from horyon.cli import main

    assert main(["train", "--config", str(tmp_path / "missing.yaml")]) == 2
    assert "not found" in capsys.readouterr().err
    f = tmp_path / "r.yaml"
    f.write_text("optim:\n  lr: 1.0e-4\n")
    assert main(["train", "--config", str(f), "optim.nope=3"]) == 2
    assert main(["train", "--config", str(f)]) == 2  # data.root not set
    assert "data.root" in capsys.readouterr().err


def test_a_pair_list_longer_than_num_pairs_warns_and_is_cut(tmp_path):
    from horyon.data.pairs import Pair, write_pairs
    from horyon.train.config import load_train_config
    from horyon.train.run import select_pairs

    write_pairs(tmp_path / "pairs.csv", [Pair(i, 0, i, 0, 1, i, 0, 1) for i in range(10)])
    cfg = load_train_config(None, [f"data.root={tmp_path}", "data.num_pairs=6", "data.val_fraction=0.0"])
    with pytest.warns(UserWarning, match=r"lists 10 pairs and data.num_pairs = 6: training uses the first 6"):
        train_pairs, _ = select_pairs(cfg, None)
    assert [p.pair_id for p in train_pairs] == list(range(6))
    cfg = load_train_config(None, [f"data.root={tmp_path}", "data.num_pairs=10", "data.val_fraction=0.0"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(select_pairs(cfg, None)[0]) == 10
