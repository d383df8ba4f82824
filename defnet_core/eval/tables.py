"""The paper's tables from a list of episode records: a pure function of the records.

A record is the dict the runner writes per episode (runner.py, ``episodes/*.json``); what is read
here: ``method``, ``goal``, ``tier``, ``trial``, ``status`` ("ok" / "failed"), ``failure``,
``stop_reason``, ``n_actions``, ``error_mm``, ``iou``. Only "ok" episodes enter the statistics; the
failures are counted in a table of their own, so nothing is left out silently.

- Table 1: mean particle distance error (mm), mean +- std per tier and over all episodes ("All",
  pooled over every episode of the method, not the mean of the tier means), per method.
- Table 2: number of grasp-and-place actions per tier (mean +- std).
- Table 4: Table 1's rows of the ablations (lsr_apm, ffn_no_subgoals, defnet_no_iim, defnet).
- Mask IoU per tier (the paper's real-robot metric, Table 3 there), mean +- std.
- Paired differences: each method's error minus DeFNet's on the same (goal, trial), mean +- its
  standard error, per tier and All. Two methods whose difference is within twice its paired
  standard error are a tie.
- By fold family (the record's ``family``, when the goals have one): Table 1 per family.
- Episodes: per method, ok / failed counts and how the episodes stopped.

std is the population standard deviation over the episodes (numpy's default, ddof = 0), so one
episode gives 0; ``n`` is printed beside it in the CSV. The paired standard error is the sample
standard deviation of the differences (ddof = 1) over the square root of their count.
"""

from __future__ import annotations

import csv
import io
from collections import Counter
from dataclasses import dataclass

import numpy as np

from defnet_core.baselines import LABELS, METHODS

ABLATIONS = ("lsr_apm", "ffn_no_subgoals", "defnet_no_iim", "defnet")  # the paper's Table 4 order
EPISODE_COLUMNS = ("method", "goal", "tier", "family", "trial", "seed", "status", "failure", "stop_reason", "n_actions",
                   "error_mm", "iou", "goal_node_distance", "wall_s")


@dataclass(frozen=True)
class Stat:
    n: int
    mean: float
    std: float

    def text(self, digits: int) -> str:
        return f"{self.mean:.{digits}f} ± {self.std:.{digits}f}" if self.n else "–"


def _stat(values) -> Stat:
    values = np.asarray(list(values), dtype=np.float64)
    return Stat(len(values), float(values.mean()), float(values.std())) if len(values) else Stat(0, float("nan"), float("nan"))


def methods_in(records) -> list[str]:
    """The methods of the records, in METHODS' order (then any others, sorted)."""
    present = {r["method"] for r in records}
    return [m for m in METHODS if m in present] + sorted(present - set(METHODS))


def tiers_in(records) -> list[int]:
    return sorted({int(r["tier"]) for r in records})


def table(records, metric: str) -> dict[str, dict]:
    """{method: {tier: Stat, ..., "All": Stat}} of ``metric`` over the "ok" episodes."""
    ok = [r for r in records if r["status"] == "ok"]
    result = {}
    for method in methods_in(records):
        mine = [r for r in ok if r["method"] == method]
        row = {tier: _stat(r[metric] for r in mine if int(r["tier"]) == tier) for tier in tiers_in(records)}
        row["All"] = _stat(r[metric] for r in mine)
        result[method] = row
    return result


def _tier_label(tier) -> str:
    return "All" if tier == "All" else f"{tier} fold{'s' if tier != 1 else ''}"


def _markdown_table(title: str, rows: dict[str, dict], digits: int, columns: list) -> str:
    lines = [f"### {title}", "", "| method | " + " | ".join(_tier_label(c) for c in columns) + " |",
             "|---|" + "---|" * len(columns)]
    for method, row in rows.items():
        lines.append(f"| {LABELS.get(method, method)} | " + " | ".join(row[c].text(digits) for c in columns) + " |")
    return "\n".join(lines)


@dataclass(frozen=True)
class PairedDifference:
    n: int
    mean: float  # the method's error minus the reference's, on the same (goal, trial)
    se: float  # the paired standard error of ``mean`` (nan for fewer than two pairs)

    @property
    def tie(self) -> bool:
        """Within twice its paired standard error of zero (or too few pairs to tell)."""
        return not (self.n >= 2 and abs(self.mean) > 2 * self.se)

    def text(self, digits: int) -> str:
        if not self.n:
            return "–"
        mark = " (tie)" if self.tie else ""
        return f"{self.mean:+.{digits}f} ± {self.se:.{digits}f}{mark}"


def paired_difference(records, method: str, reference: str, metric: str = "error_mm", tier=None) -> PairedDifference:
    """``method``'s ``metric`` minus ``reference``'s over the (goal, trial) both finished (of ``tier``,
    None: all)."""
    ok = [r for r in records if r["status"] == "ok" and (tier is None or int(r["tier"]) == tier)]
    by_key = {m: {(r["goal"], r["trial"]): r[metric] for r in ok if r["method"] == m} for m in (method, reference)}
    keys = sorted(set(by_key[method]) & set(by_key[reference]))
    d = np.array([by_key[method][k] - by_key[reference][k] for k in keys], dtype=np.float64)
    if len(d) == 0:
        return PairedDifference(0, float("nan"), float("nan"))
    se = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) >= 2 else float("nan")
    return PairedDifference(len(d), float(d.mean()), se)


def families_in(records) -> list[str]:
    return sorted({r["family"] for r in records if r.get("family")})


def family_table(records, metric: str = "error_mm") -> dict[str, dict]:
    """{method: {family: Stat, ..., "All": Stat}} of ``metric`` over the "ok" episodes."""
    ok = [r for r in records if r["status"] == "ok"]
    result = {}
    for method in methods_in(records):
        mine = [r for r in ok if r["method"] == method]
        row = {family: _stat(r[metric] for r in mine if r.get("family") == family) for family in families_in(records)}
        row["All"] = _stat(r[metric] for r in mine)
        result[method] = row
    return result


def status_rows(records) -> dict[str, dict]:
    """{method: {"ok": n, "failed": n, "stop_reasons": Counter, "failures": Counter}}."""
    rows = {}
    for method in methods_in(records):
        mine = [r for r in records if r["method"] == method]
        rows[method] = {"ok": sum(r["status"] == "ok" for r in mine),
                        "failed": sum(r["status"] != "ok" for r in mine),
                        "stop_reasons": Counter(r["stop_reason"] for r in mine if r["status"] == "ok"),
                        "failures": Counter(r["failure"] for r in mine if r["status"] != "ok")}
    return rows


PROTOCOL_TITLES = {
    "same_start": "same_start: every trial's goal is the oracle's fold of that trial's own start",
    "fixed_goal": "fixed_goal: one goal image per goal, taken at another placement of the towel (the nominal one)",
}


def render_markdown(records, protocol: str | None = None) -> str:
    """tables.md: Tables 1, 2, 4, mask IoU, the paired differences to DeFNet, the fold families and the
    episode counts, under a line naming the protocol."""
    records = list(records)
    tiers = tiers_in(records)
    errors = table(records, "error_mm")
    ablations = {m: errors[m] for m in ABLATIONS if m in errors}
    parts = [f"Protocol {PROTOCOL_TITLES.get(protocol, protocol)}."] if protocol else []
    parts += [
        _markdown_table("Table 1: mean particle distance error (mm)", errors, 2, [*tiers, "All"]),
        _markdown_table("Table 2: number of grasp-and-place actions", table(records, "n_actions"), 2, tiers),
        _markdown_table("Table 4: ablations, mean particle distance error (mm)", ablations, 2, [*tiers, "All"])
        if ablations else "### Table 4: ablations\n\nnone of the ablation methods was run",
        _markdown_table("Mask IoU with the goal", table(records, "iou"), 3, [*tiers, "All"]),
    ]
    others = [m for m in methods_in(records) if m != "defnet"]
    if "defnet" in errors and others:
        columns = [*tiers, "All"]
        rows = {m: {c: paired_difference(records, m, "defnet", tier=None if c == "All" else c) for c in columns}
                for m in others}
        parts.append(_markdown_table("Paired differences to DeFNet: error minus DeFNet's on the same goal and trial "
                                     "(mm, mean ± standard error; a tie within twice it)", rows, 2, columns))
    families = families_in(records)
    if families:
        lines = ["### Mean particle distance error (mm) by fold family", "",
                 "| method | " + " | ".join([*families, "All"]) + " |", "|---|" + "---|" * (len(families) + 1)]
        for method, row in family_table(records).items():
            lines.append(f"| {LABELS.get(method, method)} | " + " | ".join(row[c].text(2) for c in [*families, "All"])
                         + " |")
        parts.append("\n".join(lines))
    lines = ["### Episodes", "", "| method | ok | failed | stop reasons (ok episodes) |", "|---|---|---|---|"]
    for method, row in status_rows(records).items():
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(row["stop_reasons"].items())) or "–"
        lines.append(f"| {LABELS.get(method, method)} | {row['ok']} | {row['failed']} | {reasons} |")
    failures = [(LABELS.get(m, m), reason, count) for m, row in status_rows(records).items()
                for reason, count in sorted(row["failures"].items())]
    if failures:
        lines += ["", "Failed episodes (left out of the statistics):", ""]
        lines += [f"- {method}: {count} x {reason}" for method, reason, count in failures]
    parts.append("\n".join(lines))
    return "\n\n".join(parts) + "\n"


def render_csv(records) -> str:
    """tables.csv: one row per (table, method, tier) with n, mean and std (long format)."""
    records = list(records)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["table", "method", "tier", "n", "mean", "std"])
    for name, metric in (("error_mm", "error_mm"), ("n_actions", "n_actions"), ("iou", "iou")):
        for method, row in table(records, metric).items():
            for tier, stat in row.items():
                writer.writerow([name, method, tier, stat.n, f"{stat.mean:.6g}", f"{stat.std:.6g}"])
    return out.getvalue()


def episodes_csv(records) -> str:
    """episodes.csv: one row per episode, sorted by method, goal, trial."""
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=EPISODE_COLUMNS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    order = {m: i for i, m in enumerate(methods_in(records))}
    for record in sorted(records, key=lambda r: (order[r["method"]], r["goal"], r["trial"])):
        writer.writerow({k: record.get(k) for k in EPISODE_COLUMNS})
    return out.getvalue()
