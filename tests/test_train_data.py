"""Training pairs: item shapes, GT matches that agree in 3D through flips, the encoder cache."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from horyon.train.config import AugmentConfig, DataConfig
from horyon.train.data import PairDataset, ViewLoader, collate_pairs, count_matches
from horyon.train.metrics import lift_flat

CROP = 64


@pytest.fixture(scope="module")
def lmo(lmo_s2_root):
    from horyon.data.bop import BopDataset
    from horyon.data.pairs import make_pairs

    ds = BopDataset(lmo_s2_root, "test")
    return ds, list(make_pairs(ds, 6, seed=3, min_visib=0.5))


def _dataset(lmo, augment=None, train=True, features=None, views=None, **data):
    ds, pairs = lmo
    cfg = dataclasses.replace(DataConfig(), **data)
    views = views or ViewLoader(ds, CROP)
    return PairDataset(views, pairs, ds.prompts(), cfg, augment, 500, features=features, train=train, seed=0)


def _max_3d_error(item) -> float:
    pa, va = lift_flat(item["idx_a"], item["depth_a"], item["K_a"])
    pq, vq = lift_flat(item["idx_q"], item["depth_q"], item["K_q"])
    assert va.all() and vq.all()
    T = item["T_a2q_m"]
    return float(torch.linalg.norm(pa @ T[:3, :3].T + T[:3, 3] - pq, dim=1).max())


def test_item_shapes_and_types(lmo):
    d = _dataset(lmo, AugmentConfig())
    h = CROP // 2
    it = d[0]
    assert it["rgb_a"].shape == (3, CROP, CROP) and it["rgb_a"].dtype == torch.float32
    assert 0 <= it["rgb_a"].min() and it["rgb_a"].max() <= 1
    for s in "aq":
        assert it[f"mask_{s}"].shape == (h, h) and it[f"mask_{s}"].dtype == torch.bool
        assert it[f"depth_{s}"].shape == (h, h) and it[f"depth_{s}"].dtype == torch.float32
        assert it[f"K_{s}"].shape == (3, 3) and it[f"K_{s}"].dtype == torch.float64
        assert it[f"idx_{s}"].dtype == torch.long and it[f"idx_{s}"].max() < h * h
        # every GT match lies on the object mask
        assert it[f"mask_{s}"].flatten()[it[f"idx_{s}"]].all()
    assert it["T_a2q_m"].shape == (4, 4) and abs(float(it["T_a2q_m"][:3, 3].norm())) < 5  # metres
    assert len(it["idx_a"]) == len(it["idx_q"]) > 0
    b = collate_pairs([d[0], d[1], d[2]])
    assert b["rgb_a"].shape == (3, 3, CROP, CROP) and b["mask_q"].shape == (3, h, h)
    assert isinstance(b["idx_a"], list) and len(b["idx_a"]) == 3 and len(b["prompt"]) == 3


@pytest.mark.parametrize("mode", ["pair", "independent"])
def test_flipped_matches_still_agree_in_3d(lmo, mode):
    aug = AugmentConfig(hflip_p=0.5, vflip_p=0.5, flip_mode=mode)
    d = _dataset(lmo, aug)
    flipped = 0
    for epoch in range(3):
        d.set_epoch(epoch)
        for i in range(len(d)):
            it = d[i]
            flipped += int(it["K_a"][0, 0] < 0 or it["K_a"][1, 1] < 0 or it["K_q"][0, 0] < 0 or it["K_q"][1, 1] < 0)
            assert _max_3d_error(it) < d.data.match_radius_m + 1e-9
    assert flipped > 0  # flips did happen


def test_validation_items_are_deterministic_and_unaugmented(lmo):
    d = _dataset(lmo, AugmentConfig(), train=False)
    a, b = d[1], d[1]
    assert torch.equal(a["rgb_a"], b["rgb_a"]) and torch.equal(a["idx_a"], b["idx_a"])
    assert a["K_a"][0, 0] > 0 and a["K_a"][1, 1] > 0
    ds, pairs = lmo
    assert a["prompt"] == ds.prompts()[pairs[1].obj_id]["standard"]


def test_prompt_variants_are_drawn_from_the_config(lmo):
    ds, pairs = lmo
    d = _dataset(lmo, AugmentConfig(), prompt_variants=["generic", "no_name"])
    seen = set()
    for epoch in range(6):
        d.set_epoch(epoch)
        it = d[0]
        table = ds.prompts()[pairs[0].obj_id]
        seen.add(next(k for k in ("generic", "no_name") if table[k] == it["prompt"]))
    assert seen == {"generic", "no_name"}


def test_renamed_prompts_swap_the_name_for_fixed_training_nouns():
    from horyon.train.data import renamed_prompts
    from horyon.train.localiser_data import rename_vocabulary

    prompts = {7: {"name": "mug", "standard": "pink plastic mug", "generic": "mug", "no_name": "pink plastic round object"}}
    standard = renamed_prompts(prompts, 7, "standard", 8)
    assert len(set(standard)) == 8 and standard == renamed_prompts(prompts, 7, "standard", 8)  # fixed per object
    nouns = [p.removeprefix("pink plastic ") for p in standard]
    assert all(p.startswith("pink plastic ") for p in standard) and "mug" not in nouns
    assert set(nouns) <= set(rename_vocabulary()) and not set(nouns) & set(rename_vocabulary(held_out=True))
    assert set(renamed_prompts(prompts, 7, "generic", 8)) <= set(rename_vocabulary())
    assert renamed_prompts(prompts, 7, "no_name", 8) == []  # says no name


@pytest.mark.parametrize("share", [0.0, 0.5, 1.0])
def test_rename_swaps_a_share_of_the_training_prompts(lmo, share):
    ds, pairs = lmo
    d = _dataset(lmo, AugmentConfig(), prompt_variants=["standard"], rename=share)
    renamed = 0
    for epoch in range(20):
        d.set_epoch(epoch)
        it = d[0]
        renamed += it["prompt"] != ds.prompts()[pairs[0].obj_id]["standard"]
        assert it["prompt"] in [ds.prompts()[pairs[0].obj_id]["standard"], *d.renamed(pairs[0].obj_id, "standard")]
    assert renamed == {0.0: 0, 1.0: 20}.get(share, renamed) and (share != 0.5 or 4 <= renamed <= 16)
    assert _dataset(lmo, AugmentConfig(), train=False, rename=1.0)[0]["prompt"] == ds.prompts()[pairs[0].obj_id]["standard"]


def test_count_matches(lmo):
    counts = count_matches(_dataset(lmo, None, train=False), progress=False)
    assert len(counts) == 6 and all(0 <= c <= 500 for c in counts) and max(counts) > 50
