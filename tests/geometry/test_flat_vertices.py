"""The vertices of a flat region stay within ``tol`` of every row (``polytope._flat_vertices``).

A flat region's affine hull is fitted to its implicit rows with a rank cut: singular values
below ``1e-6`` of the largest count as zero. Rows that are only *nearly* of the lower rank
tilt along the hull by up to that much, so far from the fitted point the hull leaves the
thin region: on the frozen region of campaign 2026 run 4220 a vertex exceeded an implicit row
by 82.6 ``tol`` and lay 0.4 frame units (``1.1e8 tol``) from the region; an attacker's
needle (below) pushes the excess up like the square root of the row count and the distance
to the whole box. The subspace is now clipped by every row when that happens.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from cpih_net.geometry import hulls, polytope
from tests.geometry.test_highs import _stalling_region

#: Every vertex is within this many ``tol`` of every row (the clip relaxes the implicit rows
#: by ``tol``, the region's own tolerance; the rest is rounding).
WITHIN = 1.0 + 1e-6


def linf_distance(p: np.ndarray, A: np.ndarray, bb: np.ndarray) -> float:
    """The L-inf distance from ``p`` to ``{A x <= bb}``, from its definition (one LP; inf
    when it is empty)."""
    d = A.shape[1]
    eye = np.eye(d)
    a_ub = np.vstack([np.hstack([A, np.zeros((A.shape[0], 1))]),
                      np.hstack([eye, -np.ones((d, 1))]), np.hstack([-eye, -np.ones((d, 1))])])
    res = linprog(np.r_[np.zeros(d), 1.0], A_ub=a_ub, b_ub=np.r_[bb - A @ p, np.zeros(2 * d)],
                  bounds=[(None, None)] * d + [(0, None)], method="highs")
    return float(res.fun) if res.status == 0 else math.inf


def test_the_frozen_flat_region_keeps_its_vertices_within_tol_of_every_row() -> None:
    A, b, tol, centre = _stalling_region()
    implicit = polytope._implicit_equalities(A, b, tol, centre)
    assert 0 < int(implicit.sum()) < A.shape[0]
    v = polytope._vertices_in_unit_frame(A, b, tol)
    assert v.shape == (2, 3)  # a segment, not the empty set
    assert float(np.max(A @ v.T - b[:, None])) <= WITHIN * tol  # was 82.6 tol
    for p in v:
        assert linf_distance(p, A, b + tol) <= 1e-3 * tol  # was 1.1e8 tol for one vertex
    # and most of the region's extent along its direction is kept (the segment is a face of
    # the tolerant region: 0.00506 of 0.00569 frame units)
    u = np.linalg.svd(A[implicit])[2][-1]
    ends = sorted(float(linprog(c * u, A_ub=A, b_ub=b + tol, bounds=[(None, None)] * 3,
                                method="highs").x @ u) for c in (1.0, -1.0))
    got = sorted(float(x) for x in v @ u)
    assert ends[0] - tol <= got[0] < got[1] <= ends[1] + tol
    assert got[1] - got[0] >= 0.5 * (ends[1] - ends[0])


def _needle(m: int, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """The attacker's needle: ``m`` rows around the ``z`` axis and two tilted by ``delta``
    (every row implicit; the region along ``z`` is about ``tol / delta`` long)."""
    theta = 2 * np.pi * np.arange(m) / m
    flat = np.column_stack([np.cos(theta), np.sin(theta), np.zeros(m)])
    tilt = np.array([[1.0, 0.0, delta], [-1.0, 0.0, -delta]])
    return np.vstack([flat, tilt / np.linalg.norm(tilt, axis=1)[:, None]]), np.zeros(m + 2)


@settings(max_examples=12, deadline=None)
@given(m=st.integers(3, 200), scale=st.floats(0.01, 0.9), tol=st.sampled_from([1e-9, 1e-7]))
def test_an_attackers_needle_gets_no_vertex_outside_it(m: int, scale: float, tol: float) -> None:
    """The tilt just below the rank cut (``delta = scale * 1e-6 sqrt(m / 2)``): before, the
    vertices were the box's ends of the ``z`` axis, ``delta / tol`` outside the tilted rows
    (up to 18,000 ``tol`` at ``m = 2048``) and about one box away from the needle."""
    delta = scale * 1e-6 * math.sqrt(m / 2)
    A, b = _needle(m, delta)
    lo, hi = -np.ones(3), np.ones(3)
    v = polytope._vertices_from_halfspaces(A, b, lo, hi, tol)
    assert v.shape[0] > 0  # the needle is not empty: its axis through 0 is in it
    assert float(np.max(A @ v.T - b[:, None])) <= WITHIN * tol
    box = np.vstack([A, np.eye(3), -np.eye(3)])
    bb = np.concatenate([b + tol, hi, -lo])
    assert max(linf_distance(p, box, bb) for p in v) <= 1e-3 * tol


def test_the_rounds_end_when_an_intersected_row_stays_exceeded(monkeypatch: pytest.MonkeyPatch
                                                              ) -> None:
    """``hulls._intersect_by_rounds`` adds the rows a result's vertices exceed by more than
    ``tol``; when they are all in already (a result that exceeds its own rows: by rounding, or
    the flat vertices above before their clip), another round is the same round, and it went
    on forever. Here every subset's result is made to exceed its rows by up to ``8 tol``: the rounds
    now end with the intersection of every row."""
    A, b, tol, _ = _stalling_region()
    rng = np.random.default_rng(2026)
    extra = rng.normal(size=(hulls.MANY_HALFSPACES, 3))
    extra /= np.linalg.norm(extra, axis=1)[:, None]
    u = np.vstack([np.eye(3), -np.eye(3), A, extra])
    values = np.concatenate([np.ones(6), b, np.full(extra.shape[0], 10.0)])
    bounds = (-np.ones(3), np.ones(3))
    real: Any = polytope.ConvexPolytope.from_halfspaces.__func__  # type: ignore[attr-defined]
    calls = []

    def loose(cls: Any, A_: Any, b_: Any, **kw: Any) -> polytope.ConvexPolytope:
        calls.append(len(b_))
        if len(calls) > 10:
            raise AssertionError("the rounds do not end")
        whole = len(b_) == len(values)
        return real(cls, A_, np.asarray(b_) + (0.0 if whole else 8 * kw["tol"]), **kw)

    monkeypatch.setattr(polytope.ConvexPolytope, "from_halfspaces", classmethod(loose))
    region = hulls._intersect_by_rounds(u, values, tol, bounds)
    assert calls[-1] == len(values)  # the last one is the intersection of every row
    assert float(np.max(u @ region.vertices.T - values[:, None])) <= WITHIN * tol
