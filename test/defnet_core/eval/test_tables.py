"""The tables from a small synthetic results set, means and stds worked out by hand."""

import csv
import io

from defnet_core.eval.tables import episodes_csv, render_csv, render_markdown, table


def record(method, goal, tier, trial, error, actions, iou, status="ok", failure=None, stop="plan_empty"):
    return {"method": method, "goal": goal, "tier": tier, "trial": trial, "seed": 100 + trial, "status": status,
            "failure": failure, "stop_reason": stop if status == "ok" else None, "n_actions": actions,
            "error_mm": error, "iou": iou, "wall_s": 1.0}


RECORDS = [
    record("oracle", "corner_in", 1, 0, 1.0, 1, 1.0, stop="sequence_done"),
    record("defnet", "corner_in", 1, 0, 2.0, 1, 0.9),
    record("defnet", "corner_in", 1, 1, 4.0, 1, 0.7, stop="action_too_short"),
    record("defnet", "double_triangle", 2, 0, 6.0, 2, 0.5),
    record("defnet", "double_triangle", 2, 1, None, None, None, status="failed", failure="SimulationUnstable: boom"),
    record("oracle", "double_triangle", 2, 0, None, None, None, status="failed", failure="SimulationUnstable: boom"),
]


def test_statistics_by_hand():
    errors = table(RECORDS, "error_mm")
    assert list(errors) == ["defnet", "oracle"]  # METHODS' order
    # defnet tier 1: 2, 4 -> 3 +- 1; tier 2: 6 (the failed trial is left out); All: 2, 4, 6 -> 4 +- sqrt(8/3)
    assert (errors["defnet"][1].n, errors["defnet"][1].mean, errors["defnet"][1].std) == (2, 3.0, 1.0)
    assert (errors["defnet"][2].n, errors["defnet"][2].mean, errors["defnet"][2].std) == (1, 6.0, 0.0)
    assert errors["defnet"]["All"].mean == 4.0 and abs(errors["defnet"]["All"].std - (8 / 3) ** 0.5) < 1e-12
    assert errors["oracle"][2].n == 0


def test_markdown_tables():
    text = render_markdown(RECORDS)
    assert "| method | 1 fold | 2 folds | All |" in text
    assert "| DeFNet | 3.00 ± 1.00 | 6.00 ± 0.00 | 4.00 ± 1.63 |" in text
    assert "| Oracle (scripted folds) | 1.00 ± 0.00 | – | 1.00 ± 0.00 |" in text
    # Table 2 has no All column: the number of actions per tier
    assert "| DeFNet | 1.00 ± 0.00 | 2.00 ± 0.00 |\n" in text
    # mask IoU: tier 1 0.9, 0.7 -> 0.800 +- 0.100; All 0.9, 0.7, 0.5 -> 0.700 +- 0.163
    assert "| DeFNet | 0.800 ± 0.100 | 0.500 ± 0.000 | 0.700 ± 0.163 |" in text
    table4 = text.split("### Table 4")[1].split("###")[0]
    assert "DeFNet" in table4 and "Oracle" not in table4
    assert "| DeFNet | 3 | 1 | action_too_short 1, plan_empty 2 |" in text
    assert "- DeFNet: 1 x SimulationUnstable: boom" in text and "- Oracle (scripted folds): 1 x SimulationUnstable: boom" in text


def test_csv_outputs():
    rows = list(csv.DictReader(io.StringIO(render_csv(RECORDS))))
    row = next(r for r in rows if (r["table"], r["method"], r["tier"]) == ("error_mm", "defnet", "All"))
    assert (row["n"], float(row["mean"]), round(float(row["std"]), 4)) == ("3", 4.0, 1.633)
    assert next(r for r in rows if (r["table"], r["method"], r["tier"]) == ("error_mm", "oracle", "2"))["n"] == "0"
    episodes = list(csv.DictReader(io.StringIO(episodes_csv(RECORDS))))
    assert [(e["method"], e["goal"], e["trial"]) for e in episodes] == [
        ("defnet", "corner_in", "0"), ("defnet", "corner_in", "1"), ("defnet", "double_triangle", "0"),
        ("defnet", "double_triangle", "1"), ("oracle", "corner_in", "0"), ("oracle", "double_triangle", "0")]
    assert episodes[3]["status"] == "failed" and episodes[3]["failure"] == "SimulationUnstable: boom"


def test_no_ablation_run_says_so():
    assert "none of the ablation methods was run" in render_markdown([r for r in RECORDS if r["method"] == "oracle"])


def test_paired_differences_by_hand():
    from defnet_core.eval.tables import paired_difference

    records = [record("defnet", "g", 1, t, e, 1, 1.0) for t, e in enumerate([2.0, 4.0, 6.0])]
    records += [record("ffn_no_subgoals", "g", 1, t, e, 1, 1.0) for t, e in enumerate([3.0, 6.0, 7.0])]
    records.append(record("ffn_no_subgoals", "g", 1, 3, 9.0, 1, 1.0))  # no DeFNet trial 3: not a pair
    # differences 1, 2, 1: mean 4/3, sample std sqrt(1/3), se sqrt(1/3) / sqrt(3) = 1/3
    d = paired_difference(records, "ffn_no_subgoals", "defnet")
    assert d.n == 3 and abs(d.mean - 4 / 3) < 1e-12 and abs(d.se - 1 / 3) < 1e-12
    assert not d.tie  # 1.33 > 2 x 0.33
    assert d.text(2) == "+1.33 ± 0.33"
    same = paired_difference(records, "defnet", "defnet")
    assert same.mean == 0.0 and same.tie
    text = render_markdown(records, "same_start")
    assert text.startswith("Protocol same_start: every trial's goal is the oracle's fold of that trial's own start.")
    assert "| FFN without sub-goals | +1.33 ± 0.33 | +1.33 ± 0.33 |" in text


def test_family_table():
    from defnet_core.eval.tables import family_table

    records = [dict(record("defnet", "a", 1, 0, 2.0, 1, 1.0), family="corners_in"),
               dict(record("defnet", "b", 1, 0, 6.0, 1, 1.0), family="half_fold"),
               dict(record("defnet", "c", 2, 0, 4.0, 2, 1.0), family="half_fold")]
    rows = family_table(records)
    assert rows["defnet"]["corners_in"].mean == 2.0 and rows["defnet"]["half_fold"].mean == 5.0
    assert "| DeFNet | 2.00 ± 0.00 | 5.00 ± 1.00 | 4.00 ± 1.63 |" in render_markdown(records)
