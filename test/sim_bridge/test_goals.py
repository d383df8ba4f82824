import numpy as np
import pytest
import yaml

from defnet_core.config import ConfigError
from sim_bridge.fold_geometry import ideal_mirrored_fold
from sim_bridge.goals import FAMILIES, Fold, Goal, GoalError, GoalLibrary, fold_kind, goal_family

# the square's 8 symmetries, as maps of (s, t)
SYMMETRIES = {
    "identity": lambda s, t: (s, t),
    "s -> 1 - s": lambda s, t: (1 - s, t),
    "t -> 1 - t": lambda s, t: (s, 1 - t),
    "half turn": lambda s, t: (1 - s, 1 - t),
    "diagonal s <-> t": lambda s, t: (t, s),
    "anti-diagonal": lambda s, t: (1 - t, 1 - s),
    "quarter turn": lambda s, t: (1 - t, s),
    "quarter turn back": lambda s, t: (t, 1 - s),
}


def write(tmp_path, data):
    path = tmp_path / "goals.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_shipped_library_has_the_tiers():
    library = GoalLibrary.load()
    counts = {tier: len(goals) for tier, goals in library.by_tier().items()}
    assert sorted(counts) == [1, 2, 3, 4] and all(3 <= count <= 5 for count in counts.values())
    goal = library.get("diagonal_triangle")
    assert goal.tier == 1 and goal.folds == (Fold(pick=(0.0, 0.0), place=(1.0, 1.0)),)
    for goal in library.goals.values():
        assert len(goal.folds) == goal.tier


def ideal_result(goal, n: int = 41) -> np.ndarray:
    """(n * n, 3) material points of a unit towel after the goal's folds, each the ideal mirrored fold
    of its pick onto its place (fold_geometry), in the flat towel's (s, t) coordinates."""
    s, t = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    material = np.stack([s.ravel(), t.ravel()], axis=1)
    points = np.column_stack([material, np.zeros(len(material))])
    for fold in goal.folds:
        pick = points[np.argmin(np.linalg.norm(material - fold.pick, axis=1)), :2]
        points = ideal_mirrored_fold(points, pick, np.asarray(fold.place), layer_height=0.03)
    return points


def footprint(points, cell: float = 0.05) -> set:
    return set(map(tuple, np.floor(points[:, :2] / cell).astype(int).tolist()))


def transformed(goal, symmetry) -> Goal:
    return Goal(goal.name, goal.tier, tuple(Fold(pick=symmetry(*f.pick), place=symmetry(*f.place)) for f in goal.folds))


def fold_set(goal) -> list:
    """The goal's folds in no order (rounded, so that 1 - 0.45 and 0.55 are the same number)."""
    return sorted((tuple(round(c, 6) for c in f.pick), tuple(round(c, 6) for c in f.place)) for f in goal.folds)


def same_state(points, other_points) -> str | None:
    """Why two ideal results are the same goal state (their points within 0.01 on average, 3 mm on
    the 0.30 m towel, or their footprints overlapping by IoU 0.95 or more), else None."""
    distance = np.linalg.norm(points[:, :2] - other_points[:, :2], axis=1).mean()
    area, other_area = footprint(points), footprint(other_points)
    iou = len(area & other_area) / len(area | other_area)
    return f"{distance:.3f} apart, IoU {iou:.2f}" if distance <= 0.01 or iou >= 0.95 else None


def test_validation_goals_are_disjoint_from_the_evaluation_goals():
    # the validation goals choose the policy's settings, so none may be an evaluation goal under any of
    # the square's symmetries with its folds in any order, nor fold the towel where one does
    evaluation, validation = GoalLibrary.load(), GoalLibrary.load("validation_goals.yaml")
    assert not set(evaluation.goals) & set(validation.goals)
    results = {(name, sym): ideal_result(transformed(goal, symmetry))
               for name, goal in evaluation.goals.items() for sym, symmetry in SYMMETRIES.items()}
    for name, goal in validation.goals.items():
        points = ideal_result(goal)
        for other, other_goal in evaluation.goals.items():
            for sym, symmetry in SYMMETRIES.items():
                assert fold_set(goal) != fold_set(transformed(other_goal, symmetry)), \
                    f"{name} is {other} ({sym}, folds in some order)"
                why = same_state(points, results[other, sym])
                assert why is None, f"{name} folds {other} ({sym}) again: {why}"


def test_the_disjointness_checks_catch_a_mirrored_reorder_and_a_same_state():
    library = GoalLibrary.load()
    corners = library.get("all_corners_in")
    # mirrored across s <-> t and folded in reverse order: the same folds
    mirrored = Goal("m", 4, tuple(reversed(transformed(corners, SYMMETRIES["diagonal s <-> t"]).folds)))
    assert fold_set(mirrored) == fold_set(corners)
    # a half fold grasped at (0.25, 0) instead of the edge's middle: other folds, the same fold line
    off_middle = Goal("o", 1, (Fold((0.25, 0.0), (0.25, 1.0)),))
    half = library.get("half_fold")
    assert all(fold_set(off_middle) != fold_set(transformed(half, g)) for g in SYMMETRIES.values())
    assert same_state(ideal_result(off_middle), ideal_result(half)) == "0.000 apart, IoU 1.00"
    # the half fold stopped 0.08 short is another state: of the 41 rows of points, the 19 below
    # t = 0.46 land 0.08 from where the half fold lays them and the row at t = 0.475, which the half
    # fold moves to 0.525, stays; its footprint spans 12 rows of 0.05 cells (t from 0.45) where the
    # half fold's spans 11 (t from 0.5, the far edge's points at t = 1 in a row of their own)
    short, half_points = ideal_result(Goal("s", 1, (Fold((0.5, 0.0), (0.5, 0.92)),))), ideal_result(half)
    assert np.linalg.norm(short[:, :2] - half_points[:, :2], axis=1).mean() == pytest.approx((19 * 0.08 + 0.05) / 41)
    assert len({row for _, row in footprint(short)}) == 12 and len({row for _, row in footprint(half_points)}) == 11
    assert same_state(short, half_points) is None


def test_both_goal_files_hold_every_family_over_tiers_1_to_4():
    for path in ("goals.yaml", "validation_goals.yaml"):
        goals = GoalLibrary.load(path).goals.values()
        assert {goal.family for goal in goals} == set(FAMILIES), path
        assert {goal.tier for goal in goals} == {1, 2, 3, 4}, path
    library = GoalLibrary.load()
    assert {name: library.get(name).family for name in ("corner_in", "diagonal_triangle", "corner_to_edge",
                                                        "half_fold", "quarter_fold", "triangle_corners_in",
                                                        "half_fold_crease_corners_in")} == {
        "corner_in": "corners_in", "diagonal_triangle": "triangle", "corner_to_edge": "corner_to_edge",
        "half_fold": "half_fold", "quarter_fold": "half_fold", "triangle_corners_in": "triangle",
        "half_fold_crease_corners_in": "mixed"}


@pytest.mark.parametrize("pick, place, kind", [
    ((0.0, 0.0), (0.5, 0.5), "corner_to_centre"),
    ((1.0, 1.0), (0.45, 0.55), "corner_to_centre"),   # 0.07 from the centre
    ((1.0, 0.0), (0.0, 1.0), "corner_to_corner"),
    ((0.0, 0.0), (0.94, 0.94), "corner_to_corner"),   # 0.085 short
    ((0.0, 0.0), (0.92, 0.92), "other"),              # 0.113 short: beyond the 0.1
    ((0.0, 0.0), (0.5, 1.0), "corner_to_edge"),
    ((0.0, 0.0), (1.0, 0.5), "corner_to_edge"),
    ((1.0, 1.0), (0.5, 0.0), "corner_to_edge"),
    ((0.0, 0.0), (0.5, 0.91), "corner_to_edge"),
    ((0.0, 0.0), (0.5, 0.89), "other"),
    ((0.0, 0.0), (0.5, 0.0), "other"),                # the middle of an edge the corner touches
    ((0.0, 0.0), (1.0, 0.0), "other"),                # an adjacent corner
    ((0.5, 0.0), (0.5, 1.0), "half_fold"),
    ((1.0, 0.5), (0.0, 0.5), "half_fold"),
    ((0.5, 0.05), (0.5, 0.92), "half_fold"),
    ((0.5, 0.0), (1.0, 0.5), "other"),
    ((0.0, 0.5), (0.35, 0.85), "other"),              # a crease's corner folded in
    ((0.3, 0.3), (0.7, 0.7), "other"),
])
def test_fold_kind(pick, place, kind):
    assert fold_kind(Fold(pick=pick, place=place)) == kind


@pytest.mark.parametrize("kinds, family", [
    (("corner_to_centre",), "corners_in"),
    (("corner_to_centre",) * 4, "corners_in"),
    (("corner_to_corner", "corner_to_corner"), "triangle"),
    (("corner_to_corner", "corner_to_centre", "corner_to_centre"), "triangle"),
    (("half_fold", "half_fold", "corner_to_centre"), "half_fold"),
    (("corner_to_edge", "corner_to_centre"), "corner_to_edge"),
    (("corner_to_centre", "corner_to_edge"), "mixed"),   # a later fold of another kind
    (("corner_to_centre", "corner_to_centre", "half_fold"), "mixed"),
    (("half_fold", "other"), "mixed"),
    (("other",), "mixed"),
])
def test_goal_family(kinds, family):
    assert goal_family(kinds) == family


def test_goal_family_and_fold_kinds_properties():
    goal = Goal("g", 2, (Fold((0.0, 0.0), (1.0, 1.0)), Fold((1.0, 0.0), (0.5, 0.5))))
    assert goal.fold_kinds == ("corner_to_corner", "corner_to_centre") and goal.family == "triangle"
    with pytest.raises(ValueError, match="at least one fold"):
        goal_family(())


def test_the_ideal_result_catches_a_reordered_goal_and_a_reversed_stack():
    library = GoalLibrary.load()
    reordered = Goal("reordered", 4, tuple(reversed(library.get("all_corners_in").folds)))
    np.testing.assert_allclose(ideal_result(reordered)[:, :2], ideal_result(library.get("all_corners_in"))[:, :2])
    double = library.get("double_triangle")
    reversed_stack = Goal("reversed", 2, tuple(Fold(pick=(1 - f.pick[0], f.pick[1]), place=(1 - f.place[0], f.place[1]))
                                               for f in double.folds))
    # every point lands where it does in the double triangle; only the order of the layers differs,
    # which the height map does not show (in the simulator the two goal states lie 31 mm apart)
    reversed_points, double_points = ideal_result(reversed_stack), ideal_result(double)
    np.testing.assert_allclose(reversed_points[:, :2], double_points[:, :2], atol=1e-9)
    assert not np.allclose(reversed_points[:, 2], double_points[:, 2])


def test_user_file_loads(tmp_path):
    path = write(tmp_path, {"format": 1, "goals": {"my_fold": {"tier": 1, "folds": [{"pick": [1, 1], "place": [0.5, 0.5]}]}}})
    assert GoalLibrary.load(path).get("my_fold").folds[0].pick == (1.0, 1.0)


@pytest.mark.parametrize("goal, message", [
    ({"tier": 2, "folds": [{"pick": [0, 0], "place": [1, 1]}]}, "goal 'g': tier 2 needs 2 fold"),
    ({"tier": 1, "folds": [{"pick": [0, 0], "plac": [1, 1]}]}, r"goal 'g': folds\[0\]: expected"),
    ({"tier": 1, "folds": [{"pick": [1.2, 0], "place": [1, 1]}]}, r"folds\[0\]: pick \[1.2, 0\] must lie within"),
    ({"tier": 1, "folds": [{"pick": [0, 0], "place": [".5", 1]}]}, "place must be two numbers"),
    ({"tier": 1, "folds": [{"pick": [0, 0], "place": [1, 1]}], "colour": "red"}, r"unknown field\(s\) \['colour'\]"),
    ({"tier": 0, "folds": []}, "tier must be a positive integer, got 0"),
])
def test_malformed_goal_names_goal_and_field(tmp_path, goal, message):
    path = write(tmp_path, {"format": 1, "goals": {"g": goal}})
    with pytest.raises(GoalError, match=message):
        GoalLibrary.load(path)


def test_malformed_file(tmp_path):
    with pytest.raises(GoalError, match="format must be 1"):
        GoalLibrary.load(write(tmp_path, {"goals": {}}))
    path = tmp_path / "broken.yaml"
    path.write_text("goals: [unclosed")
    with pytest.raises(ConfigError, match="broken.yaml: not valid YAML"):
        GoalLibrary.load(path)


def test_unknown_goal_name_lists_the_known_ones():
    with pytest.raises(GoalError, match="unknown goal 'corner_inn'.*corner_in"):
        GoalLibrary.load().get("corner_inn")
