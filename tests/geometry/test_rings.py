"""The planar kernels (``geometry.rings``) and the general route's 2D intersection, against brute force.

``clip_rings`` clips for the boxes route (a batch) and ``klevel`` (a batch of one); the general
route's 2D intersection (``ConvexPolytope.from_halfspaces``) still has its own scalar clipper
(``docs/geometry.md``, "How", says why). These tests check that route against the brute-force
oracle (scipy's LP and qhull from the definitions), that a polygon has the same bits alone and in
any batch of ``clip_rings``, and ``inscribed_centres`` (the boxes route's Chebyshev centres) on its
degenerate inputs.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cpih_net.geometry import ConvexPolytope
from cpih_net.geometry.rings import clip_rings, inscribed_centres
from tests.geometry import oracle
from tests.geometry.conftest import examples


def _halfplanes(rng: np.random.Generator, m: int, spread: float) -> tuple[np.ndarray, np.ndarray]:
    """``m`` random unit halfplanes around a random point, most of them near it."""
    angles = rng.uniform(0.0, 2 * np.pi, m)
    A = np.column_stack([np.cos(angles), np.sin(angles)])
    centre = rng.uniform(-spread, spread, 2)
    b = A @ centre + rng.uniform(-0.2, 1.0, m) * spread
    return A, b


@settings(max_examples=examples(60), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(3, 14),
       spread=st.sampled_from([1e-3, 1.0, 40.0, 1e4]))
def test_from_halfspaces_in_2d_matches_brute_force(seed: int, m: int, spread: float) -> None:
    rng = np.random.default_rng(seed)
    A, b = _halfplanes(rng, m, spread)
    box = np.vstack([np.eye(2), -np.eye(2)])  # bounded (the oracle caps radii at 1e6)
    A = np.vstack([A, box])
    b = np.concatenate([b, np.full(4, 10 * spread)])
    ours = ConvexPolytope.from_halfspaces(A, b)
    tol = 1e-7 * spread * 10
    found = oracle.chebyshev(A, b)
    if found is None or found[1] < -tol:
        assert ours.is_empty
        return
    if not ours.is_empty:  # safety: nothing outside the true intersection
        assert (ours.vertices @ A.T - b).max() <= tol
    true_vertices = oracle.vertices(A, b, min_radius=1e-6 * spread)
    if true_vertices is not None:  # tightness: the true intersection lies inside ours
        assert ours.is_full_dimensional
        assert np.all(ours.contains(true_vertices, tol=tol))
        # the Chebyshev centre (of the clipped ring's polytope) has the LP's radius
        centre = ours.chebyshev_center()
        assert centre is not None
        radius = float(np.min(b - A @ centre))
        assert radius == pytest.approx(found[1], abs=tol, rel=1e-9)


@settings(max_examples=examples(40), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), batch=st.integers(1, 6))
def test_clip_rings_has_the_same_bits_alone_and_in_a_batch(seed: int, batch: int) -> None:
    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, 10))
    rings = np.empty((batch, 4, 2))
    for q in range(batch):
        lo, hi = rng.uniform(-5, 0, 2), rng.uniform(0.1, 5, 2)
        rings[q] = [(lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])]
    angles = rng.uniform(0, 2 * np.pi, (batch, k))
    ux, uy = np.cos(angles), np.sin(angles)
    g = rng.uniform(-1.0, 3.0, (batch, k))
    tol = np.full(batch, 1e-9)
    counts = np.full(batch, 4)
    together = clip_rings(rings, counts, ux, uy, g, tol)
    for q in range(batch):
        alone = clip_rings(rings[q:q + 1], counts[q:q + 1], ux[q:q + 1], uy[q:q + 1],
                           g[q:q + 1], tol[q:q + 1])[0]
        assert np.array_equal(alone, together[q])
        if alone.shape[0]:  # every vertex satisfies every halfplane (to tol) and the box
            assert np.all(alone @ np.vstack([ux[q], uy[q]]) <= g[q] + 1e-8)


def test_inscribed_centres_refuses_strips_and_masks_padding() -> None:
    # parallel constraints only (a strip): no triple is regular, no centre (the caller, the
    # boxes route, then goes through the polytope)
    ax = np.array([[1.0, -1.0, 1.0]])
    ay = np.array([[0.0, 0.0, 0.0]])
    _, _, found = inscribed_centres(ax, ay, np.array([[1.0, 1.0, 2.0]]),
                                    np.ones((1, 3), dtype=bool), np.array([1e-9]))
    assert not found[0]
    # a padded row (valid False) that would cut everything away is ignored
    b = np.array([[1.0, 1.0, 1.0, 1.0, -100.0]])
    axp = np.array([[1.0, -1.0, 0.0, 0.0, 1.0]])
    ayp = np.array([[0.0, 0.0, 1.0, -1.0, 0.0]])
    valid = np.array([[True, True, True, True, False]])
    px, py, found = inscribed_centres(axp, ayp, b, valid, np.array([1e-9]))
    assert found[0] and px[0] == pytest.approx(0.0, abs=1e-12)
    assert py[0] == pytest.approx(0.0, abs=1e-12)
