"""Dense matching of Horyon features and the pipeline stage built on it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from horyon.errors import HoryonInputError
from horyon.geometry.crop import full_crop
from horyon.correspond.horyon import HoryonCorrespondences
from horyon.match.dense import grid_to_crop_uv, match_dense_features, resample_mask_nearest
from horyon.core.contracts import CropView
from horyon.core.frame import Intrinsics, RGBDFrame


def _unit_map(d: int, h: int, w: int, seed: int = 0) -> torch.Tensor:
    return torch.nn.functional.normalize(torch.randn(d, h, w, generator=torch.Generator().manual_seed(seed)), dim=0)


def test_nearest_neighbours_recover_a_shift() -> None:
    fa = _unit_map(16, 10, 12)
    fq = torch.roll(fa, shifts=1, dims=2)  # q pixel (r, c + 1) holds a's (r, c)
    ones = torch.ones(10, 12, dtype=torch.bool)
    m = match_dense_features(fa, fq, ones, ones, mu_t=0.25, max_matches=1000)
    assert len(m.idx_a) == 120 and m.mutual.all() and torch.allclose(m.distance, torch.zeros(120), atol=1e-6)
    r, c = m.idx_a // 12, m.idx_a % 12
    assert torch.equal(m.idx_q, r * 12 + (c + 1) % 12)


def test_masks_threshold_and_cap() -> None:
    fa, fq = _unit_map(8, 6, 6, 1), _unit_map(8, 6, 6, 2)
    mask_a = torch.zeros(6, 6, dtype=torch.bool)
    mask_a[:3] = True
    mask_q = torch.zeros(6, 6, dtype=torch.bool)
    mask_q[:, 3:] = True
    m = match_dense_features(fa, fq, mask_a, mask_q, mu_t=1.0, max_matches=1000)
    assert len(m.idx_a) == 18  # every masked anchor pixel, none outside
    assert mask_a.flatten()[m.idx_a].all() and mask_q.flatten()[m.idx_q].all()
    # its match is the nearest masked query feature
    sim = fa.flatten(1).T[m.idx_a] @ fq.flatten(1)[:, mask_q.flatten()]
    assert torch.allclose(m.distance, 0.5 * (1 - sim.max(1).values), atol=1e-6)
    strict = match_dense_features(fa, fq, mask_a, mask_q, mu_t=0.3, max_matches=1000)
    assert (strict.distance <= 0.3).all() and len(strict.idx_a) == int((m.distance <= 0.3).sum())
    capped = match_dense_features(fa, fq, mask_a, mask_q, mu_t=1.0, max_matches=5)
    assert len(capped.idx_a) == 5
    # mutual pairs first, each group by increasing distance
    key = capped.distance + (~capped.mutual).float()
    assert torch.all(key[1:] >= key[:-1])
    assert capped.mutual.sum() == min(5, int(m.mutual.sum()))
    empty = match_dense_features(fa, fq, torch.zeros(6, 6, dtype=torch.bool), mask_q)
    assert len(empty.idx_a) == 0


def test_both_directions_adds_each_query_pixels_nearest_anchor_once() -> None:
    fa, fq = _unit_map(8, 5, 7, 3), _unit_map(8, 6, 4, 4)
    ones_a, ones_q = torch.ones(5, 7, dtype=torch.bool), torch.ones(6, 4, dtype=torch.bool)
    forward = match_dense_features(fa, fq, ones_a, ones_q, mu_t=1.0, max_matches=None)
    both = match_dense_features(fa, fq, ones_a, ones_q, mu_t=1.0, max_matches=None, both_directions=True)
    sim = fa.flatten(1).T @ fq.flatten(1)  # (35, 24)
    want = {(int(a), int(q)) for q, a in enumerate(sim.argmax(0))} | {(int(a), int(q)) for a, q in enumerate(sim.argmax(1))}
    got = list(zip(both.idx_a.tolist(), both.idx_q.tolist()))
    assert len(got) == len(set(got)) == len(want) and set(got) == want  # the union, a mutual pair once
    assert both.mutual.sum() == forward.mutual.sum() and len(forward.idx_a) == 35
    assert torch.allclose(both.distance, 0.5 * (1 - sim[both.idx_a, both.idx_q]), atol=1e-6)
    key = both.distance + (~both.mutual).float()
    assert torch.all(key[1:] >= key[:-1])


@pytest.mark.parametrize("chunk", [1, 7, 64, 1000])
def test_matches_do_not_depend_on_the_chunk(chunk) -> None:
    fa, fq = _unit_map(8, 20, 20, 3), _unit_map(8, 20, 20, 4)
    mask_a, mask_q = torch.rand(20, 20, generator=torch.Generator().manual_seed(5)) < 0.6, torch.ones(20, 20, dtype=torch.bool)
    ref = match_dense_features(fa, fq, mask_a, mask_q, mu_t=0.6, max_matches=None, both_directions=True)
    m = match_dense_features(fa, fq, mask_a, mask_q, mu_t=0.6, max_matches=None, both_directions=True, chunk=chunk)
    assert len(ref.idx_a) > 240  # every masked anchor pixel and the query pixels' own nearest anchors

    def pairs(x):  # order can differ only between distances equal to the last bit (BLAS may sum rows in another order)
        return {(int(a), int(q)): (float(d), bool(mu)) for a, q, d, mu in zip(x.idx_a, x.idx_q, x.distance, x.mutual)}

    got, want = pairs(m), pairs(ref)
    assert got.keys() == want.keys() and all(got[k][1] == want[k][1] and abs(got[k][0] - want[k][0]) < 1e-6 for k in got)


def test_grid_and_mask_resampling_conventions() -> None:
    uv = grid_to_crop_uv(torch.tensor([0, 5, 6]), 3, 3, 192)  # stride 64 cells
    assert np.allclose(uv, [[32, 32], [160, 96], [32, 160]])
    mask = np.zeros((4, 4), bool)
    mask[1, 2] = True
    up = resample_mask_nearest(mask, 8, 8)
    assert up[2:4, 4:6].all() and up.sum() == 4
    assert np.array_equal(resample_mask_nearest(up, 4, 4), mask)


@pytest.fixture(scope="module")
def stage(tmp_path_factory) -> HoryonCorrespondences:
    from horyon.model import HoryonConfig, HoryonModel

    torch.manual_seed(0)
    cfg = HoryonConfig(crop_size=64, fusion_dim=32, fusion_layers=1, fusion_heads=2, fusion_ffn_dim=32, decoder_channels=(16, 16, 16), feature_dim=16)
    path = HoryonModel(cfg).save(tmp_path_factory.mktemp("ckpt") / "tiny.safetensors")
    return HoryonCorrespondences(checkpoint=path, mu_t=0.25, max_matches=300, sparse="none")  # the dense matcher alone


def _view(size: int, seed: int, mask: np.ndarray | None = None) -> CropView:
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    frame = RGBDFrame(rgb, np.ones((120, 160), np.float32), Intrinsics(100, 100, 80, 60, 160, 120), name=f"f{seed}")
    crop = full_crop((160, 120), size)
    return CropView(frame=frame, crop=crop, rgb=crop.apply(rgb, "linear"), mask=mask)


def test_stage_outputs_follow_the_protocol(stage) -> None:
    assert stage.predicts_masks and stage.crop_size == 64
    cm = stage(_view(64, 0), _view(64, 3), "a red mug")  # predicted masks filter
    n = len(cm.scores)
    assert cm.mask_anchor.shape == (64, 64) and cm.mask_anchor.dtype == bool
    assert cm.uv_anchor.shape == (n, 2) and cm.uv_query.shape == (n, 2) and n <= 300
    assert (cm.scores >= 0.75 - 1e-6).all()  # d ≤ μT
    # the same crop on both sides (oracle mask = all): every pixel matches itself, C caps them
    view = _view(64, 0, np.ones((64, 64), bool))
    same = stage(view, view, "a red mug")
    assert len(same.scores) == 300
    assert np.allclose(same.uv_anchor, same.uv_query)
    assert np.allclose((same.uv_anchor - 1) % 2, 0)  # centres of stride-2 cells


def test_stage_uses_oracle_masks_and_any_crop_size(stage) -> None:
    hint = np.zeros((96, 96), bool)
    hint[:48, :48] = True
    a, q = _view(96, 1, hint), _view(96, 2, np.ones((96, 96), bool))
    cm = stage(a, q, "mug")
    assert cm.mask_anchor.shape == (96, 96)
    assert len(cm.scores) > 0
    assert (cm.uv_anchor < 48).all() and (cm.uv_anchor >= 0).all() and (cm.uv_query < 96).all()


def test_no_checkpoint_is_a_clear_error(monkeypatch, tmp_path) -> None:
    import horyon.weights

    monkeypatch.setattr(horyon.weights, "PACKAGED_CHECKPOINT", tmp_path / "absent.safetensors")
    with pytest.raises(HoryonInputError, match="checkpoint"):
        HoryonCorrespondences()
