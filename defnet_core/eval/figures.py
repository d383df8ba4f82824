"""The evaluation's figures (matplotlib, Agg): one per goal and a bar chart of Table 1.

Per goal, one row per method (its first finished trial): the start, the sub-goals of the method's
first plan (the decoded roadmap nodes and the goal, for the planning methods), the final state and
that trial's goal, all height maps on one colour scale.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from defnet_core.baselines import LABELS
from defnet_core.eval.tables import methods_in, table, tiers_in


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _first_finished(out_dir: Path, records: list[dict], method: str):
    """(record, images) of the method's lowest finished trial with images, or (None, None)."""
    from defnet_core.eval.runner import episode_name

    for record in sorted((r for r in records if r["method"] == method and r["status"] == "ok"), key=lambda r: r["trial"]):
        path = out_dir / "episodes" / f"{episode_name(method, record['goal'], record['trial'])}.npz"
        if path.is_file():
            with np.load(path) as data:
                return record, {k: data[k].astype(np.float32) for k in data.files}
    return None, None


def draw_goal_figure(out_dir, goal, records: list[dict], goal_observation) -> Path:
    """``goal_observation(trial)``: the goal's observation in that trial (None: none was made)."""
    plt = _pyplot()
    out_dir = Path(out_dir)
    rows = [(m, *_first_finished(out_dir, records, m)) for m in methods_in(records)]
    rows = [row for row in rows if row[1] is not None] or [(None, None, None)]
    n_sub = max([len(images["subgoals"]) for _, _, images in rows if images is not None] + [0])
    columns = ["start", *[f"sub-goal {i + 1}" for i in range(n_sub)], "final", "goal"]
    goals = [goal_observation(record["trial"] if record is not None else 0) for _, record, _ in rows]
    vmax = max([0.02] + [float(g.height.max()) for g in goals if g is not None])
    fig, axes = plt.subplots(len(rows), len(columns), figsize=(1.9 * len(columns), 2.0 * len(rows)), squeeze=False)
    for r, ((method, record, images), goal_obs) in enumerate(zip(rows, goals)):
        pictures = ([images["start"], *images["subgoals"], *[None] * (n_sub - len(images["subgoals"])), images["final"]]
                    if images is not None else [None] * (n_sub + 2))
        pictures.append(None if goal_obs is None else goal_obs.height)
        for c, (title, picture) in enumerate(zip(columns, pictures)):
            ax = axes[r, c]
            ax.set_xticks([])
            ax.set_yticks([])
            if picture is not None:
                ax.imshow(picture, cmap="viridis", vmin=0.0, vmax=vmax)
            if r == 0:
                ax.set_title(title, fontsize=8)
            if c == 0 and method is not None:
                ax.set_ylabel(f"{LABELS.get(method, method)}\n{record['error_mm']:.1f} mm, {record['n_actions']} act.",
                              fontsize=7)
        if images is not None:  # the executed actions on the start picture
            for action in record["actions"]:
                (pu, pv), (qu, qv) = action["pick_uv"], action["place_uv"]
                axes[r, 0].annotate("", xy=(qu, qv), xytext=(pu, pv),
                                    arrowprops=dict(color="red", arrowstyle="->", lw=1.0))
    # two lines: a 3-column figure is too narrow for it on one
    fig.suptitle(f"{goal.name} (tier {goal.tier}): height maps 0-{vmax * 1000:.0f} mm,\n"
                 f"first finished trial; arrows: the executed actions", fontsize=9)
    fig.tight_layout()
    path = out_dir / "figures" / f"{goal.name}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def draw_table1_chart(path, records: list[dict]) -> Path:
    """Grouped bars: mean particle distance error per tier and All, one bar per method, std whiskers."""
    plt = _pyplot()
    rows = table(records, "error_mm")
    columns = [*tiers_in(records), "All"]
    width = 0.8 / max(1, len(rows))
    fig, ax = plt.subplots(figsize=(1.6 * len(columns) + 2, 3.4))
    x = np.arange(len(columns))
    for i, (method, row) in enumerate(rows.items()):
        means = [row[c].mean if row[c].n else 0.0 for c in columns]
        stds = [row[c].std if row[c].n else 0.0 for c in columns]
        ax.bar(x + (i - (len(rows) - 1) / 2) * width, means, width, yerr=stds, capsize=2, label=LABELS.get(method, method))
    ax.set_xticks(x, [c if c == "All" else f"{c} fold{'s' if c != 1 else ''}" for c in columns])
    ax.set_ylabel("mean particle distance error (mm)")
    ax.set_title("Table 1")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
