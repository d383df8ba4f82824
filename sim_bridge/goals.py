"""The goal library: named fold goals written as fold sequences in cloth-normalised coordinates.

The file format is documented at the top of ``config/goals.yaml`` and in the README. A goal file is
validated as a whole when it is loaded; every error names the file, the goal and the field.

Every goal has a fold family that tables can group by, derived from its folds. Each fold is of one
kind (:func:`fold_kind`), by where its pick and place lie in (s, t), each within ``KIND_TOLERANCE``
of the named point:

- ``corner_to_centre``: a corner onto the centre;
- ``corner_to_edge``: a corner onto the middle of an edge it does not touch;
- ``corner_to_corner``: a corner onto the opposite corner (a triangle);
- ``half_fold``: an edge's middle onto the opposite edge's middle;
- ``other``: anything else (a crease's corner folded in, a corner onto an adjacent one, ...).

The first fold names the goal's family (:func:`goal_family`): ``corners_in``, ``corner_to_edge``,
``triangle`` or ``half_fold``. A later fold of another kind than the first makes it ``mixed``,
except a corner onto the centre, which any family may add on top of its first fold; a goal whose
first fold is ``other`` is ``mixed`` too. So a triangle with corners folded in is a triangle, a half
fold folded in half again a half fold, a half fold with its crease's corners folded in mixed.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

from defnet_core.config import ConfigError, load_yaml, resolve_config_path

GOAL_FILE_FORMAT = 1
PICK_RANGE = (0.0, 1.0)    # a grasp must be on the towel
PLACE_RANGE = (-0.5, 1.5)  # a place may lie beyond the towel's edge
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_\-]*$")

FOLD_KINDS = ("corner_to_centre", "corner_to_edge", "corner_to_corner", "half_fold", "other")
FAMILIES = ("corners_in", "corner_to_edge", "triangle", "half_fold", "mixed")
# A pick or place within this of a corner, an edge's middle or the centre is at it: 3 cm on the
# 0.30 m towel, 2.5 standard deviations of the data generator's place noise (0.04), and far below
# the 0.5 between any two of those points, so no fold is of two kinds.
KIND_TOLERANCE = 0.1
_CORNERS = ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0))
_EDGE_MIDDLES = ((0.5, 0.0), (1.0, 0.5), (0.5, 1.0), (0.0, 0.5))
_CENTRE = (0.5, 0.5)
_FAMILY_OF_FIRST_KIND = {"corner_to_centre": "corners_in", "corner_to_edge": "corner_to_edge",
                         "corner_to_corner": "triangle", "half_fold": "half_fold"}


class GoalError(ConfigError):
    """A goal file, goal or goal name is invalid."""


@dataclass(frozen=True)
class Fold:
    """One single-arm fold: grasp material point ``pick``, put it where ``place`` was at the start."""

    pick: tuple[float, float]
    place: tuple[float, float]


def _at(point, target) -> bool:
    return math.dist(point, target) <= KIND_TOLERANCE


def fold_kind(fold: Fold) -> str:
    """The kind of ``fold`` (one of FOLD_KINDS), by its pick and place in (s, t); see the module's
    docstring."""
    for cs, ct in _CORNERS:
        if _at(fold.pick, (cs, ct)):
            if _at(fold.place, _CENTRE):
                return "corner_to_centre"
            if _at(fold.place, (1 - cs, 1 - ct)):
                return "corner_to_corner"
            # the middles of the two edges the corner does not touch
            if _at(fold.place, (0.5, 1 - ct)) or _at(fold.place, (1 - cs, 0.5)):
                return "corner_to_edge"
            return "other"
    for ms, mt in _EDGE_MIDDLES:
        if _at(fold.pick, (ms, mt)):
            return "half_fold" if _at(fold.place, (1 - ms, 1 - mt)) else "other"
    return "other"


def goal_family(kinds) -> str:
    """The family (one of FAMILIES) of a goal whose folds are of ``kinds`` in order: the first fold's,
    unless a later fold is of another kind than it and not a corner onto the centre (then mixed)."""
    kinds = tuple(kinds)
    if not kinds:
        raise ValueError("a goal has at least one fold")
    first = kinds[0]
    if first in _FAMILY_OF_FIRST_KIND and all(kind in (first, "corner_to_centre") for kind in kinds[1:]):
        return _FAMILY_OF_FIRST_KIND[first]
    return "mixed"


@dataclass(frozen=True)
class Goal:
    name: str
    tier: int
    folds: tuple[Fold, ...]
    description: str = ""

    @property
    def fold_kinds(self) -> tuple[str, ...]:
        """Each fold's kind (fold_kind), in order."""
        return tuple(fold_kind(fold) for fold in self.folds)

    @property
    def family(self) -> str:
        """The goal's fold family (goal_family of its fold kinds)."""
        return goal_family(self.fold_kinds)


def _point(value, field: str, bounds: tuple[float, float], where: str) -> tuple[float, float]:
    if (not isinstance(value, (list, tuple)) or len(value) != 2
            or not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in value)):
        raise GoalError(f"{where}: {field} must be two numbers [s, t], got {value!r}")
    s, t = float(value[0]), float(value[1])
    lo, hi = bounds
    if not all(math.isfinite(c) and lo <= c <= hi for c in (s, t)):
        raise GoalError(f"{where}: {field} {value!r} must lie within [{lo}, {hi}]^2")
    return (s, t)


def _parse_goal(name, spec, where: str) -> Goal:
    if not isinstance(name, str) or not _NAME.match(name):
        raise GoalError(f"{where}: goal name {name!r} must start with a letter and hold only letters, digits, _ or -")
    where = f"{where}: goal {name!r}"
    if not isinstance(spec, dict):
        raise GoalError(f"{where}: expected a mapping with tier and folds, got {spec!r}")
    unknown = sorted(set(spec) - {"tier", "folds", "description"})
    if unknown:
        raise GoalError(f"{where}: unknown field(s) {unknown}; known: ['description', 'folds', 'tier']")
    tier = spec.get("tier")
    if not isinstance(tier, int) or isinstance(tier, bool) or tier < 1:
        raise GoalError(f"{where}: tier must be a positive integer, got {tier!r}")
    folds_spec = spec.get("folds")
    if not isinstance(folds_spec, list) or not folds_spec:
        raise GoalError(f"{where}: folds must be a non-empty list, got {folds_spec!r}")
    if len(folds_spec) != tier:
        raise GoalError(f"{where}: tier {tier} needs {tier} fold(s), folds lists {len(folds_spec)}")
    folds = []
    for i, fold in enumerate(folds_spec):
        at = f"{where}: folds[{i}]"
        if not isinstance(fold, dict) or set(fold) != {"pick", "place"}:
            raise GoalError(f"{at}: expected {{pick: [s, t], place: [s, t]}}, got {fold!r}")
        folds.append(Fold(pick=_point(fold["pick"], "pick", PICK_RANGE, at),
                          place=_point(fold["place"], "place", PLACE_RANGE, at)))
    description = spec.get("description", "")
    if not isinstance(description, str):
        raise GoalError(f"{where}: description must be text, got {description!r}")
    return Goal(name=name, tier=tier, folds=tuple(folds), description=description)


@dataclass(frozen=True)
class GoalLibrary:
    goals: dict[str, Goal]
    path: Path

    @classmethod
    def load(cls, path="goals.yaml") -> "GoalLibrary":
        path = resolve_config_path(path)
        data = load_yaml(path)
        where = str(path)
        unknown = sorted(set(data) - {"format", "goals"})
        if unknown:
            raise GoalError(f"{where}: unknown top-level field(s) {unknown}; known: ['format', 'goals']")
        if data.get("format") != GOAL_FILE_FORMAT:
            raise GoalError(f"{where}: format must be {GOAL_FILE_FORMAT}, got {data.get('format')!r}")
        goals = data.get("goals")
        if not isinstance(goals, dict) or not goals:
            raise GoalError(f"{where}: goals must be a non-empty mapping of name -> goal")
        return cls(goals={name: _parse_goal(name, spec, where) for name, spec in goals.items()}, path=path)

    def get(self, name: str) -> Goal:
        if name not in self.goals:
            raise GoalError(f"unknown goal {name!r} in {self.path}; known: {', '.join(self.goals)}")
        return self.goals[name]

    def by_tier(self) -> dict[int, list[Goal]]:
        tiers: dict[int, list[Goal]] = {}
        for goal in self.goals.values():
            tiers.setdefault(goal.tier, []).append(goal)
        return dict(sorted(tiers.items()))
