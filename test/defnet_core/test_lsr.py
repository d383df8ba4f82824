import numpy as np
import pytest

from defnet_core.config import ConfigError
from defnet_core.lsr import (LSRConfig, NoPathError, Roadmap, RoadmapBuildError, RoadmapFileError, build_roadmap,
                             plan_length_accuracy)

DIM = 16
A, B, C, D, E = range(5)
# a chain A-B-C-D and a branch B-E-D that rejoins it: A->D has two shortest paths (3 hops each)
EDGES = [(A, B), (B, C), (C, D), (B, E), (E, D)]
PAIRS_PER_DIRECTION = 6
NO_ACTION_PER_BLOB = 5


def _blobs(edges=EDGES, seed=0):
    """Latent pairs around 5 well-separated centres; action pairs along ``edges`` in both directions
    with action = (source, target, 10 source, 10 target) + noise; no-action pairs inside each blob."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(0.0, 3.0, (5, DIM))
    z0, z1, flags, actions = [], [], [], []
    for a, b in edges:
        for s, t in ((a, b), (b, a)):
            for _ in range(PAIRS_PER_DIRECTION):
                z0.append(centres[s] + rng.normal(0, 0.02, DIM))
                z1.append(centres[t] + rng.normal(0, 0.02, DIM))
                flags.append(1)
                actions.append(np.array([s, t, 10 * s, 10 * t]) + rng.normal(0, 0.1, 4))
    for c in range(5):
        for _ in range(NO_ACTION_PER_BLOB):
            z = centres[c] + rng.normal(0, 0.02, DIM)
            z0.append(z)
            z1.append(z + rng.normal(0, 0.005, DIM))
            flags.append(0)
            actions.append(np.zeros(4))
    return centres, np.array(z0), np.array(z1), np.array(flags), np.array(actions)


def _node_of_blob(roadmap, centres):
    return [roadmap.nearest_node(c) for c in centres]


def test_tuned_roadmap_recovers_the_clusters_and_their_edges():
    centres, z0, z1, flags, actions = _blobs()
    roadmap = build_roadmap(z0, z1, flags, LSRConfig(c_max=1), actions=actions)
    assert 0.0 <= roadmap.tau <= 3.0
    assert roadmap.graph.number_of_nodes() == 5 and roadmap.num_components == 1
    node = _node_of_blob(roadmap, centres)
    assert sorted(node) == [0, 1, 2, 3, 4]
    np.testing.assert_allclose(roadmap.node_latents[node], centres, atol=0.02)
    degree = {A: 1, B: 3, C: 2, D: 2, E: 2}
    for blob in range(5):  # members: 2 latents per action pair touching the blob's edges + no-action pairs
        expected = degree[blob] * 2 * PAIRS_PER_DIRECTION + 2 * NO_ACTION_PER_BLOB
        assert roadmap.node_sizes[node[blob]] == expected
    assert {frozenset((node[a], node[b])) for a, b in EDGES} == {frozenset(e) for e in roadmap.graph.edges}
    for a, b in EDGES:
        assert roadmap.graph.edges[node[a], node[b]]["weight"] == 2 * PAIRS_PER_DIRECTION
        np.testing.assert_allclose(roadmap.edge_action(node[a], node[b]), [a, b, 10 * a, 10 * b], atol=0.15)
        np.testing.assert_allclose(roadmap.edge_action(node[b], node[a]), [b, a, 10 * b, 10 * a], atol=0.15)


def test_plans_follow_the_known_shortest_paths():
    centres, z0, z1, flags, _ = _blobs()
    roadmap = build_roadmap(z0, z1, flags, LSRConfig(c_max=1))
    node = _node_of_blob(roadmap, centres)
    start = centres[A] + 0.05  # near, not on, the node
    unique = roadmap.plan(start, centres[C], rng=0)
    assert unique.paths == [[node[A], node[B], node[C]]] and unique.chosen == unique.paths[0]
    np.testing.assert_array_equal(unique.latents, roadmap.node_latents[unique.chosen])
    np.testing.assert_array_equal(unique.subgoal_latents[0], roadmap.node_latents[node[B]])

    two = roadmap.plan(start, centres[D], rng=0)
    assert sorted(two.paths) == sorted([[node[A], node[B], node[C], node[D]], [node[A], node[B], node[E], node[D]]])
    # the seeded choice is reproducible, and both paths are drawn over seeds
    assert all(roadmap.plan(start, centres[D], rng=0).chosen == two.chosen for _ in range(3))
    chosen = {tuple(roadmap.plan(start, centres[D], rng=np.random.default_rng(seed)).chosen) for seed in range(20)}
    assert chosen == {tuple(p) for p in two.paths}

    here = roadmap.plan(centres[E], centres[E] + 0.01, rng=0)
    assert here.is_empty and here.chosen == [node[E]] and len(here.subgoal_latents) == 0


def test_fixed_tau_and_pruning():
    centres, z0, z1, flags, _ = _blobs()
    # tau 0: every latent its own cluster; each action pair is then its own 2-node component
    fragmented = build_roadmap(z0, z1, flags, LSRConfig(tau=0.0, c_max=1000))
    assert fragmented.graph.number_of_edges() == int(flags.sum())
    assert fragmented.num_components == int(flags.sum())
    # edges need 13 pairs: every edge has 12, so nothing is left
    with pytest.raises(RoadmapBuildError, match="no edge is left"):
        build_roadmap(z0, z1, flags, LSRConfig(tau=2.0, min_edge_weight=13))
    # a cluster size limit above A's 22 latents removes A and nothing else
    pruned = build_roadmap(z0, z1, flags, LSRConfig(tau=2.0, min_cluster_size=23))
    assert pruned.graph.number_of_nodes() == 4 and pruned.graph.number_of_edges() == 4
    assert np.abs(pruned.node_latents - centres[A]).sum(axis=1).min() > 1.0


def test_disconnected_roadmap_and_c_max():
    centres, z0, z1, flags, _ = _blobs(edges=[(A, B), (C, D)])  # E only has no-action pairs
    roadmap = build_roadmap(z0, z1, flags, LSRConfig(tau=2.0, c_max=2))
    assert roadmap.graph.number_of_nodes() == 4  # E is isolated and pruned
    with pytest.raises(NoPathError, match="different components"):
        roadmap.plan(centres[A], centres[D])
    with pytest.raises(RoadmapBuildError, match="c_max=1"):
        build_roadmap(z0, z1, flags, LSRConfig(tau=2.0, c_max=1))


def test_save_load_round_trip(tmp_path):
    centres, z0, z1, flags, actions = _blobs()
    roadmap = build_roadmap(z0, z1, flags, LSRConfig(c_max=1, min_cluster_size=2), actions=actions)
    path = roadmap.save(tmp_path / "lsr.npz")
    assert [p.name for p in tmp_path.iterdir()] == ["lsr.npz"]
    loaded = Roadmap.load(path)
    assert loaded.config == roadmap.config and loaded.tau == roadmap.tau
    np.testing.assert_array_equal(loaded.node_latents, roadmap.node_latents)
    np.testing.assert_array_equal(loaded.node_sizes, roadmap.node_sizes)
    assert sorted(loaded.graph.edges(data="weight")) == sorted(roadmap.graph.edges(data="weight"))
    for a, b in roadmap.graph.edges:
        np.testing.assert_array_equal(loaded.edge_action(a, b), roadmap.edge_action(a, b))
    assert loaded.plan(centres[A], centres[D], rng=5).chosen == roadmap.plan(centres[A], centres[D], rng=5).chosen
    with pytest.raises(RoadmapFileError, match="missing.npz: roadmap file not found"):
        Roadmap.load(tmp_path / "missing.npz")
    (tmp_path / "cut.npz").write_bytes(path.read_bytes()[:200])  # a truncated file
    with pytest.raises(RoadmapFileError, match="cut.npz: not a readable roadmap"):
        Roadmap.load(tmp_path / "cut.npz")
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(RoadmapFileError, match="junk.npz: not a readable roadmap"):
        Roadmap.load(tmp_path / "junk.npz")


def test_save_load_without_actions(tmp_path):
    _, z0, z1, flags, _ = _blobs()
    roadmap = build_roadmap(z0, z1, flags, LSRConfig(tau=2.0))
    loaded = Roadmap.load(roadmap.save(tmp_path / "lsr.npz"))
    assert sorted(loaded.graph.edges) == sorted(roadmap.graph.edges) and loaded.graph.number_of_edges() == 5
    assert all(loaded.edge_action(a, b) is None and loaded.edge_action(b, a) is None for a, b in loaded.graph.edges)


def test_refusals_name_the_reason():
    with pytest.raises(RoadmapBuildError, match="empty dataset"):
        build_roadmap(np.zeros((0, DIM)), np.zeros((0, DIM)), np.zeros(0))
    same = np.ones((4, DIM))
    with pytest.raises(RoadmapBuildError, match="one single state"):
        build_roadmap(same, same, np.array([1, 1, 0, 1]))
    with pytest.raises(RoadmapBuildError, match="none of the 2 pairs is an action pair"):
        build_roadmap(np.zeros((2, DIM)), np.ones((2, DIM)), np.zeros(2))
    with pytest.raises(ValueError, match="action_flags must be 0 or 1"):
        build_roadmap(np.zeros((2, DIM)), np.ones((2, DIM)), np.array([0, 2]))
    with pytest.raises(ValueError, match="NaN"):
        build_roadmap(np.full((2, DIM), np.nan), np.ones((2, DIM)), np.ones(2))
    centres, z0, z1, flags, _ = _blobs()
    roadmap = build_roadmap(z0, z1, flags, LSRConfig(tau=2.0))
    with pytest.raises(ValueError, match=r"z_start must be a latent of dimension 16, got shape \(8,\)"):
        roadmap.plan(np.zeros(8), centres[A])
    with pytest.raises(ConfigError, match="tau_bounds"):
        LSRConfig(tau_bounds=(3.0, 1.0))
    with pytest.raises(ConfigError, match="min_edge_weight"):
        LSRConfig(min_edge_weight=0)


def test_tuning_finds_the_clusters_of_latents_much_smaller_than_the_bounds():
    # an early VAE: the whole latent cloud spans ~0.1 (L1) while tau_bounds is [0, 3]
    centres, z0, z1, flags, actions = _blobs()
    scale = 0.1 / np.abs(centres[:, None] - centres[None]).sum(axis=2).max()
    roadmap = build_roadmap(z0 * scale, z1 * scale, flags, LSRConfig(c_max=1), actions=actions)
    assert roadmap.tau < 0.1 and roadmap.num_components == 1
    assert roadmap.graph.number_of_edges() >= len(EDGES)


def _two_families(seed=0):
    """A chain of 3 states A -> B -> C seen by two families of episodes whose latents sit 0.6 apart
    (L1) inside each state's blob (centres 3 apart in every dimension): family 0 goes A0 -> B0 -> C0,
    family 1 A1 -> B1 -> C1, and nothing links the families."""
    rng = np.random.default_rng(seed)
    centres = np.arange(3)[:, None] * 3.0 * np.ones((3, DIM))
    offset = np.zeros(DIM)
    offset[0] = 0.3
    z0, z1 = [], []
    for family, sign in ((0, -1), (1, 1)):
        for s, t in ((0, 1), (1, 2)):
            for _ in range(PAIRS_PER_DIRECTION):
                z0.append(centres[s] + sign * offset + rng.normal(0, 0.01, DIM))
                z1.append(centres[t] + sign * offset + rng.normal(0, 0.01, DIM))
    return centres, offset, np.array(z0), np.array(z1), np.ones(len(z0), dtype=np.int64)


def test_plan_length_accuracy_counts_the_right_hop_counts_by_hand():
    centres, z0, z1, flags, _ = _blobs()
    roadmap = build_roadmap(z0, z1, flags, LSRConfig(c_max=1))
    # A->B (1 hop, right), A->C (2, right), A->D (3 hops, but listed as the 2nd state: wrong)
    sequences = [np.stack([centres[A], centres[B], centres[C]]), np.stack([centres[A], centres[D]])]
    assert plan_length_accuracy(roadmap, sequences) == pytest.approx(2 / 3)
    assert roadmap.plan_hops(centres[A], centres[D]) == 3
    with pytest.raises(ValueError, match="at least one sequence"):
        plan_length_accuracy(roadmap, [centres[:1]])


def test_tau_search_plans_merges_the_families_a_finer_cut_keeps_apart():
    centres, offset, z0, z1, flags = _two_families()
    # the finer cut, which -#edges prefers (4 edges against 2) when 2 components are allowed: two chains
    fine = build_roadmap(z0, z1, flags, LSRConfig(c_max=2, tau=0.3))
    assert fine.graph.number_of_nodes() == 6 and fine.graph.number_of_edges() == 4 and fine.num_components == 2
    # a held-out episode that starts in family 0 and ends in family 1 has no plan on it ...
    held_out = [np.stack([centres[0] - offset, centres[1] + offset, centres[2] + offset])]
    assert plan_length_accuracy(fine, held_out) == 0.0  # A0 -> B1 and A0 -> C1: no path
    # ... and the cut chosen on its plan lengths merges each state's two families: 3 nodes, 2 hops A->C
    by_plans = build_roadmap(z0, z1, flags, LSRConfig(c_max=2, tau_search="plans"), held_out=held_out)
    assert by_plans.graph.number_of_nodes() == 3 and by_plans.num_components == 1
    assert plan_length_accuracy(by_plans, held_out) == 1.0
    assert 0.6 <= by_plans.tau <= 3.0  # above the families' merge, at most tau_bounds' high
    with pytest.raises(RoadmapBuildError, match="held-out episodes"):
        build_roadmap(z0, z1, flags, LSRConfig(tau_search="plans"))
    with pytest.raises(ConfigError, match="tau_search"):
        LSRConfig(tau_search="edge")
