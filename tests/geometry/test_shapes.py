"""The region shapes (``geometry.shapes``): one module each, looked up by name everywhere.

Every registered shape is checked against its definition: its region has the right class and
size, its norm is the definition's (and has the same bits alone and in a batch), each
observation model's draw lies in its region (the boundary draw on the boundary), and the
vectorised uniform draw equals the one-point draw bit for bit. The consumers (scenario kinds,
the observation models, the distance regions, the campaign draws) take exactly the registry's
names, and a hostile name is refused by each with a precise error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cpih_net.errors import CpihError, InvalidInputError
from cpih_net.geometry import Box, Point, Region
from cpih_net.geometry.distance import distance_region, distance_set_contains, norms
from cpih_net.geometry.shapes import SHAPES, region_of_size, shape
from tests.geometry.conftest import examples

NAMES = sorted(SHAPES)


def _definition_norm(name: str, w: np.ndarray) -> np.ndarray:
    return {"box": np.max(np.abs(w), axis=1), "ball": np.linalg.norm(w, axis=1)}[name]


def test_the_registry_lists_box_then_ball_and_every_consumer_takes_its_names() -> None:
    from cpih_net.sim.scenario import IMPRECISION_KINDS, ImprecisionConfig

    assert list(SHAPES) == ["box", "ball"]  # campaigns draw in this order: seeds stay
    assert tuple(SHAPES) == IMPRECISION_KINDS
    for name, found in SHAPES.items():
        assert found.name == name and shape(name) is found
        assert ImprecisionConfig(kind=name, size=1.0).kind == name
        assert repr(found) == f"shape({name!r})"


def test_campaign_draws_only_registered_shapes() -> None:
    from orchestrator.campaign import draw_scenario

    kinds = {draw_scenario(7, k).imprecision.kind for k in range(40)}
    assert kinds == set(SHAPES)


@pytest.mark.parametrize("hostile", ["hexagon", "Box", "box ", "", "__class__", "ball\x00"])
def test_hostile_kind_names_are_refused_everywhere(hostile: str) -> None:
    from cpih_net.errors import ScenarioError
    from cpih_net.sim.observe import observe, region_around
    from cpih_net.sim.scenario import ImprecisionConfig

    with pytest.raises(InvalidInputError, match="unknown region kind"):
        shape(hostile)
    with pytest.raises(InvalidInputError, match="unknown region kind"):
        region_around(hostile, [0.0, 0.0], 1.0)
    with pytest.raises(InvalidInputError, match="unknown region kind"):
        distance_region(hostile, [0.0, 0.0], [1.0, 0.0], 0.1, 0.1)
    with pytest.raises(InvalidInputError, match="unknown region kind"):
        norms([[1.0, 2.0]], hostile)
    for model in ("uniform", "worst_case", "gaussian"):
        with pytest.raises(InvalidInputError, match="unknown region kind"):
            observe(model, 1, 2, 0, 1, [5.0, 5.0], kind=hostile, size=1.0, anchor=[0.0, 0.0])
    with pytest.raises(ScenarioError):
        ImprecisionConfig(kind=hostile, size=1.0)
    assert issubclass(InvalidInputError, CpihError)


@settings(max_examples=examples(40), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), name=st.sampled_from(NAMES), d=st.integers(1, 4),
       size=st.floats(1e-6, 1e3))
def test_every_shape_draws_inside_its_region(seed: int, name: str, d: int, size: float) -> None:
    found = shape(name)
    rng = np.random.default_rng(seed)
    centre = rng.uniform(-100, 100, d)
    region = region_of_size(name, centre, size)
    assert type(region) is found.region_class
    assert region == found.region(centre, size)
    slack = 1e-9 * (size + float(np.max(np.abs(centre))))
    for draw in (found.sample_uniform(rng, centre, size),
                 found.sample_gaussian(rng, centre, size, 0.5 * size)):
        assert draw.shape == (d,)
        assert region.contains(draw, tol=slack)
        assert found.norms((draw - centre)[None])[0] <= size + slack
    away = rng.standard_normal(d)
    edge = found.sample_boundary(centre, size, away)
    assert region.contains(edge, tol=slack)
    assert found.norms((edge - centre)[None])[0] == pytest.approx(size, abs=slack)
    assert region_of_size(name, centre, 0.0) == Point(centre)


@settings(max_examples=examples(40), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), name=st.sampled_from(NAMES), m=st.integers(1, 6),
       d=st.integers(1, 5), exponent=st.integers(-300, 300))
def test_norms_are_the_definitions_and_batch_independent(seed: int, name: str, m: int, d: int,
                                                        exponent: int) -> None:
    rng = np.random.default_rng(seed)
    w = rng.standard_normal((m, d)) * 10.0 ** exponent
    got = shape(name).norms(w)
    with np.errstate(over="ignore", under="ignore"):
        scaled = _definition_norm(name, w / 10.0 ** exponent) * 10.0 ** exponent
    assert np.all(np.isfinite(got))
    assert got == pytest.approx(scaled, rel=1e-12)
    for k in range(m):  # a row alone has the same bits as in the batch
        assert shape(name).norms(w[k:k + 1])[0] == got[k]
    assert np.array_equal(norms(w, name), got)


@settings(max_examples=examples(30), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 5), d=st.integers(1, 4))
def test_vectorised_uniform_draws_are_the_one_point_draws(seed: int, m: int, d: int) -> None:
    for found in SHAPES.values():
        if not found.draws_uniforms:
            with pytest.raises(NotImplementedError):
                found.uniform_offsets(np.zeros((m, d)), np.ones(m))
            continue
        rng = np.random.default_rng(seed)
        centres = rng.uniform(-10, 10, (m, d))
        sizes = rng.uniform(0.1, 2.0, m)
        u = np.random.default_rng(seed + 1).random((m, d))
        batch = centres + found.uniform_offsets(u, sizes)
        one = np.random.default_rng(seed + 1)  # yields the same uniforms, row by row
        for k in range(m):
            assert np.array_equal(found.sample_uniform(one, centres[k], float(sizes[k])),
                                  batch[k])


@settings(max_examples=examples(25), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), name=st.sampled_from(NAMES), d=st.integers(1, 3),
       a=st.floats(0.0, 2.0), b=st.floats(0.0, 0.9))
def test_distance_regions_of_every_shape_hold_the_model_set(seed: int, name: str, d: int,
                                                           a: float, b: float) -> None:
    """Brute force from the definition: points of ``R`` sampled along rays from ``o`` (the
    farthest one on each ray found by bisection) lie in the shape's distance region."""
    rng = np.random.default_rng(seed)
    x, o = rng.uniform(-5, 5, d), rng.uniform(-5, 5, d)
    region = distance_region(name, x, o, a, b)
    assert isinstance(region, (Point, shape(name).region_class))
    for _ in range(8):
        ray = rng.standard_normal(d)
        ray /= float(shape(name).norms(ray[None])[0]) or 1.0
        lo, hi = 0.0, 1e3
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if distance_set_contains(name, x, o, a, b, o + mid * ray):
                lo = mid
            else:
                hi = mid
        far = o + lo * ray
        assert distance_set_contains(name, x, o, a, b, far)
        assert region.contains(far, tol=1e-9 * (1 + float(np.max(np.abs(far)))))


@settings(max_examples=examples(30), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), d=st.integers(1, 3), power=st.integers(-8, 8))
def test_every_region_class_knows_its_bounds_and_its_frame(seed: int, d: int, power: int) -> None:
    """What the general route asks of any region (``_bounds``, ``_in_frame``), against the
    support function: the bounds are ``-h(-e_k)`` and ``h(e_k)``, and the framed region's
    support is ``(h(u) - u.origin) / scale``."""
    from cpih_net.geometry import Ball, Box, Polytope

    rng = np.random.default_rng(seed)
    c = rng.uniform(-10, 10, d)
    regions = [Point(c), Box(c, rng.uniform(0.1, 2, d)), Ball(c, float(rng.uniform(0.1, 2))),
               Polytope(c + rng.uniform(-1, 1, (d + 2, d)))]
    origin, scale = rng.uniform(-5, 5, d), 2.0 ** power
    eye = np.eye(d)
    u = rng.standard_normal((8, d))
    for region in regions:
        lo, hi = region._bounds()
        assert np.allclose(hi, region.support(eye), rtol=1e-12, atol=1e-12)
        assert np.allclose(lo, region.lower(eye), rtol=1e-12, atol=1e-12)
        framed = region._in_frame(origin, scale)
        assert type(framed) is type(region)
        expected = (region.support(u) - u @ origin) / scale
        assert np.allclose(framed.support(u), expected, rtol=1e-9, atol=1e-9 / scale)


@settings(max_examples=examples(30), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), d=st.integers(1, 3), power=st.integers(-8, 8),
       m=st.integers(0, 12))
def test_regions_moved_into_the_frame_at_once_are_the_regions_moved_one_by_one(
        seed: int, d: int, power: int, m: int) -> None:
    """``in_frame`` (points and boxes in one numpy pass) gives, region by region, the type and
    the very floats of ``_in_frame``; near the float range's end (a centre that overflows in
    the frame) it refuses like the one-by-one route."""
    from cpih_net.errors import InvalidRegionError
    from cpih_net.geometry import Ball, Polytope
    from cpih_net.geometry.regions import in_frame

    rng = np.random.default_rng(seed)
    makers = [lambda c: Point(c), lambda c: Box(c, rng.uniform(0, 2, d)),
              lambda c: Box(c, 0.0), lambda c: Ball(c, float(rng.uniform(0, 2))),
              lambda c: Polytope(c + rng.uniform(-1, 1, (d + 2, d)))]
    regions = [makers[int(rng.integers(0, len(makers)))](rng.uniform(-10, 10, d))
               for _ in range(m)]
    origin, scale = rng.uniform(-5, 5, d), 2.0 ** power
    moved = in_frame(regions, origin, scale)
    assert len(moved) == len(regions)
    for region, got in zip(regions, moved, strict=True):
        want = region._in_frame(origin, scale)
        assert type(got) is type(want) and got == want, (region, got, want)
        assert all(a.tobytes() == b.tobytes() for a, b in zip(got._key(), want._key(),
                                                                 strict=True))
    huge = [Point(np.full(d, 1.5e308)), Point(np.full(d, -1.0))]
    with np.errstate(over="ignore"):
        with pytest.raises(InvalidRegionError):
            huge[0]._in_frame(np.full(d, -1.5e308), 1.0)
        with pytest.raises(InvalidRegionError):
            in_frame(huge, np.full(d, -1.5e308), 1.0)


#: A shape package of one module, as a user would add a shape: one file, nothing else edited.
DIAMOND_MODULE = '''
import numpy as np
from cpih_net.geometry import Polytope
from cpih_net.geometry.shapes.base import Shape
from cpih_net.geometry.shapes.box import BOX  # imported shapes are not this module's


class DiamondShape(Shape):
    name = "diamond"
    rank = 7
    region_class = Polytope
    description = "the l1 ball of radius size"

    def region(self, center, size):
        c = np.asarray(center, dtype=float)
        eye = np.eye(c.size) * size
        return Polytope.of_vertices(np.vstack([c + eye, c - eye]))

    def norms(self, w):
        return np.abs(w).sum(axis=1)

    def distance_region(self, x, o, a, b):
        raise NotImplementedError

    def sample_uniform(self, rng, center, size):
        raise NotImplementedError

    def sample_boundary(self, center, size, away):
        raise NotImplementedError

    def sample_gaussian(self, rng, center, size, scale):
        raise NotImplementedError


DIAMOND = DiamondShape()
'''


def test_a_new_shape_is_one_module_the_registry_finds(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    from cpih_net.geometry.shapes import discover

    package = tmp_path / "more_shapes"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "diamond.py").write_text(DIAMOND_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    found = discover("more_shapes")
    assert list(found) == ["diamond"]  # not the box its module imports
    region = found["diamond"].region([1.0, 2.0], 0.5)
    assert region.contains([1.25, 2.25]) and not region.contains([1.3, 2.3])
    assert list(discover("cpih_net.geometry.shapes")) == list(SHAPES) == ["box", "ball"]
    (package / "again.py").write_text(DIAMOND_MODULE.replace('"diamond"', '"kite"'))
    with pytest.raises(InvalidInputError, match="clashes"):  # rank 7 twice
        discover("more_shapes")


class Lens(Region):
    """A curved region without vertices, not a Ball: only its support and circumscribed box."""

    def __init__(self, center: list[float], radius: float) -> None:
        self._c, self._r = np.asarray(center, dtype=float), float(radius)

    def _key(self) -> tuple[np.ndarray, ...]:
        return (self._c, np.array([self._r]))

    @property
    def dim(self) -> int:
        return int(self._c.size)

    @property
    def center(self) -> np.ndarray:
        return self._c

    @property
    def vertices(self) -> None:
        return None

    def _support(self, u: np.ndarray) -> np.ndarray:
        return np.asarray(u @ self._c + self._r * np.linalg.norm(u, axis=1))

    def _contains(self, x: np.ndarray, tol: float) -> bool:
        return bool(np.linalg.norm(x - self._c) <= self._r + tol)

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self._c - self._r, self._c + self._r

    def _in_frame(self, origin: np.ndarray, scale: float) -> Region:
        return Lens(list((self._c - origin) / scale), self._r / scale)

    def circumscribed(self, tolerance: float) -> Region:
        return Box(self._c, self._r * (1 + tolerance))


def test_a_curved_region_of_a_new_class_goes_through_its_circumscribed_polytope() -> None:
    """The general route needs of a region only what docs/geometry.md lists: a curved class
    that is not a Ball is replaced by its circumscribed polytope (the safe side), as balls are."""
    from cpih_net.geometry import cpih_region
    from cpih_net.geometry.depth import default_ball_tolerance

    centres = [[0.0, 0.0], [4.0, 0.0], [5.0, 3.0], [2.0, 5.0], [-1.0, 3.0], [2.0, 2.0]]
    radii = [0.5, 0.3, 0.6, 0.4, 0.5, 0.2]
    tol = default_ball_tolerance(2)
    lenses = cpih_region([Lens(c, r) for c, r in zip(centres, radii, strict=True)])
    boxes = cpih_region([Box(c, r * (1 + tol)) for c, r in zip(centres, radii, strict=True)])
    assert lenses.dim == 2 and lenses.equals_exact(boxes, 1e-9)
