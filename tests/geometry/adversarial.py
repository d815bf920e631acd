"""The adversarial fuzzer's building blocks: hostile values and a certified hull test.

Test helpers only (no library geometry is used to judge the library):

* :func:`excursion` measures how far a point lies outside the convex hull of the honest
  states, as a *certified lower bound* (an exact separating direction, recomputed in floating
  point from what the LP found), so a reported failure is a real failure and never an LP
  rounding artefact; :func:`honest_tolerance` is the tolerance, from the honest scale only.
* :func:`hostile_values` draws Byzantine values from a mixture of the placements an attacker
  would try: near the hull, on its boundary, exact ties with honest values, one ulp inside or
  outside a vertex, collinear and coplanar with honest values, and huge or tiny magnitudes
  (``1e-300 .. 1e300``, both signs).
* :class:`Instance` is one receiver's view of one round; :func:`draw_instance` builds one from
  a seed and a few structural choices (which hypothesis draws and shrinks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linprog

from cpih_net.sim.network import sharp_bound
from cpih_net.sim.observe import sample_in_region

FloatArray = NDArray[np.float64]

#: the placements :func:`hostile_values` mixes
PLACEMENTS = ("far", "huge_coords", "tiny_coords", "near", "boundary", "tie", "ulp_in", "ulp_out",
              "collinear", "coplanar", "mirror")
#: the honest configurations :func:`draw_instance` builds
SHAPES = ("generic", "collinear", "duplicates", "grid", "coplanar")
#: the magnitudes a far value is placed at (times the honest scale, from the honest centroid),
#: and absolute ones
MAGNITUDES = (1e2, 1e3, 1e6, 1e9, 1e10, 1e12, 1e15, 1e20, 1e50, 1e100, 1e200, 1e300)


def honest_scale(points: FloatArray, sizes: FloatArray | None = None) -> float:
    """The honest diameter (max-norm extent of the honest points), plus the largest honest size."""
    extent = float(np.max(np.ptp(points, axis=0))) if len(points) else 0.0
    return extent + (float(np.max(sizes)) if sizes is not None and sizes.size else 0.0)


def honest_tolerance(points: FloatArray, sizes: FloatArray | None = None) -> float:
    """``1e-8`` of the honest scale, plus about a thousand ulps of the honest coordinates'
    magnitude (the back-translation from the computation's frame).

    Nothing the Byzantine agents send enters it. The factor is the numerical model's bound
    (docs/geometry.md): one tolerance of ``1e-9`` of a frame scale that is a power of two at
    most twice the honest extent plus the honest sizes, a few tolerances of slack.
    """
    magnitude = float(np.max(np.abs(points))) if len(points) else 0.0
    return 1e-8 * honest_scale(points, sizes) + 1e-13 * magnitude + 1e-300


def excursion(p: FloatArray, points: FloatArray) -> float:
    """A certified lower bound on the max-norm distance of ``p`` outside ``conv(points)``.

    0 means the LP found ``p`` inside (or the certificate is below rounding). A positive value
    ``e`` comes with a direction ``a`` (``|a|_1 <= 1``) recomputed exactly here, such that
    ``a.p - max_i a.points_i = e``: every point of the hull is at least ``e`` away from ``p``
    in the max norm.
    """
    p = np.asarray(p, dtype=np.float64).reshape(-1)
    pts = np.asarray(points, dtype=np.float64)
    if not np.all(np.isfinite(p)):
        return math.inf
    # the bounding box: an exact certificate along an axis
    lower = float(np.max(np.r_[pts.min(axis=0) - p, p - pts.max(axis=0)]))
    if pts.shape[1] == 1 or lower > 0:
        return max(lower, 0.0)
    # inside the box: the dual LP, max a.z - b s.t. a.y_i <= b, |a|_1 <= 1, in coordinates
    # centred on the honest centroid and scaled to unit extent (so HiGHS works at scale 1)
    centre = pts.mean(axis=0)
    scale = max(float(np.max(np.ptp(pts, axis=0))), 1e-300)
    y = (pts - centre) / scale
    z = (p - centre) / scale
    n, d = y.shape
    # variables: a_plus (d), a_minus (d), b
    c = np.r_[-z, z, 1.0]
    a_ub = np.vstack([np.hstack([y, -y, -np.ones((n, 1))]),
                      np.r_[np.ones(2 * d), 0.0][None, :]])
    b_ub = np.r_[np.zeros(n), 1.0]
    res = linprog(c, A_ub=a_ub, b_ub=b_ub, bounds=[(0, None)] * (2 * d) + [(None, None)],
                  method="highs")
    if res.status != 0:
        return 0.0
    a = res.x[:d] - res.x[d:2 * d]
    norm = float(np.sum(np.abs(a)))
    if norm == 0.0:
        return 0.0
    a = a / norm
    # exact recomputation in the original coordinates
    gap = float(a @ p - np.max(pts @ a))
    return max(gap, 0.0)


def sharp_split(n: int, d: int) -> tuple[int, int]:
    """``(normal, byzantine)`` for a neighbourhood of ``n`` at the sharp bound."""
    f = sharp_bound(n, d)
    return n - f, f


def _unit(rng: np.random.Generator, d: int) -> FloatArray:
    u = rng.standard_normal(d)
    norm = float(np.linalg.norm(u))
    return u / norm if norm > 0 else np.eye(d)[0]


def honest_states(rng: np.random.Generator, n: int, d: int, shape: str, low: float,
                  extent: float) -> FloatArray:
    """``n`` honest states in the box ``[low, low + extent]^d`` in configuration ``shape``."""
    if shape == "collinear":
        a = low + extent * rng.random(d)
        u = _unit(rng, d)
        t = rng.uniform(-0.5, 0.5, n) * extent
        pts = np.clip(a + t[:, None] * u, low, low + extent)
    elif shape == "grid":
        pts = low + extent * rng.integers(0, 4, (n, d)) / 3.0
    elif shape == "coplanar" and d == 3:
        a = low + extent * rng.random(d)
        basis = np.linalg.qr(rng.standard_normal((3, 2)))[0].T
        st = rng.uniform(-0.5, 0.5, (n, 2)) * extent
        pts = np.clip(a + st @ basis, low, low + extent)
    else:
        pts = low + extent * rng.random((n, d))
    if shape == "duplicates" and n > 1:
        copies = rng.integers(0, n, n // 2 + 1)
        pts[rng.integers(0, n, copies.size)] = pts[copies]
    return np.asarray(pts, dtype=np.float64)


def hostile_value(rng: np.random.Generator, placement: str, honest: FloatArray,
                  seen: FloatArray, size: float) -> FloatArray:
    """One Byzantine value of ``placement`` against honest true states ``honest`` (the
    receiver observes ``seen``)."""
    n, d = honest.shape
    pool = np.vstack([honest, seen])
    centre = honest.mean(axis=0)
    scale = max(honest_scale(honest), size, 1e-12)
    pick = pool[int(rng.integers(0, len(pool)))]
    if placement == "far":
        magnitude = float(rng.choice(MAGNITUDES))
        # relative to the honest scale from the centroid, or absolute
        relative = rng.random() < 0.5
        reach = min(magnitude * scale, 1e300) if relative else magnitude
        out = (centre if relative else 0.0) + reach * _unit(rng, d)
        return np.asarray(np.clip(out, -1e300, 1e300))
    if placement == "huge_coords":
        exps = rng.integers(0, 301, d).astype(float)
        signs = rng.choice([-1.0, 1.0], d)
        out = signs * 10.0**exps
        keep = rng.random(d) < 0.3  # some coordinates honest, the others huge
        out[keep] = pick[keep]
        return np.asarray(out)
    if placement == "tiny_coords":
        exps = -rng.integers(1, 301, d).astype(float)
        return np.asarray(rng.choice([-1.0, 1.0], d) * 10.0**exps)
    if placement == "near":
        u = _unit(rng, d)
        support = pool[int(np.argmax(pool @ u))]
        step = float(rng.choice([0.0, 1e-9, 1e-3, 0.5, 1.0, 2.0])) * max(size, 1e-3 * scale)
        return np.asarray(support + step * u)
    if placement == "boundary":
        a, b = pool[rng.integers(0, len(pool), 2)]
        t = float(rng.choice([0.0, 0.5, 1.0, rng.random()]))
        return np.asarray(a + t * (b - a))
    if placement == "tie":
        return np.asarray(pick.copy())
    if placement in ("ulp_in", "ulp_out"):
        towards = centre if placement == "ulp_in" else 2.0 * pick - centre
        out = np.nextafter(pick, towards)
        for _ in range(int(rng.integers(0, 3))):
            out = np.nextafter(out, towards)
        return np.asarray(out)
    if placement == "collinear":
        a, b = pool[rng.integers(0, len(pool), 2)]
        t = float(rng.choice([-1e9, -3.0, -1.0, 2.0, 3.0, 1e6, 1e12]))
        return np.asarray(np.clip(a + t * (b - a), -1e300, 1e300))
    if placement == "coplanar" and n >= 3:
        a, b, c = pool[rng.integers(0, len(pool), 3)]
        s, t = rng.choice([-1e9, -2.0, 2.0, 1e9, 1e15], 2)
        return np.asarray(np.clip(a + s * (b - a) + t * (c - a), -1e300, 1e300))
    # mirror (and coplanar with too few points): reflect an honest value through another one
    a, b = pool[rng.integers(0, len(pool), 2)]
    return np.asarray(2.0 * b - a)


@dataclass(frozen=True)
class Instance:
    """One normal receiver's round.

    ``values`` are what it received (its own exact state at ``self_index``), ``honest`` the
    true states of its normal neighbours (itself included), ``sizes`` each neighbour's
    imprecision size (its own ignored).
    """

    d: int
    kind: str
    model: str
    values: FloatArray
    self_index: int
    sizes: FloatArray
    honest: FloatArray
    honest_sizes: FloatArray
    placements: tuple[str, ...]
    byzantine_rows: tuple[int, ...]
    shape: str = "generic"

    @property
    def robustly_live(self) -> bool:
        """Whether the exact CPIH region is known to have interior: exact states in general
        position (generic honest shape, Byzantine values far away) and a neighbourhood size
        that is not the tight case ``N = (d + 1)(t - 1) + 1`` of the centerpoint theorem, where
        the region is generically a single point (four points in the plane: the diagonals'
        crossing), which a computation that may only shrink the region can lose."""
        n, d = len(self.values), self.d
        t = -(-n // (d + 1))
        far = set(self.placements) <= {"far", "huge_coords"}
        return (not self.sizes.any() and self.shape == "generic" and far
                and n != (d + 1) * (t - 1) + 1)

    @property
    def honest_rows(self) -> list[int]:
        """The rows of normal neighbours (the receiver's own included)."""
        return [k for k in range(len(self.values)) if k not in self.byzantine_rows]

    def snippet(self, rule: str, safe_point: str) -> str:
        """A short Python reproducer."""
        np.set_printoptions(precision=17, floatmode="unique")
        return (
            "import numpy as np\n"
            "from cpih_net.sim.rules import make_rule\n"
            "from cpih_net.sim.step import agent_step\n"
            f"values = np.array({self.values.tolist()!r})\n"
            f"honest = np.array({self.honest.tolist()!r})  # true states of the normal ones\n"
            f"out = agent_step(make_rule({rule!r}, safe_point={safe_point!r}), "
            f"values[{self.self_index}], values, {self.self_index}, "
            f"sizes={self.sizes.tolist()!r}, kind={self.kind!r}, alpha=1.0)\n"
            f"# placements {self.placements}, model {self.model}\n")


def draw_instance(seed: int, *, d: int, n: int, kind: str, model: str, imprecision: str,
                  shape: str, placements: tuple[str, ...], low: float = 0.0,
                  extent: float = 40.0) -> Instance:
    """Build one receiver's round at the sharp bound for neighbourhood size ``n``.

    ``imprecision`` is ``"exact"`` (every size 0), ``"equal"`` or ``"unequal"``; the Byzantine
    values use ``placements`` in turn (one per Byzantine neighbour, cycling).
    """
    rng = np.random.default_rng(seed)
    normal, _f = sharp_split(n, d)
    honest = honest_states(rng, normal, d, shape, low, extent)
    if imprecision == "exact":
        sizes = np.zeros(n)
    elif imprecision == "equal":
        sizes = np.full(n, float(rng.choice([0.01, 0.1, 0.5, 1.0])) * extent / 40.0)
    else:
        sizes = rng.uniform(0.0, 1.5, n) * extent / 40.0
    order = rng.permutation(n)  # neighbourhood rows: order[k] < normal is honest row order[k]
    self_row = int(np.flatnonzero(order == 0)[0])
    anchor = honest.mean(axis=0)
    values = np.empty((n, d))
    honest_sizes = np.empty(normal)
    seen = []
    for row, who in enumerate(order.tolist()):
        if who < normal:
            honest_sizes[who] = sizes[row]
            if who == 0:
                values[row] = honest[0]
            else:
                values[row] = sample_in_region(model, rng, honest[who], kind=kind,
                                               size=float(sizes[row]), anchor=anchor)
            seen.append(values[row])
    seen_arr = np.array(seen)
    used = []
    byz_rows = np.flatnonzero(order >= normal).tolist()
    for k, row in enumerate(byz_rows):
        placement = placements[k % len(placements)]
        used.append(placement)
        values[row] = hostile_value(rng, placement, honest, seen_arr, float(sizes[row]))
    return Instance(d=d, kind=kind, model=model, values=values, self_index=self_row,
                    sizes=sizes, honest=honest, honest_sizes=honest_sizes,
                    placements=tuple(used), byzantine_rows=tuple(byz_rows), shape=shape)
