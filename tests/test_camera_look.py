"""The random camera look applied to training views: shape, determinism, its effect, bad input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from horyon.synth.camera_look import CameraLook, apply_camera_look


def saturated_image() -> np.ndarray:
    rng = np.random.default_rng(0)
    img = np.zeros((48, 64, 3), np.uint8)
    img[:, :32] = (220, 40, 40)
    img[:, 32:] = (40, 200, 60)
    return np.clip(img + rng.integers(-10, 10, img.shape), 0, 255).astype(np.uint8)


def test_look_keeps_shape_and_is_reproducible():
    img = saturated_image()
    a = apply_camera_look(img, np.random.default_rng(5))
    b = apply_camera_look(img, np.random.default_rng(5))
    assert a.shape == img.shape and a.dtype == np.uint8
    assert np.array_equal(a, b)
    assert not np.array_equal(a, apply_camera_look(img, np.random.default_rng(6)))


def test_look_dulls_and_darkens_on_average():
    img = saturated_image()
    hsv = lambda x: cv2.cvtColor(x, cv2.COLOR_RGB2HSV).reshape(-1, 3).mean(0)
    before = hsv(img)
    after = np.mean([hsv(apply_camera_look(img, np.random.default_rng(s))) for s in range(20)], axis=0)
    assert after[1] < 0.85 * before[1]  # saturation
    assert after[2] < 0.9 * before[2]  # value


def test_identity_look_changes_nothing():
    img = saturated_image()
    none = CameraLook(exposure=(1, 1), saturation=(1, 1), gamma=(1, 1), cast_sigma=0.0, blur_px=(0, 0), noise_sigma=(0, 0))
    assert np.abs(apply_camera_look(img, np.random.default_rng(0), none).astype(int) - img).max() <= 1


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="uint8"):
        apply_camera_look(np.zeros((4, 4, 3), np.float32), np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        apply_camera_look(np.zeros((4, 4), np.uint8), np.random.default_rng(0))


def test_encoded_training_views_take_the_look_with_the_given_share():
    """``camera_look`` in the localiser recipe changes the pixels the encoder sees, per view and seeded."""
    import torch

    from horyon.cli.demo import DEMO_SPLIT, demo_data_dir
    from horyon.model.localiser import LocaliserConfig, LocaliserModel
    from horyon.train.localiser_data import encode_views

    torch.manual_seed(0)
    model = LocaliserModel(LocaliserConfig(image_size=64, fusion_dim=16, fusion_layers=1, fusion_heads=2,
                                           fusion_ffn_dim=16, decoder_channels=(8, 8), norm_groups=4))
    root = [demo_data_dir()]
    plain = encode_views(root, DEMO_SPLIT, model, progress=False)
    looked = encode_views(root, DEMO_SPLIT, model, progress=False, camera_look=1.0, seed=3)
    again = encode_views(root, DEMO_SPLIT, model, progress=False, camera_look=1.0, seed=3)
    assert len(plain) == len(looked) >= 2
    assert not torch.equal(plain.cue16, looked.cue16) and torch.equal(looked.cue16, again.cue16)
    assert torch.equal(plain.targets[0].heat, looked.targets[0].heat)  # targets are not touched
    with pytest.raises(Exception, match="camera_look"):
        encode_views(root, DEMO_SPLIT, model, progress=False, camera_look=1.5)
