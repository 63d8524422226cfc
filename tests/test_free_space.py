"""Free-space violations (horyon.registration.free_space) and their use in choosing the refined pose."""

from __future__ import annotations

import numpy as np
import pytest

from horyon.errors import HoryonInputError
from horyon.pipeline import pipeline_config
from horyon.registration.free_space import free_space_violations

K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])


def _translation(t_m) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = t_m
    return T


def _plane_points(z_m: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A 48×64 depth map of a wall at ``z_m`` and the back-projected centre of every pixel."""
    depth = np.full((48, 64), z_m)
    v, u = np.mgrid[0:48, 0:64]
    x = (u.ravel() + 0.5 - K[0, 2]) * z_m / K[0, 0]
    y = (v.ravel() + 0.5 - K[1, 2]) * z_m / K[1, 1]
    return depth, np.c_[x, y, np.full(x.size, z_m)]


def test_points_on_or_behind_the_observed_surface_are_no_violation() -> None:
    depth, points = _plane_points()
    assert free_space_violations(points, np.eye(4), depth, K, 0.01) == 0.0
    assert free_space_violations(points, _translation([0, 0, 0.05]), depth, K, 0.01) == 0.0  # occluded, not seen through
    assert free_space_violations(points, _translation([0, 0, -0.005]), depth, K, 0.01) == 0.0  # within the margin


def test_points_in_front_of_the_observed_surface_are_violations() -> None:
    depth, points = _plane_points()
    assert free_space_violations(points, _translation([0, 0, -0.05]), depth, K, 0.01) == 1.0
    depth[:, :32] = 2.0  # the left half of the view sees a metre further: only those points float in front
    assert free_space_violations(points, np.eye(4), depth, K, 0.01) == pytest.approx(0.5)


def test_points_that_cannot_be_checked_are_left_out() -> None:
    depth, points = _plane_points()
    depth[:, :32] = 2.0
    depth[:, 32:] = 0.0  # no measurement where the points sit on the wall: only the left half is checked
    assert free_space_violations(points, np.eye(4), depth, K, 0.01) == 1.0
    assert free_space_violations(points, _translation([10.0, 0, 0]), depth, K, 0.01) == 0.0  # all outside the image
    assert free_space_violations(points, _translation([0, 0, -2.0]), depth, K, 0.01) == 0.0  # all behind the camera
    assert free_space_violations(np.zeros((0, 3)), np.eye(4), depth, K, 0.01) == 0.0


@pytest.mark.parametrize("kwargs, match", [({"T_m": np.eye(3)}, "4x4"), ({"margin_m": -0.01}, "margin_m")])
def test_bad_arguments_are_refused(kwargs, match) -> None:
    depth, points = _plane_points()
    args = {"points_m": points, "T_m": np.eye(4), "depth_m": depth, "K": K, "margin_m": 0.01} | kwargs
    with pytest.raises(HoryonInputError, match=match):
        free_space_violations(**args)


def test_the_pipeline_prefers_the_pose_the_other_view_does_not_see_through(monkeypatch, fake_refinement, demo_pair) -> None:
    """Two refined hypotheses of the first demo pair: the true pose, and the same pose 5 cm closer to
    the query camera with the higher ICP fitness. Fitness alone keeps the floating one; fitness minus
    the free-space violations keeps the true one."""
    import horyon.registration.icp as icp
    from horyon.pipeline import PoseEstimator
    from horyon.registration.result import RegistrationResult

    true = demo_pair.T_a2q_m
    floating = _translation([0, 0, -0.05]) @ true

    def fake_register(self, lifted, subset, threshold_m, alternatives=True):
        n = len(lifted.scores)
        runner_up = RegistrationResult(true, np.ones(n, bool), True, "", n, "sc2")
        return RegistrationResult(floating, np.ones(n, bool), True, "", n, "sc2", alternatives=(runner_up,))

    def fake_refine(clouds, T_a2q_m, max_distance_m):  # keeps the pose; the floating one "fits" better
        return icp.IcpResult(T_a2q_m, 0.9 if np.array_equal(T_a2q_m, floating) else 0.7, 0.001, True)

    monkeypatch.setattr(PoseEstimator, "_register", fake_register)
    fake_refinement(fake_refine)
    frames, masks = demo_pair.frames, demo_pair.masks

    def estimate(overrides: list[str]):
        estimator = PoseEstimator(pipeline_config("xfeat", "box", "oracle", overrides))
        return estimator(*frames, "object", anchor_mask=masks[0], query_mask=masks[1]).T_a2q_m

    assert np.array_equal(estimate([]), true)
    assert np.array_equal(estimate(["refine.free_space=false"]), floating)
