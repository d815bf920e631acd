"""Topologies and the resilience check.

A :class:`Network` lists, for every agent, the agents it observes: its *neighbourhood*, which
always includes the agent itself. All built-in topologies are undirected except ``knn`` (an agent
observes its own k nearest) and a directed edge list.

The resilience condition of CPIH for a normal agent ``v`` with ``N_v`` agents in its
neighbourhood, ``F_v`` of them Byzantine, in dimension ``d`` is the paper's

    N_v >= (d + 1) (F_v + 1),    that is  F_v <= N_v / (d + 1) - 1,

and the sharp bound that safety actually needs (one all-normal subset of size
``floor(d N_v / (d + 1)) + 1``) is ``F_v <= ceil(N_v / (d + 1)) - 1``.
:func:`check_resilience` reports both. Both assume CPIH's default depth level
``t = ceil(N_v / (d + 1))``; with a level set by the scenario (``rule.level``) the region is
safe against ``F_v <= t - 1``, and both bounds are capped there.

Examples
--------
>>> net = complete(6)
>>> net.neighbours[0]
(0, 1, 2, 3, 4, 5)
>>> report = check_resilience(net, byzantine=[5], dim=2)
>>> report.all_paper, report.all_sharp
(True, True)
>>> ring_lattice(5, 2).neighbours[0]
(0, 1, 4)
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.errors import ScenarioError
from cpih_net.sim.random import StreamKind, stream
from cpih_net.sim.scenario import NetworkConfig

__all__ = [
    "Network",
    "NodeResilience",
    "ResilienceReport",
    "check_resilience",
    "complete",
    "erdos_renyi",
    "from_edge_list",
    "k_nearest",
    "make_network",
    "paper_bound",
    "random_geometric",
    "ring_lattice",
    "sharp_bound",
]


@dataclass(frozen=True)
class Network:
    """Neighbourhoods of ``n`` agents; ``neighbours[i]`` is sorted and contains ``i``.

    Parameters
    ----------
    neighbours : tuple of tuple of int
        For each agent, the agents whose states it observes (itself included).
    """

    neighbours: tuple[tuple[int, ...], ...]

    def __post_init__(self) -> None:
        n = len(self.neighbours)
        fixed = []
        for i, hood in enumerate(self.neighbours):
            members = {int(j) for j in hood} | {i}
            bad = [j for j in members if not 0 <= j < n]
            if bad:
                raise ScenarioError(f"network: agent {i} has neighbours outside [0, {n}): {bad}")
            fixed.append(tuple(sorted(members)))
        object.__setattr__(self, "neighbours", tuple(fixed))

    @classmethod
    def from_adjacency(cls, adjacency: ArrayLike) -> Network:
        """Build from a boolean matrix where ``adjacency[i, j]`` means ``i`` observes ``j``."""
        a = np.asarray(adjacency, dtype=bool)
        return cls(tuple(tuple(np.flatnonzero(row).tolist()) for row in a))

    @property
    def n(self) -> int:
        """The number of agents."""
        return len(self.neighbours)

    @property
    def adjacency(self) -> NDArray[np.bool_]:
        """``adjacency[i, j]``: whether ``i`` observes ``j`` (the diagonal is true)."""
        a = np.zeros((self.n, self.n), dtype=bool)
        for i, hood in enumerate(self.neighbours):
            a[i, list(hood)] = True
        return a

    @property
    def is_complete(self) -> bool:
        """Whether every agent observes every agent."""
        return all(len(h) == self.n for h in self.neighbours)

    def edges(self) -> list[tuple[int, int]]:
        """Directed observation edges ``(observed, observer)``, self-loops excluded."""
        return [(j, i) for i, hood in enumerate(self.neighbours) for j in hood if j != i]


def complete(n: int) -> Network:
    """Every agent observes every agent (the paper's case)."""
    everyone = tuple(range(n))
    return Network(tuple(everyone for _ in range(n)))


def ring_lattice(n: int, k: int) -> Network:
    """Each agent observes the ``k // 2`` nearest agents on each side of a ring (``k >= 2``)."""
    half = max(1, k // 2)
    return Network(
        tuple(
            tuple(sorted({(i + s) % n for s in range(-half, half + 1)})) for i in range(n)
        )
    )


def _symmetric(upper: NDArray[np.bool_]) -> Network:
    a = np.triu(upper, 1)
    return Network.from_adjacency(a | a.T | np.eye(len(a), dtype=bool))


def erdos_renyi(n: int, p: float, rng: np.random.Generator) -> Network:
    """Each unordered pair is joined with probability ``p``, independently."""
    return _symmetric(rng.random((n, n)) < p)


#: rows of the distance matrix computed at once (memory ``ROWS_PER_CHUNK * n * (d + 1)``
#: doubles, not ``n * n * d``)
ROWS_PER_CHUNK = 256


def _distance_rows(x: NDArray[np.float64], start: int, stop: int) -> NDArray[np.float64]:
    """Rows ``start:stop`` of the Euclidean distance matrix of ``x``, exactly as the whole
    matrix would hold them."""
    diff = x[start:stop, None, :] - x[None, :, :]
    return np.asarray(np.sqrt(np.einsum("ijk,ijk->ij", diff, diff)))


def _distance_chunks(positions: ArrayLike) -> Iterable[tuple[int, NDArray[np.float64]]]:
    x = np.asarray(positions, dtype=np.float64)
    for start in range(0, len(x), ROWS_PER_CHUNK):
        yield start, _distance_rows(x, start, min(start + ROWS_PER_CHUNK, len(x)))


def random_geometric(positions: ArrayLike, radius: float) -> Network:
    """Agents within ``radius`` of each other (Euclidean distance of ``positions``) are joined."""
    n = len(np.asarray(positions))
    near = np.zeros((n, n), dtype=bool)
    for start, rows in _distance_chunks(positions):
        near[start:start + len(rows)] = rows <= radius
    return _symmetric(near)


#: from this many agents on, :func:`k_nearest` finds its candidates with a k-d tree
KD_TREE_AGENTS = 2048


def _nearest_of_row(row: NDArray[np.float64], ids: NDArray[np.intp], keep: int
                    ) -> tuple[int, ...]:
    """The ``keep`` smallest of ``row`` (distances to ``ids``, ascending ids), ties by id."""
    if row.size > keep:
        limit = np.partition(row, keep - 1)[keep - 1]
        near = np.flatnonzero(row <= limit)
        row, ids = row[near], ids[near]
    return tuple(ids[np.argsort(row, kind="stable")[:keep]].tolist())


def k_nearest(positions: ArrayLike, k: int) -> Network:
    """Each agent observes its ``k`` nearest other agents (ties broken by lower id).

    The distances are those of the whole distance matrix, but only rows of it are ever
    held: chunks of rows for a small swarm, and for a large one (from
    :data:`KD_TREE_AGENTS` agents) the candidates a k-d tree finds within a slightly larger
    radius than the ``k``-th neighbour's, whose distances are then computed the same way, so
    the neighbourhoods (ties included) are exactly the dense ones.
    """
    x = np.asarray(positions, dtype=np.float64)
    n = len(x)
    keep = min(k, n - 1) + 1  # self first
    if n >= KD_TREE_AGENTS and x.size and bool(np.isfinite(x).all()) \
            and float(np.abs(x).max()) < 1e150:
        return _k_nearest_by_tree(x, keep)
    hoods: list[tuple[int, ...]] = []
    ids = np.arange(n)
    for start, dist in _distance_chunks(x):
        rows = np.arange(len(dist))
        dist[rows, start + rows] = -np.inf
        if not np.isfinite(dist.max()):  # an infinite or NaN distance: the plain sort
            order = np.argsort(dist, axis=1, kind="stable")[:, :keep]
            hoods.extend(tuple(row.tolist()) for row in order)
            continue
        hoods.extend(_nearest_of_row(row, ids, keep) for row in dist)
    return Network(tuple(hoods))


def _k_nearest_by_tree(x: NDArray[np.float64], keep: int) -> Network:
    from scipy.spatial import cKDTree

    tree = cKDTree(x)
    reach, _ = tree.query(x, k=keep)
    reach = np.asarray(reach).reshape(len(x), -1)[:, -1]
    # the tree's distances may differ from ours in the last bits: a relative margin far
    # above rounding takes in every point the dense rows would rank within the k nearest
    radius = reach * (1.0 + 1e-6) + 1e-300
    hoods: list[tuple[int, ...]] = []
    for i, found in enumerate(tree.query_ball_point(x, radius)):
        ids = np.array(sorted(found), dtype=np.intp)
        diff = x[i][None, None, :] - x[ids][None, :, :]
        row = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))[0]
        row[ids == i] = -np.inf
        hoods.append(_nearest_of_row(row, ids, keep))
    return Network(tuple(hoods))


def from_edge_list(path: str | Path, n: int, *, directed: bool = False) -> Network:
    """Read ``u v`` lines (0-based ids; ``#`` starts a comment; commas allowed).

    With ``directed``, a line ``u v`` means ``v`` observes ``u``; otherwise both observe each
    other.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise ScenarioError(f"network.path: cannot read {path}: {exc.strerror or exc}") from exc
    hoods: list[set[int]] = [{i} for i in range(n)]
    for number, line in enumerate(lines, start=1):
        text = line.split("#", 1)[0].replace(",", " ").split()
        if not text:
            continue
        try:
            u, v = (int(t) for t in text)
        except ValueError:
            raise ScenarioError(
                f"network.path: {path}:{number}: expected two agent ids, got {line.strip()!r}"
            ) from None
        if not (0 <= u < n and 0 <= v < n):
            raise ScenarioError(f"network.path: {path}:{number}: agent id outside [0, {n})")
        hoods[v].add(u)
        if not directed:
            hoods[u].add(v)
    return Network(tuple(tuple(sorted(h)) for h in hoods))


def make_network(
    config: NetworkConfig, n: int, positions: ArrayLike, seed: int
) -> Network:
    """The network a scenario describes (``positions`` are the initial states)."""
    match config.topology:
        case "complete":
            return complete(n)
        case "ring":
            return ring_lattice(n, config.k)
        case "erdos_renyi":
            return erdos_renyi(n, config.p, stream(seed, StreamKind.NETWORK, 0, 0, 0))
        case "geometric":
            return random_geometric(positions, config.radius)
        case "knn":
            return k_nearest(positions, config.k)
        case "edges":
            return from_edge_list(config.path, n, directed=config.directed)
    raise ScenarioError(  # pragma: no cover - the scenario validated the name
        f"network.topology: unknown topology {config.topology!r}"
    )


# --------------------------------------------------------------------------- resilience


def paper_bound(size: int, dim: int) -> int:
    """Largest ``F`` with ``size >= (dim + 1)(F + 1)``: ``floor(size / (dim + 1)) - 1``.

    Examples
    --------
    >>> paper_bound(6, 2), paper_bound(7, 2)
    (1, 1)
    """
    return size // (dim + 1) - 1


def sharp_bound(size: int, dim: int) -> int:
    """Largest ``F`` for which CPIH is safe: ``ceil(size / (dim + 1)) - 1``.

    Examples
    --------
    >>> sharp_bound(6, 2), sharp_bound(7, 2)
    (1, 2)
    """
    return math.ceil(size / (dim + 1)) - 1


@dataclass(frozen=True)
class NodeResilience:
    """The resilience condition at one normal agent.

    Attributes
    ----------
    agent : int
    size : int
        ``N_v``, the neighbourhood size (the agent included).
    byzantine : int
        ``F_v``, Byzantine agents in the neighbourhood.
    worst_case : int
        ``min(F, N_v - 1)``: Byzantine neighbours if all ``F`` declared adversaries were placed
        next to this agent.
    paper_bound, sharp_bound : int
        The largest ``F_v`` that each bound allows. ``sharp_bound`` is the bound *in force*:
        ``ceil(N_v / (d + 1)) - 1`` at CPIH's default depth level, ``level - 1`` when the
        scenario sets ``rule.level`` (a lower level is safe against fewer adversaries).
    level : int, optional
        The depth level set by the scenario (``None``: the default ``ceil(N_v / (d + 1))``).
    default_bound : int, optional
        ``ceil(N_v / (d + 1)) - 1``, the sharp bound at the default level (``None``: equal
        to ``sharp_bound``).
    """

    agent: int
    size: int
    byzantine: int
    worst_case: int
    paper_bound: int
    sharp_bound: int
    level: int | None = None
    default_bound: int | None = None

    @property
    def level_lowers_bound(self) -> bool:
        """The level set by the scenario allows fewer adversaries than the default level."""
        return self.default_bound is not None and self.sharp_bound < self.default_bound

    @property
    def meets_paper(self) -> bool:
        """``N_v >= (d + 1)(F_v + 1)`` for the actual Byzantine neighbours."""
        return self.byzantine <= self.paper_bound

    @property
    def meets_sharp(self) -> bool:
        """``F_v`` within the sharp bound in force (see :attr:`sharp_bound`)."""
        return self.byzantine <= self.sharp_bound

    @property
    def meets_paper_worst_case(self) -> bool:
        """The paper's bound for any placement of the declared adversaries."""
        return self.worst_case <= self.paper_bound


@dataclass(frozen=True)
class ResilienceReport:
    """The resilience condition at every normal agent."""

    dim: int
    declared: int
    nodes: tuple[NodeResilience, ...]
    #: CPIH's depth level set by the scenario (``rule.level``), ``None`` for the default
    level: int | None = None

    @property
    def all_paper(self) -> bool:
        """Every normal agent meets the paper's bound."""
        return all(n.meets_paper for n in self.nodes)

    @property
    def all_sharp(self) -> bool:
        """Every normal agent meets the sharp bound (CPIH is then guaranteed safe)."""
        return all(n.meets_sharp for n in self.nodes)

    @property
    def failing(self) -> tuple[int, ...]:
        """Normal agents that do not meet the sharp bound."""
        return tuple(n.agent for n in self.nodes if not n.meets_sharp)

    @property
    def lowered(self) -> tuple[int, ...]:
        """Normal agents whose bound the scenario's ``rule.level`` lowers (see
        :attr:`NodeResilience.level_lowers_bound`)."""
        return tuple(n.agent for n in self.nodes if n.level_lowers_bound)

    def warning(self) -> str | None:
        """One line on why CPIH's safety is not guaranteed here, or ``None`` if it is."""
        if self.all_sharp:
            return None
        failing = list(self.failing)
        if self.level is not None and set(failing) & set(self.lowered):
            return (f"rule.level = {self.level} makes CPIH safe against at most "
                    f"{self.level - 1} Byzantine neighbours, and agents {failing} have more "
                    "(the default level would allow more): safety is not guaranteed")
        return (f"agents {failing} have more Byzantine neighbours than the resilience bound "
                "allows: safety is not guaranteed")

    def as_dict(self) -> dict[str, object]:
        """A JSON-friendly summary."""
        return {
            "dim": self.dim,
            "declared_adversaries": self.declared,
            "all_meet_paper_bound": self.all_paper,
            "all_meet_sharp_bound": self.all_sharp,
            "failing_sharp": list(self.failing),
            "rule_level": self.level,
            "level_lowers_bound": list(self.lowered),
            "warning": self.warning(),
            "failing_paper": [n.agent for n in self.nodes if not n.meets_paper],
            "min_neighbourhood": min((n.size for n in self.nodes), default=0),
            "nodes": [
                {
                    "agent": n.agent,
                    "neighbourhood": n.size,
                    "byzantine_neighbours": n.byzantine,
                    "paper_bound": n.paper_bound,
                    "sharp_bound": n.sharp_bound,
                    "default_sharp_bound": (n.sharp_bound if n.default_bound is None
                                            else n.default_bound),
                    "meets_paper_bound": n.meets_paper,
                    "meets_sharp_bound": n.meets_sharp,
                }
                for n in self.nodes
            ],
        }


def check_resilience(
    network: Network, byzantine: Iterable[int], dim: int, *, declared: int | None = None,
    level: int | None = None,
) -> ResilienceReport:
    """Check both resilience bounds at every normal agent.

    With ``level`` (CPIH's depth level ``t``, set by ``rule.level``), the sharp bound in force
    is ``t - 1``: the CPIH region at level ``t`` is safe when every neighbourhood has at most
    ``t - 1`` Byzantine members, and the default ``t = ceil(N_v / (d + 1))`` is what makes that
    the sharp bound.

    >>> check_resilience(complete(6), [5], 2, level=1).all_sharp
    False

    Parameters
    ----------
    network : Network
    byzantine : iterable of int
        The Byzantine agents.
    dim : int
        The dimension ``d`` of the states.
    declared : int, optional
        The number of adversaries assumed for the worst-case placement (default: how many
        ``byzantine`` lists).
    """
    bad = set(byzantine)
    total = len(bad) if declared is None else declared
    nodes = tuple(
        NodeResilience(
            agent=v,
            size=len(hood),
            byzantine=sum(1 for j in hood if j in bad),
            worst_case=min(total, len(hood) - 1),
            paper_bound=paper_bound(len(hood), dim) if level is None else min(
                paper_bound(len(hood), dim), int(level) - 1),
            sharp_bound=sharp_bound(len(hood), dim) if level is None else int(level) - 1,
            level=level,
            default_bound=None if level is None else sharp_bound(len(hood), dim),
        )
        for v, hood in enumerate(network.neighbours)
        if v not in bad
    )
    return ResilienceReport(dim=dim, declared=total, nodes=nodes, level=level)

