"""Choosing the object's regions in both views together, and the half-known case (one box given)."""

from __future__ import annotations

import numpy as np
import pytest

from horyon.localise.cross_view import appearance, appearance_similarity, joint_choice, ranked_pairs, reference_choice


def test_appearance_keeps_only_the_leading_appearance_columns():
    d = np.array([[1.0, 0.0, 5.0, 9.0], [1.0, 0.0, -3.0, 0.1]])
    assert np.allclose(appearance(d, 2), [[1.0, 0.0], [1.0, 0.0]])
    assert np.allclose(appearance_similarity(d, d, 2), 1.0)


def test_joint_choice_prefers_the_pair_that_looks_alike():
    p_a = np.array([0.5, 0.45])  # view A alone would take region 0
    p_q = np.array([0.1, 0.9])
    sim = np.array([[0.0, 0.1], [0.2, 1.0]])  # A's region 1 looks like Q's region 1
    assert joint_choice(p_a, p_q, sim, 0.0) == (0, 1)
    assert joint_choice(p_a, p_q, sim, 10.0) == (1, 1)


def test_ranked_pairs_orders_every_pair_by_the_pair_score():
    p_a, p_q = np.array([0.5, 0.3, 0.2]), np.array([0.6, 0.4])
    sim = np.array([[0.0, 0.3], [0.1, 0.0], [0.0, 0.0]])
    score = np.log(p_a)[:, None] + np.log(p_q)[None, :] + 2.0 * sim
    ranked = ranked_pairs(p_a, p_q, sim, 2.0, 6)
    assert len(ranked) == 6 and len(set(ranked)) == 6
    assert [score[i, j] for i, j in ranked] == sorted(score.reshape(-1), reverse=True)
    assert ranked[0] == joint_choice(p_a, p_q, sim, 2.0) and ranked_pairs(p_a, p_q, sim, 2.0, 2) == ranked[:2]
    assert len(ranked_pairs(p_a, p_q, sim, 2.0, 50)) == 6  # no more pairs than there are
    assert ranked_pairs(np.array([0.5, 0.5]), np.array([1.0]), np.zeros((2, 1)), 1.0, 2) == [(0, 0), (1, 0)]  # ties: row order


def test_reference_choice_weighs_text_against_appearance():
    p = np.array([0.6, 0.3])
    sim = np.array([0.1, 0.9])
    assert reference_choice(p, sim, 0.0) == 0 and reference_choice(p, sim, 10.0) == 1


@pytest.fixture(scope="module")
def two_views():
    """Two views of one synthetic layout: a red and a blue can of the same shape, no other object,
    both cans inside both images (the first such layout of seeds 0, 1, ...)."""
    return _first_layout_inside(_views)


def _first_layout_inside(make):
    def inside(box, W, H):
        return box is not None and box[0] > 2 and box[1] > 2 and box[0] + box[2] < W - 3 and box[1] + box[3] < H - 3

    for seed in range(50):
        views = make(seed)
        if all(inside(b, f.width, f.height) for f, boxes in views for b in boxes):
            return views
    pytest.skip("no layout with both cans inside both views")


@pytest.fixture(scope="module")
def two_sizes():
    """Two views of two red cans that differ only in height (115 and 55 mm)."""
    return _first_layout_inside(lambda seed: _views(seed, colours=((200, 30, 30),) * 2, heights_mm=(115.0, 55.0)))


def _views(seed, colours=((200, 30, 30), (30, 70, 200)), heights_mm=(115.0, 115.0)):
    from horyon.core.frame import Intrinsics, RGBDFrame
    from horyon.geometry.crop import box_from_mask
    from horyon.synth import catalog, shapes, textures
    from horyon.synth.catalog import SynthObject
    from horyon.synth.scene import SceneConfig, render_view, sample_camera, sample_layout

    rng = np.random.default_rng(seed)
    cans = [SynthObject(k + 1, "can", "cylindrical", "metal", "solid",
                        catalog.to_mesh(shapes.can(34.0, h), textures.solid(np.array(c)), f"can{k}"))
            for k, (c, h) in enumerate(zip(colours, heights_mm))]
    cfg = SceneConfig(distractors=(0, 0), distance_mm=(500.0, 700.0), elevation_deg=(35.0, 60.0))
    layout = sample_layout(cans, rng, cfg)
    K = cfg.K
    out = []
    for _ in range(2):
        v = render_view(layout, sample_camera(layout, rng, cfg), cfg, rng)
        H, W = v.rgb.shape[:2]
        frame = RGBDFrame(v.rgb, v.depth_mm / 1000.0, Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], W, H))
        out.append((frame, [box_from_mask(m) for m in v.masks_visib]))
    return out


def test_half_known_query_follows_the_anchor_box(two_views):
    from horyon.core.contracts import ViewHint
    from horyon.localise.scoring import box_iou_xywh
    from horyon.localise.self_localise import SelfLocaliser
    from horyon.weights import default_region_scorer_path

    if default_region_scorer_path() is None:
        pytest.skip("no packaged region scorer in this install")
    (fa, boxes_a), (fq, boxes_q) = two_views
    loc = SelfLocaliser(min_region_confidence=1e-6)  # the choice between the cans, not "not found"
    for k in (0, 1):
        anchor, query = loc.localise_pair(fa, fq, "metal can", ViewHint(box_xywh=boxes_a[k]), ViewHint())
        assert anchor.box_xywh == tuple(float(v) for v in boxes_a[k])  # the given box is kept
        assert box_iou_xywh(query.box_xywh, boxes_q[k]) >= 0.5, k  # "metal can" fits both: the box decides
    a, q = loc.localise_pair(fa, fq, "blue metal can", ViewHint(), ViewHint())
    assert box_iou_xywh(a.box_xywh, boxes_a[1]) >= 0.5 and box_iou_xywh(q.box_xywh, boxes_q[1]) >= 0.5


def test_size_agreement_compares_top_height_and_footprint_length():
    from horyon.localise.cross_view import size_agreement

    e_a = np.array([[0.10, 0.05, 0.20, 0.10], [0.02, 0.01, 0.08, 0.05]])  # top, mean height, major, minor (m)
    e_q = np.array([[0.10, 0.90, 0.20, 0.90], [0.20, 0.10, 0.04, 0.05]])
    s = size_agreement(e_a, e_q)
    assert s.shape == (2, 2)
    assert s[0, 0] == 0.0  # mean height and the footprint's shorter side are not compared
    assert s[1, 1] == pytest.approx(-np.log(10.0) - np.log(2.0))
    assert np.allclose(s, size_agreement(e_q, e_a).T)
    assert size_agreement(np.zeros((1, 4)), np.full((1, 4), 1e-4))[0, 0] == 0.0  # both under the 1 mm floor


def test_the_same_object_has_the_same_size_in_both_views(two_sizes):
    """Rendered views of a tall and a short red can (the prompt and the colour fit both): each
    can's regions agree in size across the views more than the two cans do, and the pair chosen
    is one can in both views."""
    from horyon.core.contracts import ViewHint
    from horyon.localise.cross_view import RegionFeatures, size_agreement
    from horyon.localise.scoring import box_iou_xywh
    from horyon.localise.self_localise import SelfLocaliser
    from horyon.weights import default_region_scorer_path

    if default_region_scorer_path() is None:
        pytest.skip("no packaged region scorer in this install")
    (fa, boxes_a), (fq, boxes_q) = two_sizes
    loc = SelfLocaliser(min_region_confidence=1e-6, pair_min_confidence=1e-6)
    regions = []
    for frame, boxes in ((fa, boxes_a), (fq, boxes_q)):
        scored = loc.scored_regions(frame, "red metal can")
        ious = np.array([[box_iou_xywh(p, b) for p in scored[0].boxes_xywh] for b in boxes])
        assert (ious.max(1) >= 0.5).all()  # each can is a proposal
        regions.append(loc._features(frame, scored, ious.argmax(1)).extents_m)
    agree = size_agreement(*regions)
    assert agree[0, 0] > agree[0, 1] and agree[1, 1] > agree[1, 0]
    a, q = loc.localise_pair(fa, fq, "red metal can", ViewHint(), ViewHint())
    same = [box_iou_xywh(a.box_xywh, boxes_a[k]) >= 0.5 and box_iou_xywh(q.box_xywh, boxes_q[k]) >= 0.5 for k in (0, 1)]
    assert any(same)
    with pytest.raises(Exception, match="cross_view_size_weight"):
        SelfLocaliser(cross_view_size_weight=-1.0)
    sizes_only = SelfLocaliser(cross_view_weight=0.0, cross_view_embedding_weight=0.0)
    unsized = RegionFeatures(np.ones((2, 5)))  # a given box that no proposal fills has no size
    assert np.array_equal(sizes_only._similarity(unsized, RegionFeatures(np.ones((3, 5)), extents_m=np.ones((3, 4)))), np.zeros((2, 3)))


def test_weighted_similarity_and_pair_confidence():
    from horyon.localise.cross_view import cosine_similarity, pair_confidence, weighted_similarity

    a, q = np.array([[1.0, 0.0], [0.0, 2.0]]), np.array([[3.0, 0.0]])
    assert np.allclose(cosine_similarity(a, q), [[1.0], [0.0]])
    s = weighted_similarity([(2.0, np.ones((2, 1))), (0.0, np.full((2, 1), 9.0)), (1.0, None), (3.0, cosine_similarity(a, q))])
    assert np.allclose(s, [[5.0], [2.0]])
    with pytest.raises(ValueError):
        weighted_similarity([(0.0, np.ones((1, 1)))])
    assert pair_confidence(np.array([0.9, 0.1]), np.array([0.4, 0.6]), 0, 1) == pytest.approx(np.sqrt(0.54))


def test_both_views_are_found_together_or_not_at_all(two_views):
    from horyon.core.contracts import ViewHint
    from horyon.localise.scoring import box_iou_xywh
    from horyon.localise.self_localise import SelfLocaliser
    from horyon.weights import default_region_scorer_path

    if default_region_scorer_path() is None:
        pytest.skip("no packaged region scorer in this install")
    (fa, boxes_a), (fq, boxes_q) = two_views
    loc = SelfLocaliser()
    for prompt in ("blue metal can", "red metal can", "green glass bottle", "metal can"):
        a, q = loc.localise_pair(fa, fq, prompt, ViewHint(), ViewHint())
        assert (a.box_xywh is None) == (q.box_xywh is None), prompt
    a, q = loc.localise_pair(fa, fq, "blue metal can", ViewHint(), ViewHint())
    assert box_iou_xywh(a.box_xywh, boxes_a[1]) >= 0.5 and box_iou_xywh(q.box_xywh, boxes_q[1]) >= 0.5
    for strict in (SelfLocaliser(pair_min_confidence=0.999), SelfLocaliser(min_region_confidence=0.999, pair_min_confidence=None)):
        a, q = strict.localise_pair(fa, fq, "blue metal can", ViewHint(), ViewHint())
        assert a.box_xywh is None and q.box_xywh is None and "two views together" in a.reason
    # the pair decision has its own threshold: a single view at 0.999 is not found, the pair at 0.15 is
    single_strict = SelfLocaliser(min_region_confidence=0.999)
    assert single_strict(fa, "blue metal can", ViewHint()).box_xywh is None
    a, q = single_strict.localise_pair(fa, fq, "blue metal can", ViewHint(), ViewHint())
    assert box_iou_xywh(a.box_xywh, boxes_a[1]) >= 0.5 and box_iou_xywh(q.box_xywh, boxes_q[1]) >= 0.5
    with pytest.raises(Exception, match="pair_min_confidence"):
        SelfLocaliser(pair_min_confidence=1.5)
    each = SelfLocaliser(min_region_confidence=0.999, pair_decision="view")
    assert "two views together" not in each.localise_pair(fa, fq, "blue metal can", ViewHint(), ViewHint())[0].reason
    scored = loc.scored_regions(fa, "metal can")
    cand = loc._candidates(scored[2])
    features = loc._features(fa, scored, cand)
    assert len(cand) == min(4, len(scored[0]))
    assert features.descriptors.shape[0] == features.embeddings.shape[0] == features.extents_m.shape[0] == len(cand)
    assert features.embeddings.shape[1] == 1280  # the classifier's pooled features of the candidates' crops
    assert features.extents_m.shape[1] == 4
    with pytest.raises(Exception, match="pair_decision"):
        SelfLocaliser(pair_decision="both")
    with pytest.raises(Exception, match="cross_view_candidates"):
        SelfLocaliser(cross_view_candidates=0)


def test_a_given_anchor_box_vouches_for_the_query(two_views):
    """Half-known case, ``pair_decision="pair"``: the user's box counts as probability 1, so the query is
    found when sqrt(p_q) reaches the threshold; ``"view"`` asks p_q itself to reach it."""
    from horyon.core.contracts import ViewHint
    from horyon.localise.self_localise import SelfLocaliser
    from horyon.weights import default_region_scorer_path

    if default_region_scorer_path() is None:
        pytest.skip("no packaged region scorer in this install")
    (fa, boxes_a), (fq, _) = two_views
    anchor_box = ViewHint(box_xywh=boxes_a[0])
    chosen = SelfLocaliser(min_region_confidence=1e-6).localise_pair(fa, fq, "metal can", anchor_box, ViewHint())[1]
    best = float(SelfLocaliser().scored_regions(fq, "metal can")[2][:-1].max())
    p = chosen.score
    assert best < np.sqrt(p) < 1.0  # the fixture leaves room between the two rules
    t = (best + np.sqrt(p)) / 2
    found = SelfLocaliser(min_region_confidence=t).localise_pair(fa, fq, "metal can", anchor_box, ViewHint())[1]
    assert found.box_xywh == chosen.box_xywh
    alone = SelfLocaliser(min_region_confidence=t, pair_decision="view")
    assert alone.localise_pair(fa, fq, "metal can", anchor_box, ViewHint())[1].box_xywh is None


def test_pair_candidates_start_with_the_chosen_pair_and_add_found_runner_ups(two_views):
    """``pair_candidates``: the pipeline's candidate region pairs for its depth check (``pose_checked_pairs``)."""
    from horyon.core.contracts import ViewHint
    from horyon.localise.self_localise import SelfLocaliser
    from horyon.weights import default_region_scorer_path

    if default_region_scorer_path() is None:
        pytest.skip("no packaged region scorer in this install")
    (fa, _), (fq, _) = two_views
    loc = SelfLocaliser(pair_min_confidence=1e-6)  # every pair is found: the runner-ups are all kept
    chosen = loc.localise_pair(fa, fq, "metal can", ViewHint(), ViewHint())
    candidates = loc.pair_candidates(fa, fq, "metal can", ViewHint(), ViewHint(), 3)
    assert candidates[0] == chosen and 1 < len(candidates) <= 3
    boxes = [(a.box_xywh, q.box_xywh) for a, q in candidates]
    assert all(a is not None and q is not None for a, q in boxes) and len(set(boxes)) == len(boxes)
    assert len(loc.pair_candidates(fa, fq, "metal can", ViewHint(), ViewHint())) == 1  # the default: the chosen pair
    assert len(SelfLocaliser(pair_min_confidence=1e-6, pose_checked_pairs=3).pair_candidates(
        fa, fq, "metal can", ViewHint(), ViewHint())) == len(candidates)
    # a pair the rule does not find is not a candidate; when the chosen one is not found it comes back alone
    strict = SelfLocaliser(pair_min_confidence=0.999).pair_candidates(fa, fq, "metal can", ViewHint(), ViewHint(), 3)
    assert len(strict) == 1 and strict[0][0].box_xywh is None
    given = loc.pair_candidates(fa, fq, "metal can", ViewHint(box_xywh=chosen[0].box_xywh), ViewHint(), 3)
    assert len(given) == 1  # the half-known case has one answer
    for bad in (0, 1.5):
        with pytest.raises(Exception, match="pose_checked_pairs"):
            SelfLocaliser(pose_checked_pairs=bad)
