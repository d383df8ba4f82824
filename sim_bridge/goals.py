"""The goal library: named fold goals written as fold sequences in cloth-normalised coordinates.

The file format is documented at the top of ``config/goals.yaml`` and in the README. A goal file is
validated as a whole when it is loaded; every error names the file, the goal and the field.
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


class GoalError(ConfigError):
    """A goal file, goal or goal name is invalid."""


@dataclass(frozen=True)
class Fold:
    """One single-arm fold: grasp material point ``pick``, put it where ``place`` was at the start."""

    pick: tuple[float, float]
    place: tuple[float, float]


@dataclass(frozen=True)
class Goal:
    name: str
    tier: int
    folds: tuple[Fold, ...]
    description: str = ""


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
