"""The distance model's region against its definition ``R = {y : |y - o| <= a + b |y - x|}``.

Containment is checked exactly where it can be: the max norm in rational arithmetic
(:class:`fractions.Fraction`, no tolerance), the Euclidean norm with squared distances in
rationals for the region and an inward float margin for the definition. Tightness is checked by
witnesses from the derivation (``docs/imprecision.md``): points of ``R`` (exactly) on or next to
every face of the box, on the ball's boundary in every direction for ``a = 0``.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from cpih_net.errors import InvalidInputError
from cpih_net.geometry import Ball, Box, Point
from cpih_net.geometry.distance import LIMIT, distance_region, norms, validate_growth
from tests.geometry.conftest import examples

coordinate = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
growth = st.one_of(st.just(0.0), st.floats(0.0, 0.95), st.just(0.5))
constant = st.one_of(st.just(0.0), st.floats(0.0, 50.0))


def _q(v: float) -> Fraction:
    return Fraction(float(v))


def in_box_exact(region: Box | Point, y: np.ndarray) -> bool:
    c = region.center
    h = region.half_widths if isinstance(region, Box) else np.zeros_like(c)
    return all(abs(_q(yk) - _q(ck)) <= _q(hk) for yk, ck, hk in zip(y, c, h, strict=True))


def in_ball_exact(region: Ball | Point, y: np.ndarray) -> bool:
    c = region.center
    r = region.radius if isinstance(region, Ball) else 0.0
    return sum((_q(yk) - _q(ck)) ** 2 for yk, ck in zip(y, c, strict=True)) <= _q(r) ** 2


def in_r_max_exact(x: np.ndarray, o: np.ndarray, a: float, b: float, y: np.ndarray) -> bool:
    """``|y - o|_inf <= a + b |y - x|_inf`` in rationals (the definition, exactly)."""
    lhs = max(abs(_q(yk) - _q(ok)) for yk, ok in zip(y, o, strict=True))
    dist = max(abs(_q(yk) - _q(xk)) for yk, xk in zip(y, x, strict=True))
    return lhs <= _q(a) + _q(b) * dist


def in_r_ball_surely(x: np.ndarray, o: np.ndarray, a: float, b: float, y: np.ndarray) -> bool:
    """``|y - o| <= a + b |y - x|`` with a margin far above float rounding (surely in R)."""
    lhs = float(np.linalg.norm(y - o))
    rhs = a + b * float(np.linalg.norm(y - x))
    return lhs <= rhs - 1e-9 * (1.0 + lhs + rhs)


def contains_exact(kind: str, region: object, y: np.ndarray) -> bool:
    if isinstance(region, Point):
        return bool(np.array_equal(region.center, y))
    return in_box_exact(region, y) if kind == "box" else in_ball_exact(region, y)  # type: ignore[arg-type]


def samples_in_r(kind: str, x: np.ndarray, o: np.ndarray, a: float, b: float,
                 rng: np.random.Generator, count: int = 120) -> list[np.ndarray]:
    """Points of R: uniform in the proved superset B(o, (a + bD) / (1 - b)), kept if in R,
    plus points on R's boundary along random rays from o (bisection, kept on the inside)."""
    d = x.size
    dist = float(norms((o - x)[None], kind)[0])
    rho = (a + b * dist) / (1 - b)
    keep: list[np.ndarray] = []
    for _ in range(count):
        if kind == "box":
            y = o + rho * rng.uniform(-1, 1, d)
        else:
            w = rng.standard_normal(d)
            y = o + rho * rng.random() ** (1 / d) * w / np.linalg.norm(w)
        keep.append(y)
    for _ in range(count // 3):  # the boundary, found along rays (t in R at lo, not at hi)
        w = rng.standard_normal(d)
        if kind == "box":
            w = np.sign(w) * (rng.random(d) < 0.5) + w * 1e-3
        w /= float(norms(w[None], kind)[0])
        lo, hi = 0.0, rho * 1.01 + 1e-300
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            y = o + mid * w
            if float(norms((y - o)[None], kind)[0]) <= a + b * float(norms((y - x)[None],
                                                                             kind)[0]):
                lo = mid
            else:
                hi = mid
        keep.append(o + lo * w)
    if kind == "box":
        return [y for y in keep if in_r_max_exact(x, o, a, b, y)]
    return [y for y in keep if in_r_ball_surely(x, o, a, b, y)]


@settings(max_examples=examples(60), deadline=None)
@given(st.sampled_from(["box", "ball"]), st.integers(1, 3), st.lists(coordinate, min_size=6,
       max_size=6), constant, growth, st.integers(0, 2**32 - 1))
def test_region_contains_every_point_of_the_set(kind: str, d: int, coords: list[float], a: float,
                                                b: float, seed: int) -> None:
    x = np.array(coords[:d])
    o = np.array(coords[3:3 + d])
    region = distance_region(kind, x, o, a, b)
    rng = np.random.default_rng(seed)
    points = samples_in_r(kind, x, o, a, b, rng)
    for y in points:
        assert contains_exact(kind, region, y), (region, y)
    # the observed value and (a = 0 aside) the point on the far side are always in R
    assert contains_exact(kind, region, o)


@settings(max_examples=examples(40), deadline=None)
@given(st.integers(1, 3), st.lists(coordinate, min_size=6, max_size=6), constant, growth)
def test_box_faces_are_touched_by_points_of_the_set(d: int, coords: list[float], a: float,
                                                   b: float) -> None:
    """Every face of the box has a point of R (exactly) within 2ab / (1 - b^2) of it (on it,
    up to the rounding margin, for a = 0): the box is the bounding box of R for a = 0."""
    x = np.array(coords[:d])
    o = np.array(coords[3:3 + d])
    region = distance_region("box", x, o, a, b)
    if isinstance(region, Point):
        assert a == 0 and (b == 0 or np.array_equal(x, o))
        return
    v = o - x
    absv = np.abs(v)
    size = 1.0 + float(np.max(np.abs(o))) + float(np.max(np.abs(x)))
    # witnesses 1e-9 inside the faces need the faces well above the coordinates' rounding
    assume(float(np.max(absv)) * b > 1e-5 * size or a > 1e-5 * size)
    slack = 2 * a * b / (1 - b * b)
    for k in range(d):
        for sign in (1.0, -1.0):
            witness = _face_witness(x, o, a, b, k, sign)
            assert in_r_max_exact(x, o, a, b, witness), (k, sign, witness)
            face = region.center[k] + sign * region.half_widths[k]
            gap = abs(face - witness[k])
            scale = 1e-8 * (size + float(np.max(absv)) + a)
            assert gap <= slack + scale, (k, sign, gap, slack)


def _face_witness(x: np.ndarray, o: np.ndarray, a: float, b: float, k: int,
                  sign: float) -> np.ndarray:
    """A point of R as far as the derivation says R reaches along ``sign * e_k`` (shrunk by
    1e-9 so that float rounding keeps it inside): for a = 0 the two cases of the proof, then
    moved on by a / (1 + b) (R0 + B(a / (1 + b)) lies in R)."""
    d = x.size
    v = o - x
    absv = np.abs(v)
    others = [m for m in range(d) if m != k]
    eps = 1e-9
    best_y = o.copy()
    best = 0.0
    if others:  # case A: another axis l carries the norm M = |v_l| / (1 - b)
        ell = max(others, key=lambda m: absv[m])
        big = absv[ell] / (1 - b) * (1 - eps)
        s = b * big * (1 - eps)
        y = o.copy()
        y[ell] = x[ell] + (np.sign(v[ell]) or 1.0) * big
        y[k] = o[k] + sign * s
        if s > best:
            best, best_y = s, y
    away = sign * v[k] > 0  # case B: axis k carries the norm
    s = (b * absv[k] / (1 - b) if away else b * absv[k] / (1 + b)) * (1 - eps)
    if s > best:
        y = o.copy()
        y[k] = o[k] + sign * s
        best, best_y = s, y
    best_y = best_y.copy()
    best_y[k] += sign * a / (1 + b) * (1 - eps)
    return best_y


@settings(max_examples=examples(40), deadline=None)
@given(st.integers(2, 3), st.lists(coordinate, min_size=6, max_size=6), growth,
       st.integers(0, 2**32 - 1))
def test_ball_is_the_apollonius_ball_for_a_zero(d: int, coords: list[float], b: float,
                                                seed: int) -> None:
    """For a = 0 the ball is R itself: just inside its boundary, in every direction, is in R;
    just outside is not."""
    x = np.array(coords[:d])
    o = np.array(coords[3:3 + d])
    assume(np.linalg.norm(o - x) > 1e-6 and b > 1e-3)
    region = distance_region("ball", x, o, 0.0, b)
    assert isinstance(region, Ball)
    dist = float(np.linalg.norm(o - x))
    np.testing.assert_allclose(region.center, (o - b * b * x) / (1 - b * b), rtol=1e-12,
                               atol=1e-12 * dist + 1e-12 * float(np.max(np.abs(o))))
    # the outward margin is a few ulps of the coordinates' magnitude, not of the radius
    scale = max(float(np.max(np.abs(x))), float(np.max(np.abs(o))), 1.0)
    assert region.radius >= b * dist / (1 - b * b) * (1 - 1e-12)
    assert region.radius == pytest.approx(b * dist / (1 - b * b), rel=1e-12, abs=1e-12 * scale)
    rng = np.random.default_rng(seed)
    for _ in range(20):
        w = rng.standard_normal(d)
        w /= np.linalg.norm(w)
        inside = region.center + (1 - 1e-7) * region.radius * w
        outside = region.center + (1 + 1e-7) * region.radius * w
        assert np.linalg.norm(inside - o) <= b * np.linalg.norm(inside - x)
        assert np.linalg.norm(outside - o) > b * np.linalg.norm(outside - x)


def test_ball_with_a_lies_between_the_two_sandwich_balls() -> None:
    x, o = np.zeros(2), np.array([3.0, 4.0])
    a, b = 0.5, 0.25
    region = distance_region("ball", x, o, a, b)
    r0 = b * 5.0 / (1 - b * b)
    assert isinstance(region, Ball)
    assert region.radius == pytest.approx(r0 + a / (1 - b), rel=1e-12)
    # R contains the ball of radius r0 + a / (1 + b) about the same centre: the excess is
    # at most 2ab / (1 - b^2)
    rng = np.random.default_rng(3)
    for _ in range(200):
        w = rng.standard_normal(2)
        y = region.center + (r0 + a / (1 + b)) * (1 - 1e-9) * w / np.linalg.norm(w)
        assert np.linalg.norm(y - o) <= a + b * np.linalg.norm(y - x)
    # and it is tight away from x: o + t e with t = (a + bD) / (1 - b) is in R, on the ball
    t = (a + b * 5.0) / (1 - b)
    far = o + t * o / 5.0
    assert np.linalg.norm(far - o) == pytest.approx(a + b * np.linalg.norm(far - x))
    assert np.linalg.norm(far - region.center) == pytest.approx(region.radius, rel=1e-12)


def test_degenerate_cases() -> None:
    # o = x: the point itself (a = 0), or the box / ball a / (1 - b) around it
    assert distance_region("box", [1.0, 2.0], [1.0, 2.0], 0.0, 0.3) == Point([1.0, 2.0]) or \
        isinstance(distance_region("box", [1.0, 2.0], [1.0, 2.0], 0.0, 0.3), Point)
    assert isinstance(distance_region("ball", [1.0, 2.0], [1.0, 2.0], 0.0, 0.3), Point)
    box = distance_region("box", [1.0, 2.0], [1.0, 2.0], 0.7, 0.3)
    assert isinstance(box, Box)
    np.testing.assert_allclose(box.half_widths, 1.0, rtol=1e-12)
    # b = 0: the constant model's box and ball around o
    box = distance_region("box", [0.0, 0.0], [5.0, 1.0], 0.5, 0.0)
    assert isinstance(box, Box)
    np.testing.assert_allclose(box.center, [5.0, 1.0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(box.half_widths, 0.5, rtol=1e-13)
    ball = distance_region("ball", [0.0, 0.0], [5.0, 1.0], 0.5, 0.0)
    assert isinstance(ball, Ball) and ball.radius == pytest.approx(0.5, rel=1e-13)
    # a = b = 0: exact observations
    assert isinstance(distance_region("box", [0.0], [3.0], 0.0, 0.0), Point)


@pytest.mark.parametrize("kind", ["box", "ball"])
@pytest.mark.parametrize("far", [1e9, 1e100, 1e300, 1.7976931348623157e308])
def test_far_values_give_valid_regions_never_an_error(kind: str, far: float) -> None:
    """A Byzantine value anywhere: a valid finite region (huge, or the point itself beyond
    LIMIT), never an overflow; the observer at -far too (the difference of the two overflows
    in plain arithmetic)."""
    for own in ([0.0, 0.0], [-far, -far], [far, -far]):
        region = distance_region(kind, own, [far, far], 0.5, 0.9)
        assert np.all(np.isfinite(region.center))
        assert contains_exact(kind, region, np.array([far, far]))
        if not isinstance(region, Point):
            extent = region.half_widths if isinstance(region, Box) else region.radius
            assert np.all(np.isfinite(extent))
            assert float(np.max(np.abs(region.center) + extent)) <= LIMIT


@pytest.mark.parametrize("a,b", [(0.0, 1.0), (0.0, -0.1), (-1.0, 0.1), (math.nan, 0.1),
                                 (0.0, math.inf), (0.0, 1.5)])
def test_impossible_parameters_are_rejected(a: float, b: float) -> None:
    with pytest.raises(InvalidInputError):
        validate_growth(a, b)
    with pytest.raises(InvalidInputError):
        distance_region("box", [0.0], [1.0], a, b)


def test_bad_inputs_are_rejected() -> None:
    with pytest.raises(InvalidInputError):
        distance_region("polytope", [0.0], [1.0], 0.0, 0.1)
    with pytest.raises(InvalidInputError):
        distance_region("box", [0.0, 0.0], [1.0], 0.0, 0.1)
    with pytest.raises(InvalidInputError):
        distance_region("ball", [0.0, math.nan], [1.0, 0.0], 0.0, 0.1)


def test_norms_same_bits_alone_and_in_a_batch() -> None:
    rng = np.random.default_rng(0)
    v = rng.standard_normal((50, 3)) * 10.0 ** rng.integers(-200, 200, (50, 1))
    for kind in ("box", "ball"):
        batch = norms(v, kind)
        for k in range(50):
            assert norms(v[k:k + 1], kind)[0] == batch[k]
        plain = v / 10.0 ** np.floor(np.log10(np.max(np.abs(v), axis=1, keepdims=True)))
        reference = np.linalg.norm(plain, ord=np.inf if kind == "box" else 2, axis=1)
        assert np.allclose(norms(plain, kind), reference, rtol=1e-14)
        assert np.all(np.isfinite(batch))
