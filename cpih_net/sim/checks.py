"""Safety and agreement checks, every round.

The orchestrator of the distributed runtime runs this same code online: feed a
:class:`RunMonitor` the normal agents' true states after every round and ask it for the reports
and the verdict at the end.

*Safety*: every normal state stays inside the convex hull of the normal agents' initial states.
The violation of a state is its Euclidean distance outside that hull (0 inside); a violation
counts when it exceeds a slack relative to the normal agents' own scale (the diameter of their
initial states, plus rounding at their coordinates' size: :func:`safety_tolerance`), never to
anything the Byzantine agents sent.

*Agreement*: the diameter of the normal states shrinks to at most a threshold. Under imprecision
the agents cluster rather than meet, so the threshold is the scenario's choice; without one,
agreement is measured and reported but not judged.

Examples
--------
>>> monitor = RunMonitor([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]], max_final_diameter=0.5)
>>> monitor.record(1, [[0.5, 0.5], [1.0, 0.5], [0.5, 1.0]])
>>> monitor.record(2, [[0.6, 0.6], [0.7, 0.6], [3.0, 0.6]])
>>> s = monitor.safety()
>>> s.held, s.first_violation_round, round(s.max_violation, 6)
(False, 2, 1.16619)
>>> monitor.verdict()
'fail'
"""

from __future__ import annotations

import contextlib
import functools
from array import array
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeGuard

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.geometry import ConvexPolytope

__all__ = [
    "AgreementReport",
    "HullDistance",
    "RunMonitor",
    "SafetyReport",
    "diameter",
    "safety_tolerance",
    "verdict",
]

FloatArray = NDArray[np.float64]


@functools.cache
def _euclidean_kernel() -> Callable[..., Any] | None:
    """The compiled function behind ``pdist(x)`` (Euclidean), without the array-API dispatch
    that costs most of a call on a few points; ``None`` if this SciPy hides it elsewhere.
    (SciPy is imported on first use: an agent process never needs it.)"""
    from scipy.spatial import distance as _distance

    try:
        info = _distance._METRICS["euclidean"]
        kernel = info.pdist_func
    except (AttributeError, KeyError):
        return None
    return kernel if callable(kernel) else None


_F64 = np.dtype(np.float64)

#: :class:`HullDistance` builds its hull with this tolerance times the points' diameter
HULL_TOLERANCE = 1e-10
#: Rounding slack of the safety check, in units of the largest coordinate of the normal initial
#: states (16 ulps): what honest arithmetic on states of that size may be off by
ROUNDING_SLACK = 16 * float(np.finfo(np.float64).eps)


def safety_tolerance(initial_states: ArrayLike, relative: float) -> float:
    """The absolute slack of the safety check: ``relative`` times the diameter of the normal
    agents' initial states, plus rounding at the size of their coordinates.

    It depends on the normal initial states only, never on what the Byzantine agents sent or
    where the normal agents went: a state farther outside than this is a violation however
    far the adversary's values are.

    Examples
    --------
    >>> safety_tolerance([[0.0, 0.0], [3.0, 4.0]], 1e-7)  # 1e-7 * 5 + 16 ulps of 4
    5.000000142108547e-07
    """
    x = np.atleast_2d(np.asarray(initial_states, dtype=np.float64))
    if not x.size:
        return 0.0
    magnitude = float(np.max(np.abs(x)))
    return float(relative) * diameter(x) + ROUNDING_SLACK * magnitude


#: Beyond this magnitude (2^64) coordinates are measured in a frame scaled by a power of two
#: (into [-1, 1]), where neither the squares of their differences nor qhull's determinants can
#: overflow: without it, normal states near 1e200 had an infinite diameter, hence an infinite
#: safety slack, and every check passed; in 3-D, states near 1e90 made qhull fail. Below it
#: nothing is scaled, so every figure keeps its bits.
FAR_SCALE = 2.0 ** 64


def frame_scale(x: FloatArray) -> float:
    """1, or the power of two at least the largest ``|x|`` (at most ``2^1023``) when that is
    beyond :data:`FAR_SCALE` (scaling by it is exact, so distances computed on ``x / scale`` and
    multiplied back are the unscaled ones wherever those do not overflow).

    Examples
    --------
    >>> frame_scale(np.array([[3.0, -40.0]])), frame_scale(np.array([[1e300, 0.0]])) >= 1e300
    (1.0, True)
    """
    m = float(np.max(np.abs(x), initial=0.0))
    if not (m > FAR_SCALE and np.isfinite(m)):
        return 1.0
    # 2^1024 is not a float: beyond 2^1023 the scaled coordinates lie in [-2, 2]
    return float(np.ldexp(1.0, min(int(np.frexp(m)[1]), _LARGEST_EXPONENT)))


#: The exponent of the largest power of two that is a float.
_LARGEST_EXPONENT = 1023


def _scaled(x: FloatArray) -> tuple[FloatArray, float]:
    """``(x / scale, scale)`` with :func:`frame_scale`'s ``scale`` (``x`` itself when it is 1)."""
    scale = frame_scale(x)
    return (x / scale if scale != 1.0 else x), scale


def _is_matrix(x: object) -> TypeGuard[FloatArray]:
    """Whether ``x`` is already what ``np.atleast_2d(np.asarray(x, float64))`` would give."""
    return type(x) is np.ndarray and x.ndim == 2 and x.dtype is _F64


def _pdist(x: FloatArray) -> FloatArray:
    """``scipy.spatial.distance.pdist(x)``, exactly (the same compiled function)."""
    kernel = _euclidean_kernel()
    if kernel is not None and x.dtype is _F64 and x.ndim == 2:
        return np.asarray(kernel(np.ascontiguousarray(x)))
    from scipy.spatial.distance import pdist

    return np.asarray(pdist(x))


def diameter(points: ArrayLike) -> float:
    """The largest distance between two of ``points`` (0 for fewer than two).

    Examples
    --------
    >>> diameter([[0, 0], [3, 4], [1, 1]])
    5.0
    """
    x = points if _is_matrix(points) else np.asarray(points, dtype=np.float64)
    if x.ndim == 1:
        x = x.reshape(-1, 1)
    if len(x) < 2:
        return 0.0
    x, scale = _scaled(x)
    if len(x) > 64 and x.shape[1] > 1:
        from scipy.spatial import ConvexHull, QhullError

        with contextlib.suppress(QhullError, ValueError):  # attained at hull vertices
            x = x[ConvexHull(x).vertices]
    return float(_pdist(x).max()) * scale


class HullDistance:
    """Euclidean distance outside the convex hull of a fixed point set.

    Parameters
    ----------
    points : array_like, shape (n, d)
        The points spanning the hull (any affine dimension).

    Notes
    -----
    The hull lives in the points' own frame: a point ``p`` is measured as
    ``p / scale - origin``, with ``scale`` a power of two (1 unless the coordinates are beyond
    :data:`FAR_SCALE`) and ``origin`` the scaled points' centroid; distances are multiplied
    back by ``scale``.
    """

    def __init__(self, points: ArrayLike) -> None:
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        # In the points' own frame: centred at their centroid, with a hull tolerance relative to
        # their diameter (10^3 times below the checks' default relative slack), not to the size
        # of their coordinates, which would flatten or shrink the hull of a small set far from
        # the origin (and report honest states as violations)
        scaled, self.scale = _scaled(pts)
        self.origin = scaled.mean(axis=0) if pts.size else np.zeros(pts.shape[1])
        local = scaled - self.origin
        self.size = diameter(pts)
        local_size = self.size / self.scale
        self.hull = ConvexPolytope.from_vertices(
            local, tol=HULL_TOLERANCE * local_size if local_size > 0 else 1e-300)
        # A full-dimensional polygon: the distance from outside is the distance to the nearest
        # edge, computed for all points and edges at once.
        self._edges: tuple[FloatArray, FloatArray] | None = None
        if self.hull.ambient_dim == 2 and self.hull.dim == 2:
            start = self.hull.vertices
            edge = np.roll(start, -1, axis=0) - start
            self._edges = (start, edge)
            self._edge_norms = np.einsum("ek,ek->e", edge, edge)

    def __call__(self, states: ArrayLike) -> FloatArray:
        """Distance of each row of ``states`` outside the hull (0 inside or on it)."""
        x = self._local(np.atleast_2d(np.asarray(states, dtype=np.float64)))
        out = np.zeros(len(x))
        outside = self._outside(x)
        if outside is not None:
            out[outside] = self._exact(x, outside) * self.scale
        return out

    def _local(self, x: FloatArray) -> FloatArray:
        """``x`` in the hull's frame."""
        return (x / self.scale if self.scale != 1.0 else x) - self.origin

    def _outside(self, x: FloatArray) -> NDArray[np.intp] | None:
        """The rows that may be outside (``None`` when none is)."""
        # Rows of A have unit norm, so A x - b is a lower bound on the distance; points with no
        # positive slack are inside. Only the others need the exact distance.
        slack = x @ self.hull.A.T - self.hull.b
        if not len(x) or np.maximum.reduce(slack, axis=None) <= 0:  # the usual case: all inside (not NaN)
            return None
        # a row that is not finite (NaN, inf) is outside too: "not inside" rather than "> 0",
        # which NaN fails
        positive = ~(np.maximum.reduce(slack, axis=1) <= 0)
        if not np.count_nonzero(positive):
            return None
        return np.flatnonzero(positive)

    def _exact(self, x: FloatArray, outside: NDArray[np.intp]) -> FloatArray:
        """The distances of the rows ``outside`` of ``x`` (infinite for a row that is not
        finite: a state that is not a point is as far out as can be)."""
        rows = x[outside]
        bad = ~np.all(np.isfinite(rows), axis=1)
        if np.any(bad):
            out = np.full(len(outside), np.inf)
            good = ~bad
            if np.any(good):
                out[good] = self._exact(x, outside[good])
            return out
        if self._edges is not None:
            start, edge = self._edges
            rel = x[outside, None, :] - start[None, :, :]  # (points, edges, 2)
            # clip to [0, 1] (maximum then minimum: the same numbers as np.clip, without
            # its dispatch; at most the sign of a zero t differs, which no distance sees)
            t = np.minimum(np.maximum(np.einsum("pek,ek->pe", rel, edge) / self._edge_norms,
                                      0.0), 1.0)
            gap = rel - t[:, :, None] * edge[None, :, :]
            return np.asarray(np.sqrt(np.einsum("pek,pek->pe", gap, gap).min(axis=1)))
        return np.array([float(np.linalg.norm(self.hull.nearest(x[k]) - x[k]))
                         for k in outside.tolist()])

    def worst(self, states: ArrayLike) -> float:
        """``float(self(states).max())``, computed without the array of zeros (0 for none)."""
        return self.worst_in_frame(states) * self.scale

    def worst_in_frame(self, states: ArrayLike) -> float:
        """:meth:`worst` divided by :attr:`scale`, computed in the hull's frame: finite even
        where the distance itself is beyond the largest float."""
        x = states if _is_matrix(states) else np.atleast_2d(np.asarray(states, dtype=np.float64))
        if not len(x):
            return 0.0
        x = self._local(x)
        outside = self._outside(x)
        return 0.0 if outside is None else max(float(self._exact(x, outside).max()), 0.0)

    def one(self, state: ArrayLike) -> float:
        """Distance of a single state outside the hull."""
        return float(self(np.asarray(state, dtype=np.float64).reshape(1, -1))[0])


@dataclass(frozen=True)
class SafetyReport:
    """Whether the normal agents stayed inside the hull of their initial states.

    Attributes
    ----------
    held : bool
        No normal state was ever farther than ``tol`` outside the hull.
    max_violation : float
        The largest distance outside the hull over all rounds and normal agents.
    first_violation_round : int or None
        The first round with a violation beyond ``tol``.
    tol : float
        The absolute slack (see :func:`safety_tolerance`).
    violation_history : tuple of float
        The largest violation of each recorded round.
    relative_tol : float or None
        The slack relative to the diameter of the normal initial states (the scenario's
        ``checks.safety_tol``).
    hull_size : float or None
        That diameter.
    """

    held: bool
    max_violation: float
    first_violation_round: int | None
    tol: float
    violation_history: tuple[float, ...]
    relative_tol: float | None = None
    hull_size: float | None = None

    def as_dict(self) -> dict[str, object]:
        """The JSON fields of ``summary.json``'s ``safety``."""
        return {
            "held": self.held,
            "max_violation": self.max_violation,
            "first_violation_round": self.first_violation_round,
            "tol": self.tol,
            "relative_tol": self.relative_tol,
            "hull_size": self.hull_size,
        }


@dataclass(frozen=True)
class AgreementReport:
    """How close the normal agents came to each other.

    Attributes
    ----------
    initial_diameter, final_diameter : float
        Diameter of the normal states at round 0 and at the last round.
    final_radius : float
        Largest distance of a final normal state from their centroid: the cluster size.
    diameter_history : tuple of float
        The diameter at every recorded round, round 0 first.
    max_final_diameter : float or None
        The threshold the scenario set.
    held : bool or None
        ``final_diameter <= max_final_diameter``; ``None`` when there is no threshold.
    """

    initial_diameter: float
    final_diameter: float
    final_radius: float
    diameter_history: tuple[float, ...]
    max_final_diameter: float | None
    held: bool | None

    def as_dict(self) -> dict[str, object]:
        """The JSON fields of ``summary.json``'s ``agreement``."""
        return {
            "held": self.held,
            "initial_diameter": self.initial_diameter,
            "final_diameter": self.final_diameter,
            "final_radius": self.final_radius,
            "max_final_diameter": self.max_final_diameter,
            "diameter_history": list(self.diameter_history),
        }


def verdict(safety: SafetyReport, agreement: AgreementReport) -> str:
    """``"fail"`` if a property was violated, ``"pass"`` if all held, else ``"unknown"``."""
    if not safety.held or agreement.held is False:
        return "fail"
    if agreement.held is None:
        return "unknown"
    return "pass"


class RunMonitor:
    """Online safety and agreement checks over the normal agents' states.

    Parameters
    ----------
    initial_states : array_like, shape (m, d)
        The normal agents' initial states (round 0, recorded at once).
    safety_tol : float
        Slack allowed outside the hull before a state counts as a violation, relative to the
        diameter of ``initial_states`` (plus rounding at their coordinates' size, see
        :func:`safety_tolerance`): the check scales with the normal agents, and nothing a
        Byzantine agent sends can loosen it.
    max_final_diameter : float, optional
        The agreement threshold (see :class:`AgreementReport`).
    """

    def __init__(
        self,
        initial_states: ArrayLike,
        *,
        safety_tol: float = 1e-7,
        max_final_diameter: float | None = None,
    ) -> None:
        x0 = np.atleast_2d(np.asarray(initial_states, dtype=np.float64))
        self.distance = HullDistance(x0)
        self.safety_tol = float(safety_tol)
        #: the absolute slack, fixed by the normal initial states alone
        self.tolerance = safety_tolerance(x0, self.safety_tol)
        # the same slack in the hull's frame, where a violation is decided: normal states
        # spread over more than the largest float have an infinite diameter, so an infinite
        # slack, which no distance would exceed
        scale = self.distance.scale
        self._tolerance_in_frame = self.tolerance if scale == 1.0 else safety_tolerance(
            x0 / scale, self.safety_tol)
        self.max_final_diameter = max_final_diameter
        # compact per-round figures (8 bytes a round, no Python object per round)
        self._violations: array[float] = array("d", [0.0])
        self._diameters: array[float] = array("d", [diameter(x0)])
        self._first: int | None = None
        self._last = x0
        self.empty_count = 0

    def record(self, round: int, states: ArrayLike, empty: int = 0) -> None:
        """Check the normal states after ``round``; ``empty`` counts agents with no safe point."""
        x = states if _is_matrix(states) else np.atleast_2d(np.asarray(states, dtype=np.float64))
        worst = self.distance.worst_in_frame(x)
        if not worst <= self._tolerance_in_frame and self._first is None:  # NaN is one too
            self._first = round
        self._violations.append(worst * self.distance.scale)
        self._diameters.append(diameter(x))
        self._last = x
        self.empty_count += int(empty)

    @property
    def rounds(self) -> int:
        """How many rounds were recorded after round 0."""
        return len(self._violations) - 1

    def safety(self) -> SafetyReport:
        """The safety report so far."""
        worst = max(self._violations)
        return SafetyReport(
            held=self._first is None,
            max_violation=worst,
            first_violation_round=self._first,
            tol=self.tolerance,
            violation_history=tuple(self._violations),
            relative_tol=self.safety_tol,
            hull_size=self.distance.size,
        )

    def agreement(self) -> AgreementReport:
        """The agreement report so far."""
        final = self._diameters[-1]
        last, scale = _scaled(self._last)
        gaps = np.linalg.norm(last - last.mean(axis=0), axis=1)
        radius = float(gaps.max()) * scale if len(gaps) else 0.0
        threshold = self.max_final_diameter
        return AgreementReport(
            initial_diameter=self._diameters[0],
            final_diameter=final,
            final_radius=radius,
            diameter_history=tuple(self._diameters),
            max_final_diameter=threshold,
            held=None if threshold is None else final <= threshold,
        )

    def verdict(self) -> str:
        """``"pass"``, ``"fail"`` or ``"unknown"`` (see :func:`verdict`)."""
        return verdict(self.safety(), self.agreement())

