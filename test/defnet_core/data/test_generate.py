"""`defnet generate` on a small towel: real episodes, resumable, reproducible."""

import numpy as np
import pytest

from defnet_core.data.generate import CORNERS, EDGE_MIDPOINTS, THEMES, GenerationConfig, _draw_fold, episode_seed, generate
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


def test_corner_folds_take_free_corners_first():
    rng = np.random.default_rng(0)
    corners_in = THEMES["corners_in"][0]
    picks = {tuple(_draw_fold(rng, corners_in, {0, 1, 2})[0]) for _ in range(20)}
    assert picks == {(0.0, 1.0)}


def test_a_corner_folded_onto_takes_that_corner_too():
    rng = np.random.default_rng(0)
    triangle_first, triangle_later = THEMES["triangle"]
    pick, place, taken = _draw_fold(rng, triangle_first, set())
    assert np.abs(pick - place).tolist() == [1.0, 1.0] and len(taken) == 2  # opposite corners, both taken
    # the next fold of the triangle takes one of the two corners left, never the one folded onto
    left = {(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)} - {tuple(pick), tuple(place)}
    picks = {tuple(_draw_fold(rng, triangle_later, taken)[0]) for _ in range(20)}
    assert picks == left
    # no corner free: a corner theme has no fold left, a mixed one draws edge folds or random drags
    assert _draw_fold(rng, triangle_later, {0, 1, 2, 3}) is None
    for _ in range(20):
        assert _draw_fold(rng, THEMES["mixed"][1], {0, 1, 2, 3})[2] == set()


def test_keeping_folds_visible_an_edge_fold_needs_every_corner_free_and_takes_all_four():
    rng = np.random.default_rng(0)
    edge_only = (0, 0, 0, 0, 1, 0)
    pick, place, taken = _draw_fold(rng, edge_only, set(), keep_folds_visible=True)
    assert np.abs(pick - place).sum() == 1.0 and taken == {0, 1, 2, 3}  # one edge's middle onto the other's
    # with one corner folded in, halving the towel would cover it: the edge fold is not drawn
    assert _draw_fold(rng, edge_only, {2}, keep_folds_visible=True) is None
    for _ in range(40):
        pick = _draw_fold(rng, THEMES["mixed"][1], {2}, keep_folds_visible=True)[0]
        assert pick.tolist() not in EDGE_MIDPOINTS.tolist()


def test_keeping_folds_visible_a_corner_is_never_laid_onto_a_corner_folded_in():
    rng = np.random.default_rng(0)
    # a triangle (corner 0 onto corner 2) with corner 1 folded in: folding corner 3 onto corner 1 would
    # cover that fold, so corner 3 to the centre is the only fold left
    for _ in range(20):
        pick, place, taken = _draw_fold(rng, THEMES["triangle"][1], {0, 1, 2}, keep_folds_visible=True)
        assert (tuple(pick), tuple(place), taken) == ((0.0, 1.0), (0.5, 0.5), {3})
    # corner 1 folded in: a diagonal fold starts only at corner 0 or 2 (corner 3 would land on 1), and an
    # adjacent-corner fold never lands on corner 1
    diagonal, adjacent = (0, 1, 0, 0, 0, 0), (0, 0, 0, 1, 0, 0)
    starts = {tuple(_draw_fold(rng, diagonal, {1}, keep_folds_visible=True)[0]) for _ in range(40)}
    assert starts == {(0.0, 0.0), (1.0, 1.0)}
    landings = {tuple(_draw_fold(rng, adjacent, {1}, keep_folds_visible=True)[1]) for _ in range(40)}
    assert (1.0, 0.0) not in landings and landings <= {(0.0, 0.0), (1.0, 1.0), (0.0, 1.0)}


def test_by_default_only_the_picking_rule_holds():
    rng = np.random.default_rng(0)
    # the shipped model's data (sim_v2): the triangle's last corner may land on the corner folded in, an
    # edge fold may follow a corner fold and takes no corner; a taken corner is still never picked
    landings = {tuple(_draw_fold(rng, THEMES["triangle"][1], {0, 1, 2}, keep_folds_visible=False)[1])
                for _ in range(40)}
    assert landings == {(0.5, 0.5), (1.0, 0.0)}
    pick, place, taken = _draw_fold(rng, (0, 0, 0, 0, 1, 0), {2}, keep_folds_visible=False)
    assert pick.tolist() in EDGE_MIDPOINTS.tolist() and taken == set()
    with pytest.raises(ValueError, match="keep_folds_visible must be true or false, got 'no'"):
        GenerationConfig(keep_folds_visible="no")


def test_the_goal_library_never_undoes_or_covers_a_fold():
    """The generator's rule (_draw_fold) keeps every goal of config/goals.yaml drawable."""
    from sim_bridge.goals import GoalLibrary

    corner_of = {tuple(c): i for i, c in enumerate(CORNERS.tolist())}
    for goal in GoalLibrary.load().goals.values():
        taken = set()
        for fold in goal.folds:
            corners = {corner_of[p] for p in (tuple(fold.pick), tuple(fold.place)) if p in corner_of}
            assert not corners & taken, f"{goal.name} picks or lands on a corner already folded"
            taken |= corners


def test_bad_config_and_missing_ray_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="max_folds"):
        GenerationConfig(min_folds=3, max_folds=2)
    with pytest.raises(ShardError, match="--ray needs the optional dependency ray"):
        generate(tmp_path, 1, CONFIG, ray_address="127.0.0.1:6379", progress=False)
