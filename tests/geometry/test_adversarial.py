"""The adversarial geometry fuzzer: CPIH's promise against hostile values.

The promise: with at most ``F = ceil(N / (d + 1)) - 1`` Byzantine neighbours, a normal
agent's next state lies in the convex hull of its normal neighbours' *current true* states,
whatever the Byzantine neighbours send. The fuzzer sends what an attacker would try (see
:mod:`tests.geometry.adversarial`: near the hull, on its boundary, exact ties, 1 ulp inside
or outside, collinear and coplanar placements, magnitudes ``1e-300 .. 1e300`` of both signs)
through the public step function the simulator and the agents call
(:func:`cpih_net.sim.step.agent_step`), for both CPIH rules, every safe-point rule,
``d = 1, 2, 3``, boxes and balls, exact and imprecise states, the ``uniform`` and
``worst_case`` observation models, and judges each next state with a certified LP test whose
tolerance comes from the honest scale only.

Further properties at the geometry level:

* ``cpih_region`` and ``safe_point`` lie in the hull of the honest regions' true points, for
  true points drawn anywhere in the honest regions (corners included);
* with exact states in general position the CPIH safe region is never empty at the sharp
  bound (the centerpoint theorem; outside its tight case the region has interior), whatever
  far values the Byzantine neighbours send (an attacker must not freeze the agents);
* moving a far Byzantine value farther out along its ray (from ``1e6`` to ``1e9 .. 1e300``
  times the honest scale) never enlarges the safe region beyond rounding of the honest
  scale, and never empties one that has room (the numerical model may only shrink).

The default run is quick; ``-m slow`` runs many more examples.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cpih_net.geometry import (
    SAFE_POINT_RULES,
    Ball,
    Box,
    Point,
    Region,
    cpih_region,
    safe_point,
)
from cpih_net.sim.rules import make_rule
from cpih_net.sim.step import agent_step
from tests.geometry.adversarial import (
    MAGNITUDES,
    PLACEMENTS,
    SHAPES,
    Instance,
    draw_instance,
    excursion,
    honest_scale,
    honest_tolerance,
    sharp_split,
)
from tests.geometry.conftest import examples

RULES = ("cpih", "cpih_self")
seeds = st.integers(0, 2**32 - 1)
placements = st.lists(st.sampled_from(PLACEMENTS), min_size=1, max_size=3).map(tuple)


@st.composite
def instances(draw: st.DrawFn, dims: tuple[int, ...] = (1, 2, 3),
              sizes: tuple[int, int] | None = None) -> Instance:
    """One receiver's round at the sharp bound, hostile values included (``sizes``: the
    neighbourhood sizes drawn from, by default small ones)."""
    d = draw(st.sampled_from(dims))
    # neighbourhoods with at least one Byzantine neighbour at the sharp bound
    low, high = sizes if sizes is not None else (d + 2, {1: 8, 2: 9, 3: 7}[d])
    n = draw(st.integers(low, high))
    return draw_instance(
        draw(seeds), d=d, n=n,
        kind=draw(st.sampled_from(["box", "ball"])),
        model=draw(st.sampled_from(["uniform", "worst_case"])),
        imprecision=draw(st.sampled_from(["exact", "equal", "unequal"])),
        shape=draw(st.sampled_from(SHAPES)),
        placements=draw(placements),
        low=draw(st.sampled_from([0.0, -20.0, 1e3])),
        extent=draw(st.sampled_from([40.0, 1.0, 1e-3, 1e4])))


def check_step(inst: Instance, rule: str, point_rule: str) -> None:
    """The next state (alpha 1: the target itself) is inside the honest hull."""
    try:
        out = agent_step(make_rule(rule, safe_point=point_rule), inst.values[inst.self_index],
                         inst.values, inst.self_index, sizes=inst.sizes, kind=inst.kind,
                         alpha=1.0)
    except Exception as exc:  # a crash on hostile input is a failure too: show the reproducer
        raise AssertionError(f"{rule}/{point_rule}: the step raised {exc!r}\n"
                             + inst.snippet(rule, point_rule)) from exc
    tol = honest_tolerance(inst.honest, inst.honest_sizes)
    gap = excursion(out.state, inst.honest)
    assert gap <= tol, (
        f"{rule}/{point_rule}: next state {out.state.tolist()} is {gap:.3g} outside the honest "
        f"hull (tolerance {tol:.3g}, honest scale {honest_scale(inst.honest):.3g})\n"
        + inst.snippet(rule, point_rule))
    if inst.robustly_live:
        # exact states in general position at the sharp bound: the safe region contains a
        # centerpoint of the states and has interior; far values must not empty it (freeze)
        assert out.target is not None, (
            f"{rule}/{point_rule}: empty safe region with exact states\n"
            + inst.snippet(rule, point_rule))


@settings(max_examples=examples(120), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(inst=instances(dims=(1, 2)), rule=st.sampled_from(RULES),
       point_rule=st.sampled_from(SAFE_POINT_RULES))
def test_next_state_stays_in_the_honest_hull(inst: Instance, rule: str, point_rule: str) -> None:
    check_step(inst, rule, point_rule)


@settings(max_examples=examples(25), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(inst=instances(dims=(3,)), rule=st.sampled_from(RULES),
       point_rule=st.sampled_from(SAFE_POINT_RULES))
def test_next_state_stays_in_the_honest_hull_3d(inst: Instance, rule: str, point_rule: str
                                                ) -> None:
    check_step(inst, rule, point_rule)


@settings(max_examples=examples(3), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(inst=instances(dims=(3,), sizes=(25, 29)), rule=st.sampled_from(RULES),
       point_rule=st.sampled_from(SAFE_POINT_RULES))
def test_next_state_stays_in_the_honest_hull_3d_large(inst: Instance, rule: str, point_rule: str
                                                      ) -> None:
    check_step(inst, rule, point_rule)


@pytest.mark.slow
@settings(max_examples=examples(30), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(inst=instances(dims=(3,), sizes=(25, 29)), rule=st.sampled_from(RULES),
       point_rule=st.sampled_from(SAFE_POINT_RULES))
def test_next_state_stays_in_the_honest_hull_3d_large_many(inst: Instance, rule: str,
                                                           point_rule: str) -> None:
    check_step(inst, rule, point_rule)


@pytest.mark.slow
@settings(max_examples=examples(1500), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(inst=instances(dims=(1, 2)), rule=st.sampled_from(RULES),
       point_rule=st.sampled_from(SAFE_POINT_RULES))
def test_next_state_stays_in_the_honest_hull_many(inst: Instance, rule: str, point_rule: str
                                                  ) -> None:
    check_step(inst, rule, point_rule)


@pytest.mark.slow
@settings(max_examples=examples(150), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(inst=instances(dims=(3,)), rule=st.sampled_from(RULES),
       point_rule=st.sampled_from(SAFE_POINT_RULES))
def test_next_state_stays_in_the_honest_hull_3d_many(inst: Instance, rule: str,
                                                     point_rule: str) -> None:
    check_step(inst, rule, point_rule)


@settings(max_examples=examples(30), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(inst=instances(dims=(2,), sizes=(10, 25)), rule=st.sampled_from(RULES),
       point_rule=st.sampled_from(SAFE_POINT_RULES))
def test_next_state_stays_in_the_honest_hull_big_neighbourhoods(inst: Instance, rule: str,
                                                                point_rule: str) -> None:
    """9 to 24 neighbours in the plane: the simulator's filtered pair route (equal boxes)."""
    check_step(inst, rule, point_rule)


# ---------------------------------------------------------------------------------------------
# the geometry level: cpih_region and safe_point against true points in the honest regions


def _region(kind: str, centre: np.ndarray, size: float) -> Region:
    if size == 0:
        return Point(centre)
    return Box(centre, size) if kind == "box" else Ball(centre, size)


def _true_points(rng: np.random.Generator, inst: Instance, regions: list[Region],
                 honest_rows: list[int]) -> np.ndarray:
    """True points anywhere in the honest regions: corners, boundary and interior."""
    out = []
    for row in honest_rows:
        r, size = regions[row], float(inst.sizes[row])
        c = inst.values[row]
        if isinstance(r, Point) or size == 0:
            out.append(c)
            continue
        if isinstance(r, Box):
            how = rng.random()
            if how < 0.4:  # a corner
                out.append(c + size * rng.choice([-1.0, 1.0], inst.d))
            else:
                out.append(c + size * rng.uniform(-1, 1, inst.d))
        else:
            u = rng.standard_normal(inst.d)
            u /= max(float(np.linalg.norm(u)), 1e-300)
            radius = size if rng.random() < 0.4 else size * rng.random()
            out.append(c + radius * u)
    return np.array(out)


def check_region(inst: Instance, rule: str, point_rule: str, seed: int) -> None:
    own = inst.self_index
    regions = [Point(v) if k == own else _region(inst.kind, v, float(inst.sizes[k]))
               for k, v in enumerate(inst.values)]
    honest_rows = inst.honest_rows
    assert len(honest_rows) == sharp_split(len(regions), inst.d)[0]
    self_index = own if rule == "cpih_self" else None
    region = cpih_region(regions, self_index=self_index)
    point = safe_point(regions, inst.values[own], rule=point_rule, self_index=self_index)
    assert (point is None) == region.is_empty
    if region.is_empty:
        return
    witnesses = [region.vertices, np.asarray(point)[None, :]]
    rng = np.random.default_rng(seed)
    sizes = inst.sizes[honest_rows]
    for _ in range(6):
        truth = _true_points(rng, inst, regions, honest_rows)
        tol = honest_tolerance(truth, sizes)
        for w in witnesses:
            for p in w:
                gap = excursion(p, truth)
                assert gap <= tol, (
                    f"{rule}: safe region point {p.tolist()} is {gap:.3g} outside the hull "
                    f"of true points {truth.tolist()} (tolerance {tol:.3g})\n"
                    + inst.snippet(rule, point_rule))


@settings(max_examples=examples(60), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(inst=instances(dims=(1, 2)), rule=st.sampled_from(RULES),
       point_rule=st.sampled_from(SAFE_POINT_RULES), seed=seeds)
def test_safe_region_inside_the_hull_of_true_points(inst: Instance, rule: str, point_rule: str,
                                                    seed: int) -> None:
    check_region(inst, rule, point_rule, seed)


@settings(max_examples=examples(15), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(inst=instances(dims=(2,), sizes=(25, 34)), rule=st.sampled_from(RULES),
       point_rule=st.sampled_from(SAFE_POINT_RULES), seed=seeds)
def test_safe_region_inside_the_hull_of_true_points_big(inst: Instance, rule: str,
                                                        point_rule: str, seed: int) -> None:
    """More than 24 regions in the plane: the refinement route (points, unequal boxes)."""
    check_region(inst, rule, point_rule, seed)


@pytest.mark.slow
@settings(max_examples=examples(400), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(inst=instances(), rule=st.sampled_from(RULES),
       point_rule=st.sampled_from(SAFE_POINT_RULES), seed=seeds)
def test_safe_region_inside_the_hull_of_true_points_many(inst: Instance, rule: str,
                                                         point_rule: str, seed: int) -> None:
    check_region(inst, rule, point_rule, seed)


# ---------------------------------------------------------------------------------------------
# magnitude invariance: the adversary's magnitude does not move the honest numerics


def _regions_with_outlier(rng: np.random.Generator, d: int, n: int, kind: str, size: float,
                          direction: np.ndarray, magnitude: float) -> tuple[list[Region], float]:
    normal, f = sharp_split(n, d)
    centres = rng.uniform(0.0, 10.0, (normal, d))
    regions: list[Region] = [Point(centres[0])]
    regions += [_region(kind, c, size) for c in centres[1:]]
    scale = honest_scale(centres) + size
    anchor = centres.mean(axis=0)
    for k in range(f):
        u = direction if k == 0 else np.roll(direction, k)
        regions.append(Point(anchor + magnitude * scale * u / np.linalg.norm(u)))
    return regions, scale


@settings(max_examples=examples(40), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=seeds, d=st.sampled_from([1, 2, 2, 3]), kind=st.sampled_from(["box", "ball"]),
       size=st.sampled_from([0.0, 0.0, 0.3, 1.0]), rule=st.sampled_from(RULES),
       far=st.sampled_from([m for m in MAGNITUDES if m >= 1e9]))
def test_far_outliers_neither_enlarge_nor_empty_the_safe_region(
        seed: int, d: int, kind: str, size: float, rule: str, far: float) -> None:
    """The same outlier at 1e6 honest scales and at ``far``: the exact regions differ by about
    1e-6 of the honest scale. The far one may be computed smaller (the numerical model may
    only shrink) but never larger than the near one (up to 1e-5 of the scale), and it must
    not vanish where the near one has room (an inscribed ball of 1e-3 of the scale): a far
    value must not freeze the agent."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(d + 2, {1: 8, 2: 9, 3: 6}[d]))
    direction = rng.standard_normal(d)
    if not np.linalg.norm(direction):
        direction = np.ones(d)
    state = rng.bit_generator.state
    near_regions, scale = _regions_with_outlier(rng, d, n, kind, size, direction, 1e6)
    rng.bit_generator.state = state
    far_regions, _ = _regions_with_outlier(rng, d, n, kind, size, direction, far)
    self_index = 0 if rule == "cpih_self" else None
    a = cpih_region(near_regions, self_index=self_index)
    b = cpih_region(far_regions, self_index=self_index)
    tol = 1e-5 * scale
    if not b.is_empty:
        assert not a.is_empty, f"empty at 1e6 scales, not at {far:g}: {b.vertices.tolist()}"
        assert np.all(a.contains(b.vertices, tol=tol)), (
            f"the region at {far:g} scales {b.vertices.tolist()} is larger than at 1e6 "
            f"scales {a.vertices.tolist()} (scale {scale:.3g})")
    if not a.is_empty and a.is_full_dimensional:
        centre = a.chebyshev_center()
        assert centre is not None
        room = float(np.min(a.b - a.A @ centre))
        if room >= 1e-3 * scale:
            assert not b.is_empty, (
                f"the outlier at {far:g} scales emptied a region with an inscribed ball of "
                f"radius {room:.3g} (scale {scale:.3g}): {a.vertices.tolist()}")
