"""`defnet generate` on a small towel: real episodes, resumable, reproducible."""

from collections import Counter

import numpy as np
import pytest

from defnet_core.config import from_dict
from defnet_core.data.generate import (CORNERS, TEMPLATES, THEMES, GenerationConfig, _draw_mixed_fold, draw_episode,
                                       episode_seed, generate, symmetry, template_variants)
from defnet_core.data.shards import ShardError, ShardReader, scan_shards

CONFIG = GenerationConfig(episodes_per_shard=2, grid=9, max_folds=2)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("generated")
    generate(folder, 1, CONFIG, seed=3, progress=False)
    return folder


def test_episodes_hold_action_and_no_action_pairs(folder):
    (path,), bad = scan_shards(folder)
    assert bad == []
    shard = ShardReader(path)
    flags, steps = shard.read("action_flag"), shard.read("step")
    # each fold is preceded by a no-action pair of the same state (flag 0), then the fold (flag 1)
    assert set(np.unique(shard.read("episode"))) == {0, 1}
    assert list(flags) == [0, 1] * (len(flags) // 2)
    no_action = flags == 0
    np.testing.assert_array_equal(shard.read("particles_before")[no_action], shard.read("particles_after")[no_action])
    moved = np.linalg.norm(shard.read("particles_after")[~no_action] - shard.read("particles_before")[~no_action], axis=2)
    assert (moved.max(axis=1) > 0.05).all()  # a fold moves a corner by many centimetres
    assert steps.max() <= CONFIG.max_folds - 1
    assert shard.info.seed == 3


def test_rerun_resumes_and_episodes_are_reproducible(folder, tmp_path):
    path = folder / "shard_00000.h5"
    written = path.stat().st_mtime_ns
    generate(folder, 1, CONFIG, seed=3, progress=False)
    assert path.stat().st_mtime_ns == written  # the complete shard was kept, not rewritten
    generate(tmp_path, 1, CONFIG, seed=3, progress=False)
    np.testing.assert_array_equal(ShardReader(tmp_path / "shard_00000.h5").read("particles_after"),
                                  ShardReader(path).read("particles_after"))
    assert episode_seed(3, 0) != episode_seed(3, 1) and episode_seed(3, 0) == episode_seed(3, 0)


def _plans(n, config=GenerationConfig()):
    return [draw_episode(np.random.default_rng(seed), config) for seed in range(n)]


def test_every_family_is_drawn_and_sequences_follow_their_template():
    plans = _plans(600)
    themes = Counter(theme for theme, _ in plans)
    assert set(themes) == set(THEMES)
    # the weights (0.25, 0.1 x 5, 0.05, 0.2): about 150 corners-in, 120 mixed, 60 of each template, 30 envelopes
    assert 110 <= themes["corners_in"] <= 190 and 90 <= themes["mixed"] <= 150
    assert all(35 <= themes[name] <= 90 for name in TEMPLATES if name != "envelope") and 12 <= themes["envelope"] <= 50
    for theme, folds in plans:
        assert 1 <= len(folds) <= 4
        if theme in TEMPLATES:  # a prefix of one of the template's 8 orientations
            assert any(tuple(folds) == variant[:len(folds)] for variant in template_variants(theme))
    # every multi-fold family appears with all its folds
    full = Counter(theme for theme, folds in plans if theme in TEMPLATES and len(folds) == len(TEMPLATES[theme]))
    assert set(full) == set(TEMPLATES)
    assert sum(len(folds) == 4 for theme, folds in plans if theme == "corners_in") >= 30


def test_a_half_fold_is_followed_by_its_strip_folds():
    # the -s edge's middle onto the +s edge's leaves the strip s in [0.5, 1], its crease on s = 0.5
    half, in_half, corner = template_variants("half_in_half")[0]
    assert (corner.pick, corner.place) == ((1.0, 1.0), (0.5, 0.5))   # the quarter's outer corner
    assert (half.pick, half.place) == ((0.0, 0.5), (1.0, 0.5))
    assert (in_half.pick, in_half.place) == ((0.5, 0.0), (0.5, 1.0))   # one crease end onto the other
    half, first, second = template_variants("half_corners_in")[0]
    # the crease's two ends, (0.5, 0) and (0.5, 1), each folded in 0.35 along both sides
    assert [(first.pick, first.place), (second.pick, second.place)] == [((0.5, 0.0), (0.85, 0.35)),
                                                                        ((0.5, 1.0), (0.85, 0.65))]
    # the 8 orientations: the half fold in all 4 directions (either axis, either way), each with
    # either crease end first
    variants = template_variants("half_corners_in")
    assert len(variants) == 8
    assert {(v[0].pick, v[0].place) for v in variants} == {((0.0, 0.5), (1.0, 0.5)), ((1.0, 0.5), (0.0, 0.5)),
                                                           ((0.5, 0.0), (0.5, 1.0)), ((0.5, 1.0), (0.5, 0.0))}
    for v in variants:  # every later fold picks an end of the first fold's crease
        crease = {(0.5, 0.0), (0.5, 1.0)} if v[0].pick[1] == 0.5 else {(0.0, 0.5), (1.0, 0.5)}
        assert {v[1].pick, v[2].pick} == crease


def test_a_triangle_is_folded_on_at_its_crease_ends():
    for theme in ("triangle_in_half", "triangle_corners_in"):
        for variant in template_variants(theme):
            (pick, place), later = (variant[0].pick, variant[0].place), variant[1:]
            assert abs(pick[0] - place[0]) == abs(pick[1] - place[1]) == 1.0  # a corner onto the opposite one
            crease_ends = {tuple(c) for c in CORNERS.tolist()} - {pick, place}
            assert all(fold.pick in crease_ends for fold in later)
    # folded in half: one crease end onto the other; corners in: both onto the centre
    assert [(f.pick, f.place) for f in template_variants("triangle_in_half")[0]] == [
        ((0.0, 0.0), (1.0, 1.0)), ((1.0, 0.0), (0.0, 1.0))]
    assert [f.place for f in template_variants("triangle_corners_in")[0][1:]] == [(0.5, 0.5), (0.5, 0.5)]


def test_corners_in_come_in_any_order_and_never_twice():
    orders = set()
    for theme, folds in _plans(400):
        if theme == "corners_in":
            picks = [fold.pick for fold in folds]
            assert len(set(picks)) == len(picks) and all(fold.place == (0.5, 0.5) for fold in folds)
            if len(picks) == 4:
                orders.add(tuple(picks))
    assert len(orders) >= 15   # of the 24 orders of the four corners


def _mixed_draws(folds) -> bool:
    """Whether a mixed episode can draw ``folds``: each one a primitive _draw_mixed_fold may return."""
    corner_of = {tuple(c): i for i, c in enumerate(CORNERS.tolist())}
    used = set()
    for pick, place in folds:
        if pick not in corner_of or corner_of[pick] in used or corner_of.get(place, -1) in used:
            return False
        used |= {corner_of[pick]} | ({corner_of[place]} if place in corner_of else set())
    return True


def test_the_goal_library_is_drawn_by_the_families():
    """Every goal of config/goals.yaml is a sequence (or the start of one) of a fold family, or one a
    mixed episode draws."""
    from sim_bridge.goals import GoalLibrary

    sequences = [tuple((f.pick, f.place) for f in v) for name in TEMPLATES for v in template_variants(name)]
    corners = [tuple(c) for c in CORNERS.tolist()]
    for goal in GoalLibrary.load().goals.values():
        folds = tuple((tuple(f.pick), tuple(f.place)) for f in goal.folds)
        corners_in = all(place == (0.5, 0.5) and pick in corners for pick, place in folds) \
            and len({pick for pick, _ in folds}) == len(folds)
        assert corners_in or any(seq[:len(folds)] == folds for seq in sequences) or _mixed_draws(folds), goal.name


def test_mixed_folds_pick_free_corners_and_cover_no_fold():
    rng = np.random.default_rng(0)
    # corners 0, 1 and 2 taken: only corner 3 can be picked, and it lands on no taken corner
    for _ in range(40):
        name, pick, place, taken = _draw_mixed_fold(rng, {0, 1, 2})
        if name == "random_on_cloth":
            assert taken == set()
            continue
        assert tuple(pick) == (0.0, 1.0) and tuple(place) not in {(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)}
    # an edge fold halves only a towel with every corner free, and takes all four
    edges = [d for d in (_draw_mixed_fold(rng, set()) for _ in range(200)) if d[0] == "edge_to_opposite_edge"]
    assert edges and all(np.abs(d[1] - d[2]).sum() == 1.0 and d[3] == {0, 1, 2, 3} for d in edges)
    assert all(_draw_mixed_fold(rng, {2})[0] != "edge_to_opposite_edge" for _ in range(100))
    # no corner free: random drags remain
    assert all(_draw_mixed_fold(rng, {0, 1, 2, 3})[0] == "random_on_cloth" for _ in range(20))


def test_symmetry_maps_the_square_onto_itself():
    assert symmetry((0.0, 0.0), 1, False) == (1.0, 0.0)
    assert symmetry((1.0, 0.5), 0, True) == (0.5, 1.0)
    images = {symmetry((0.0, 0.0), k, m) for k in range(4) for m in (False, True)}
    assert images == {(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)}


def test_bad_config_and_missing_ray_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="max_folds"):
        GenerationConfig(min_folds=3, max_folds=2)
    with pytest.raises(ValueError, match="theme_weights must be 8 weights"):
        GenerationConfig(theme_weights=(0.4, 0.4, 0.2))
    with pytest.raises(ValueError, match="unknown field.*keep_folds_visible"):
        from_dict(GenerationConfig, {"keep_folds_visible": True})


def test_missing_ray_is_a_clear_error(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)   # as if ray were not installed
    with pytest.raises(ShardError, match="--ray needs ray"):
        generate(tmp_path, 1, CONFIG, ray_address="127.0.0.1:6379", progress=False)
