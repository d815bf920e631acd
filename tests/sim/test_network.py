from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cpih_net.errors import ScenarioError
from cpih_net.sim.network import (
    Network,
    check_resilience,
    complete,
    erdos_renyi,
    from_edge_list,
    k_nearest,
    make_network,
    paper_bound,
    random_geometric,
    ring_lattice,
    sharp_bound,
)
from cpih_net.sim.random import stream
from cpih_net.sim.scenario import NetworkConfig


def _symmetric(net: Network) -> bool:
    a = net.adjacency
    return bool(np.array_equal(a, a.T))


def test_every_neighbourhood_contains_the_agent() -> None:
    nets = [complete(5), ring_lattice(7, 2), erdos_renyi(9, 0.3, stream(0, 1, 0, 0, 0)),
            random_geometric(np.arange(6.0).reshape(-1, 1), 1.5), k_nearest(np.eye(4), 2)]
    for net in nets:
        assert all(i in hood for i, hood in enumerate(net.neighbours))
        assert all(list(h) == sorted(set(h)) for h in net.neighbours)


def test_complete() -> None:
    net = complete(4)
    assert net.is_complete and net.n == 4
    assert len(net.edges()) == 12


def test_ring_lattice() -> None:
    net = ring_lattice(8, 4)
    assert net.neighbours[0] == (0, 1, 2, 6, 7)
    assert all(len(h) == 5 for h in net.neighbours) and _symmetric(net)


def test_erdos_renyi_extremes_and_determinism() -> None:
    rng = lambda: stream(5, 1, 0, 0, 0)  # noqa: E731
    assert erdos_renyi(6, 1.0, rng()).is_complete
    assert all(len(h) == 1 for h in erdos_renyi(6, 0.0, rng()).neighbours)
    a, b = erdos_renyi(30, 0.3, rng()), erdos_renyi(30, 0.3, rng())
    assert a == b and _symmetric(a)
    degree = np.mean([len(h) - 1 for h in a.neighbours])
    assert 4 < degree < 14  # expected 0.3 * 29 = 8.7


def test_random_geometric_uses_the_radius() -> None:
    x = np.array([[0.0, 0.0], [1.0, 0.0], [2.5, 0.0]])
    net = random_geometric(x, 1.0)
    assert net.neighbours == ((0, 1), (0, 1), (2,))
    assert random_geometric(x, 1.5).neighbours[1] == (0, 1, 2)


def test_k_nearest_is_directed() -> None:
    x = np.array([[0.0], [1.0], [1.5], [10.0]])
    net = k_nearest(x, 1)
    assert net.neighbours == ((0, 1), (1, 2), (1, 2), (2, 3))
    assert not _symmetric(net)
    assert all(len(h) == 3 for h in k_nearest(x, 2).neighbours)


def test_edge_list(tmp_path: Path) -> None:
    path = tmp_path / "edges.txt"
    path.write_text("# comment\n0 1\n1, 2  # trailing\n\n")
    assert from_edge_list(path, 4).neighbours == ((0, 1), (0, 1, 2), (1, 2), (3,))
    assert from_edge_list(path, 4, directed=True).neighbours == ((0,), (0, 1), (1, 2), (3,))
    path.write_text("0 7\n")
    with pytest.raises(ScenarioError, match="outside"):
        from_edge_list(path, 4)
    path.write_text("0 1 2\n")
    with pytest.raises(ScenarioError, match=r"edges\.txt:1: expected two agent ids"):
        from_edge_list(path, 4)
    with pytest.raises(ScenarioError, match="cannot read"):
        from_edge_list(tmp_path / "nope.txt", 4)


def test_make_network_dispatches_every_topology(tmp_path: Path) -> None:
    (tmp_path / "e.txt").write_text("0 1\n")
    x = np.arange(12.0).reshape(6, 2)
    for topology in ("complete", "ring", "erdos_renyi", "geometric", "knn", "edges"):
        cfg = NetworkConfig(topology=topology, k=2, path=str(tmp_path / "e.txt"))
        net = make_network(cfg, 6, x, seed=1)
        assert net.n == 6
    assert make_network(NetworkConfig("erdos_renyi"), 12, x, 3) == \
        make_network(NetworkConfig("erdos_renyi"), 12, x, 3)


def test_network_rejects_foreign_ids() -> None:
    with pytest.raises(ScenarioError, match="outside"):
        Network(((0, 5), (1,)))


@pytest.mark.parametrize(("size", "dim", "paper", "sharp"),
                         [(6, 2, 1, 1), (7, 2, 1, 2), (8, 2, 1, 2), (9, 2, 2, 2), (4, 1, 1, 1),
                          (5, 1, 1, 2), (12, 3, 2, 2), (13, 3, 2, 3)])
def test_bounds(size: int, dim: int, paper: int, sharp: int) -> None:
    assert paper_bound(size, dim) == paper
    assert sharp_bound(size, dim) == sharp
    # the paper's bound is N >= (d + 1)(F + 1)
    assert size >= (dim + 1) * (paper + 1) and size < (dim + 1) * (paper + 2)


def test_resilience_right_at_the_edge() -> None:
    net = complete(7)
    ok = check_resilience(net, [6], dim=2)
    assert ok.all_paper and ok.all_sharp
    edge = check_resilience(net, [5, 6], dim=2)  # F = 2: beyond the paper's, within the sharp
    assert not edge.all_paper and edge.all_sharp
    beyond = check_resilience(net, [4, 5, 6], dim=2)
    assert not beyond.all_sharp and beyond.failing == (0, 1, 2, 3)
    summary = edge.as_dict()
    assert summary["failing_paper"] == [0, 1, 2, 3, 4] and summary["failing_sharp"] == []


def test_resilience_is_local() -> None:
    net = ring_lattice(9, 4)  # neighbourhoods of 5 agents
    report = check_resilience(net, [0], dim=1, declared=3)
    by_agent = {n.agent: n for n in report.nodes}
    assert 0 not in by_agent
    assert by_agent[1].byzantine == 1 and by_agent[4].byzantine == 0
    assert by_agent[4].worst_case == 3 and not by_agent[4].meets_paper_worst_case
    assert report.all_sharp


def _dense_knn(positions: np.ndarray, k: int) -> tuple[tuple[int, ...], ...]:
    """The definition on the whole distance matrix (the former implementation)."""
    diff = positions[:, None, :] - positions[None, :, :]
    dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    np.fill_diagonal(dist, -np.inf)
    order = np.argsort(dist, axis=1, kind="stable")[:, : min(k, len(dist) - 1) + 1]
    return tuple(tuple(sorted(row.tolist())) for row in order)


@pytest.mark.parametrize("case", ["uniform", "grid", "duplicates", "far", "few", "rings"])
def test_chunked_k_nearest_and_geometric_equal_the_whole_matrix(
        case: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Rows in chunks (a chunk smaller than the swarm) give exactly the dense answer, ties by
    lower id included: a grid and stacked duplicates are all ties."""
    import cpih_net.sim.network as network

    rng = np.random.default_rng(7)
    x = {"uniform": rng.uniform(0, 10, (300, 2)),
         "grid": np.array([[i % 9, i // 9] for i in range(300)], dtype=float),
         "duplicates": np.repeat(rng.uniform(0, 1, (30, 3)), 10, axis=0),
         "far": np.vstack([rng.uniform(0, 1, (299, 2)), [[1e300, -1e300]]]),
         "few": rng.uniform(0, 1, (4, 2)),
         "rings": np.array([[np.cos(a), np.sin(a)] for a in np.arange(300) * 0.1]) * 3.0,
         }[case]
    monkeypatch.setattr(network, "ROWS_PER_CHUNK", 37)
    for k in (1, 5, 20):
        dense = _dense_knn(x, k)
        assert k_nearest(x, k).neighbours == dense
        monkeypatch.setattr(network, "KD_TREE_AGENTS", 2)  # the k-d tree route
        assert k_nearest(x, k).neighbours == dense
        monkeypatch.setattr(network, "KD_TREE_AGENTS", 10**9)
    diff = x[:, None, :] - x[None, :, :]
    dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    for radius in (0.0, 0.5, 2.0):
        near = np.triu(dist <= radius, 1)
        dense = Network.from_adjacency(near | near.T | np.eye(len(x), dtype=bool))
        assert random_geometric(x, radius).neighbours == dense.neighbours
