"""The Latent Space Roadmap (LSR-v2) of the FPM: build over training latents, plan between latents.

REFERENCE.md, "Latent Space Roadmap" (visual-action-planning/lsr-v2-code, lsrv2.py), paper Sec.
"Folding planning module":

1. every training latent is a state; an action pair (a = 1) links its two states;
2. average-linkage clustering of all latents under the L1 metric (scipy ``linkage``), the
   dendrogram cut at distance ``tau`` (``fcluster``);
3. one roadmap node per cluster at the mean of its latents; an edge between two clusters when any
   action pair links a member of one to a member of the other, with weight = the number of such
   pairs and the mean action of the pairs in each direction; an action pair inside one cluster
   links no two states and adds nothing (no self-loops);
4. pruning: edges of weight < ``min_edge_weight``, then clusters of fewer than
   ``min_cluster_size`` latents, then nodes left without edges;
5. ``tau`` tuned in ``tau_bounds`` by bounded scalar minimisation of f(tau) = -#edges when the
   roadmap has at most ``c_max`` connected components. The upper bound is capped at the
   dendrogram's highest merge: above it f is constant (one cluster), and a search over [0, 3] on
   latents whose merges all lie below 0.1 (an early VAE) would never sample a cut that splits them. The reference returns +inf otherwise; a
   bounded Brent search cannot compare infinities, so we return the finite penalty
   1 + (#components - c_max): worse than every feasible value (those are <= 0) and growing with the
   violation, which points the search back to feasible taus.
   ``tau_search: plans`` replaces this objective by the one the FPM is judged on (issue 3, item 11):
   of ``tau_candidates`` cuts spread geometrically between the lowest and the highest merge, the
   one whose roadmap gives the most held-out episodes (start s_0, state s_k after k folds) a plan of
   exactly k hops; ties go to the larger tau (fewer nodes). -#edges favours the finest cut that
   keeps c_max components, which on a dataset of distinct episodes leaves one chain of nodes per
   episode and plans through whichever chain lies nearest.

Planning: the nodes nearest (L1) to the start and goal latents, all shortest paths (fewest hops,
``networkx.all_shortest_paths``), one chosen with a seeded generator; the node latents along it are
what the VAE decodes to sub-goal images.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

import networkx as nx
import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.optimize import minimize_scalar

from defnet_core.config import from_dict, require
from defnet_core.models.checkpoint import atomic_write

ROADMAP_FORMAT = 1
TAU_SEARCHES = ("edges", "plans")


@dataclass(frozen=True)
class LSRConfig:
    c_max: int = 80  # DeFNet's setting (REFERENCE.md)
    tau_bounds: tuple[float, float] = (0.0, 3.0)
    tau: float | None = None  # a fixed cut; None tunes it in tau_bounds
    min_edge_weight: int = 1
    min_cluster_size: int = 1
    tau_search: str = "edges"  # TAU_SEARCHES: LSR-v2's -#edges objective, or held-out plan lengths
    tau_candidates: int = 32  # cuts tried by tau_search "plans"

    def __post_init__(self):
        require(isinstance(self.c_max, int) and self.c_max >= 1, f"c_max must be a positive int, got {self.c_max!r}")
        require(len(self.tau_bounds) == 2 and all(math.isfinite(b) for b in self.tau_bounds)
                and 0 <= self.tau_bounds[0] < self.tau_bounds[1],
                f"tau_bounds must be two finite numbers 0 <= low < high, got {self.tau_bounds!r}")
        require(self.tau is None or (math.isfinite(self.tau) and self.tau >= 0),
                f"tau must be None (tune) or a finite number >= 0, got {self.tau!r}")
        require(isinstance(self.min_edge_weight, int) and self.min_edge_weight >= 1,
                f"min_edge_weight must be an int >= 1, got {self.min_edge_weight!r}")
        require(isinstance(self.min_cluster_size, int) and self.min_cluster_size >= 1,
                f"min_cluster_size must be an int >= 1, got {self.min_cluster_size!r}")
        require(self.tau_search in TAU_SEARCHES, f"tau_search must be one of {TAU_SEARCHES}, got {self.tau_search!r}")
        require(isinstance(self.tau_candidates, int) and self.tau_candidates >= 2,
                f"tau_candidates must be an int >= 2, got {self.tau_candidates!r}")


class RoadmapBuildError(ValueError):
    """The data cannot give a roadmap (empty, one state, no action pairs, nothing left after pruning)."""


class RoadmapFileError(ValueError):
    """A roadmap file is missing or unreadable; names the file."""


class NoPathError(ValueError):
    """Start and goal lie in different connected components of the roadmap."""


@dataclass
class Plan:
    start_node: int
    goal_node: int
    paths: list[list[int]]  # all shortest paths (node ids), sorted
    chosen: list[int]  # the one drawn; starts at start_node, ends at goal_node
    latents: np.ndarray  # (len(chosen), D) node latents along ``chosen``

    @property
    def subgoal_latents(self) -> np.ndarray:
        """The latents after the start node: decode the first for the next sub-goal image."""
        return self.latents[1:]

    @property
    def is_empty(self) -> bool:
        """Start node == goal node: nothing left to do (the IIM's stop condition)."""
        return len(self.chosen) <= 1


class Roadmap:
    """The built roadmap: ``graph`` has nodes 0..K-1 (node k's latent is ``node_latents[k]``, its number of
    member latents ``node_sizes[k]``) and undirected edges with a ``weight``; ``edge_action`` gives the
    mean action per direction."""

    def __init__(self, node_latents: np.ndarray, node_sizes: np.ndarray, edges: np.ndarray, edge_weights: np.ndarray,
                 directed_actions: dict[tuple[int, int], np.ndarray], tau: float, config: LSRConfig):
        self.node_latents = np.asarray(node_latents, dtype=np.float64)
        self.node_sizes = np.asarray(node_sizes, dtype=np.int64)
        self.tau = float(tau)
        self.config = config
        self.graph = nx.Graph()
        self.graph.add_nodes_from(range(len(self.node_latents)))
        for (a, b), w in zip(np.asarray(edges, dtype=np.int64).reshape(-1, 2), edge_weights):
            self.graph.add_edge(int(a), int(b), weight=int(w))
        self._actions = {(int(a), int(b)): np.asarray(v, dtype=np.float64) for (a, b), v in directed_actions.items()}

    @property
    def latent_dim(self) -> int:
        return self.node_latents.shape[1]

    @property
    def num_components(self) -> int:
        return nx.number_connected_components(self.graph)

    def edge_action(self, src: int, dst: int) -> np.ndarray | None:
        """Mean recorded action of the pairs that went from cluster ``src`` to ``dst``, if any."""
        return self._actions.get((src, dst))

    def nearest_node(self, z) -> int:
        z = self._check_latent(z, "latent")
        return int(np.argmin(np.abs(self.node_latents - z).sum(axis=1)))

    def plan(self, z_start, z_goal, rng=None) -> Plan:
        """All shortest paths between the nodes nearest to ``z_start`` and ``z_goal``, one drawn with
        ``rng`` (a numpy Generator or a seed)."""
        start = self.nearest_node(self._check_latent(z_start, "z_start"))
        goal = self.nearest_node(self._check_latent(z_goal, "z_goal"))
        if not nx.has_path(self.graph, start, goal):
            raise NoPathError(f"no path in the roadmap from node {start} (nearest to the start) to node {goal} "
                              f"(nearest to the goal): they lie in different components of {self.num_components}")
        paths = sorted(nx.all_shortest_paths(self.graph, start, goal))  # sorted: the draw depends only on rng
        chosen = paths[int(np.random.default_rng(rng).integers(len(paths)))]
        return Plan(start_node=start, goal_node=goal, paths=paths, chosen=chosen, latents=self.node_latents[chosen])

    def plan_hops(self, z_start, z_goal) -> int | None:
        """Hops of the shortest plan from ``z_start`` to ``z_goal`` (every shortest path has them), or
        None when no path joins them."""
        start = self.nearest_node(self._check_latent(z_start, "z_start"))
        goal = self.nearest_node(self._check_latent(z_goal, "z_goal"))
        try:
            return int(nx.shortest_path_length(self.graph, start, goal))
        except nx.NetworkXNoPath:
            return None

    def _check_latent(self, z, name: str) -> np.ndarray:
        z = np.asarray(z, dtype=np.float64)
        if z.ndim == 2 and z.shape[0] == 1:
            z = z[0]
        if z.shape != (self.latent_dim,):
            raise ValueError(f"{name} must be a latent of dimension {self.latent_dim}, got shape {z.shape}")
        if not np.isfinite(z).all():
            raise ValueError(f"{name} contains NaN or infinite values")
        return z

    # --- persistence: one .npz, readable without the dataset ---------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        edges = np.array(sorted(self.graph.edges()), dtype=np.int64).reshape(-1, 2)
        weights = np.array([self.graph.edges[a, b]["weight"] for a, b in edges], dtype=np.int64)
        directions = sorted(self._actions)
        arrays = {
            "format": np.array(ROADMAP_FORMAT),
            "config": np.array(json.dumps(asdict(self.config))),
            "tau": np.array(self.tau),
            "node_latents": self.node_latents,
            "node_sizes": self.node_sizes,
            "edges": edges,
            "edge_weights": weights,
            "action_directions": np.array(directions, dtype=np.int64).reshape(-1, 2),
            "action_means": (np.array([self._actions[d] for d in directions], dtype=np.float64) if directions
                             else np.zeros((0, 0))),
        }

        def write(temp: str) -> None:
            with open(temp, "wb") as f:  # a file object: np.savez would append ".npz" to a name
                np.savez_compressed(f, **arrays)

        return atomic_write(path, write)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Roadmap":
        path = Path(path)
        if not path.is_file():
            raise RoadmapFileError(f"{path}: roadmap file not found")
        try:
            with np.load(path, allow_pickle=False) as data:
                if int(data["format"]) != ROADMAP_FORMAT:
                    raise ValueError(f"format {int(data['format'])}, expected {ROADMAP_FORMAT}")
                config = from_dict(LSRConfig, json.loads(str(data["config"])), f"{path}: config")
                directed = {tuple(int(i) for i in d): m for d, m in zip(data["action_directions"], data["action_means"])}
                return cls(data["node_latents"], data["node_sizes"], data["edges"], data["edge_weights"], directed,
                           float(data["tau"]), config)
        except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
            raise RoadmapFileError(f"{path}: not a readable roadmap ({exc})") from exc


def plan_length_accuracy(roadmap: Roadmap, sequences) -> float:
    """Share of the (s_0, s_k) pairs, k = 1 .. n of every latent sequence s_0 .. s_n (one episode's
    states, (n+1, D)), whose roadmap plan has exactly k hops; a pair with no path counts as wrong."""
    right = [roadmap.plan_hops(states[0], states[k]) == k for states in sequences for k in range(1, len(states))]
    if not right:
        raise ValueError("plan_length_accuracy needs at least one sequence of two or more states")
    return float(np.mean(right))


def build_roadmap(z0, z1, action_flags, config: LSRConfig | None = None, actions=None, held_out=None) -> Roadmap:
    """The roadmap of N transition pairs: ``z0``/``z1`` (N, D) latents before/after, ``action_flags``
    (N,) 1 for action pairs and 0 for no-action pairs, ``actions`` (N, A) optional (e.g. pick and place
    pixels) averaged per edge direction. ``held_out``: the latent sequences of episodes left out of the
    pairs, which ``tau_search: plans`` scores its cuts on (plan_length_accuracy)."""
    config = config or LSRConfig()
    z0, z1 = np.asarray(z0, dtype=np.float64), np.asarray(z1, dtype=np.float64)
    flags = np.asarray(action_flags)
    if z0.ndim != 2 or z0.shape != z1.shape or flags.shape != (z0.shape[0],):
        raise ValueError(f"z0 {z0.shape} and z1 {z1.shape} must be (N, D) and action_flags {flags.shape} (N,)")
    if not (np.isfinite(z0).all() and np.isfinite(z1).all()):
        raise ValueError("latents contain NaN or infinite values")
    if not np.isin(flags, (0, 1)).all():
        raise ValueError(f"action_flags must be 0 or 1, got values {sorted(set(np.unique(flags).tolist()) - {0, 1})}")
    flags = flags.astype(bool)
    if actions is not None:
        actions = np.asarray(actions, dtype=np.float64)
        if actions.ndim != 2 or actions.shape[0] != z0.shape[0] or not np.isfinite(actions).all():
            raise ValueError(f"actions must be finite (N={z0.shape[0]}, A), got shape {actions.shape}")

    n = z0.shape[0]
    if n == 0:
        raise RoadmapBuildError("cannot build a roadmap from an empty dataset (0 transition pairs)")
    if not flags.any():
        raise RoadmapBuildError(f"cannot build a roadmap: none of the {n} pairs is an action pair, so no edge links two states")
    latents = np.concatenate([z0, z1])
    if len(np.unique(latents, axis=0)) < 2:
        raise RoadmapBuildError(f"cannot build a roadmap: all {2 * n} latents are one single state")

    dendrogram = linkage(latents, method="average", metric="cityblock")

    def build_at(tau: float) -> Roadmap:
        return _cluster_roadmap(latents, fcluster(dendrogram, t=tau, criterion="distance"), flags, actions, tau, config)

    low, high = config.tau_bounds
    # above the highest merge every latent is one cluster: searching there only wastes the search
    high = min(high, float(dendrogram[:, 2].max()))
    tau = config.tau
    if tau is None and config.tau_search == "plans":
        if not held_out or not any(len(states) >= 2 for states in held_out):
            raise RoadmapBuildError("tau_search 'plans' needs held-out episodes of two or more states to score the cuts on")
        merges = dendrogram[:, 2]
        lowest = max(low, float(merges[merges > 0].min()) if (merges > 0).any() else high)
        best = None
        for candidate in np.geomspace(lowest, max(high, lowest * (1 + 1e-9)), config.tau_candidates):
            roadmap = build_at(float(candidate))
            if roadmap.graph.number_of_edges() == 0 or roadmap.num_components > config.c_max:
                continue
            score = plan_length_accuracy(roadmap, held_out)
            if best is None or score >= best[0]:  # >=: a tie goes to the larger tau
                best = (score, float(candidate))
        if best is None:
            raise RoadmapBuildError(f"cannot build a roadmap: none of the {config.tau_candidates} cuts in "
                                    f"[{lowest:.4g}, {high:.4g}] keeps an edge within c_max={config.c_max} components")
        tau = best[1]
    elif tau is None:
        def objective(t: float) -> float:
            roadmap = build_at(t)
            excess = roadmap.num_components - config.c_max
            return -float(roadmap.graph.number_of_edges()) if excess <= 0 else 1.0 + excess

        tau = float(minimize_scalar(objective, bounds=(low, max(high, low + 1e-9)), method="bounded").x)
    roadmap = build_at(tau)
    if roadmap.graph.number_of_edges() == 0:
        raise RoadmapBuildError(f"cannot build a roadmap: no edge is left after clustering at tau={tau:.4g} and pruning "
                                f"(min_edge_weight={config.min_edge_weight}, min_cluster_size={config.min_cluster_size})")
    if roadmap.num_components > config.c_max:
        raise RoadmapBuildError(f"cannot build a roadmap: the best tau={tau:.4g} leaves {roadmap.num_components} "
                                f"connected components, more than c_max={config.c_max}")
    return roadmap


def _cluster_roadmap(latents: np.ndarray, labels: np.ndarray, flags: np.ndarray, actions: np.ndarray | None,
                     tau: float, config: LSRConfig) -> Roadmap:
    """Phases 3 and 4 of the build for one cut: cluster nodes, action edges, pruning, relabelling."""
    n = len(flags)
    labels = labels - 1  # fcluster numbers clusters from 1
    sizes = np.bincount(labels)
    means = np.zeros((len(sizes), latents.shape[1]))
    np.add.at(means, labels, latents)
    means /= sizes[:, None]

    src, dst = labels[:n][flags], labels[n:][flags]
    between = src != dst
    pair_actions = actions[flags][between] if actions is not None else None
    graph = nx.Graph()
    directed: dict[tuple[int, int], list[np.ndarray]] = {}
    for i, (a, b) in enumerate(zip(src[between].tolist(), dst[between].tolist())):
        weight = graph.edges[a, b]["weight"] + 1 if graph.has_edge(a, b) else 1
        graph.add_edge(a, b, weight=weight)
        if pair_actions is not None:
            directed.setdefault((a, b), []).append(pair_actions[i])

    graph.remove_edges_from([(a, b) for a, b, w in graph.edges(data="weight") if w < config.min_edge_weight])
    graph.remove_nodes_from([c for c in list(graph.nodes) if sizes[c] < config.min_cluster_size])
    graph.remove_nodes_from(list(nx.isolates(graph)))

    kept = sorted(graph.nodes)
    new_id = {old: new for new, old in enumerate(kept)}
    edges = np.array([(new_id[a], new_id[b]) for a, b in graph.edges], dtype=np.int64).reshape(-1, 2)
    weights = np.array([w for _, _, w in graph.edges(data="weight")], dtype=np.int64)
    directed_means = {(new_id[a], new_id[b]): np.mean(v, axis=0) for (a, b), v in directed.items() if graph.has_edge(a, b)}
    return Roadmap(means[kept].reshape(len(kept), latents.shape[1]), sizes[kept], edges, weights, directed_means, tau, config)
