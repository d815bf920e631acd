"""``geometry.highs.solve`` is ``scipy.optimize.linprog`` bit for bit (status, message, ``x``,
objective, marginals) on the programs the geometry poses and on hostile ones: ties, many rows
through one vertex, repeated rows, signed zeros, infeasible, unbounded, far-apart offsets, all
three methods with and without presolve. Without scipy's binding it is ``linprog`` itself."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from scipy.optimize import linprog

from cpih_net.geometry import highs
from cpih_net.geometry.polytope import _IPM_ITERATIONS, _LP_OPTIONS, _LP_RETRIES

Program = tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[float | None, float | None]]]

# the geometry's own calls (``polytope._lp``: the first ask, then its retries, every one with
# its iteration limit: the simplex asks get ``highs.simplex_limit``, 1,024 for every program
# here), the same without their limits, and limits small enough to be reached
_SIMPLEX = {"maxiter": highs.SIMPLEX_ITERATIONS_FLOOR}
METHODS: list[tuple[str, dict[str, Any]]] = [
    ("highs", _SIMPLEX), *[(m, {**_SIMPLEX, **extra}) for m, extra in _LP_RETRIES],
    ("highs", {}), *_LP_RETRIES, ("highs-ipm", {}), ("highs-ipm", {"presolve": False}),
    ("highs", {"presolve": False}), ("highs-ds", {"maxiter": 1}), ("highs-ipm", {"maxiter": 2}),
    ("highs", {"maxiter": 1}), ("highs", {"presolve": False, "maxiter": 2})]


def _chebyshev(A: np.ndarray, b: np.ndarray, cap: float | None = 4.0) -> Program:
    """The Chebyshev-centre program of ``A x <= b`` as the geometry poses it."""
    A = A / np.linalg.norm(A, axis=1, keepdims=True)
    m, d = A.shape
    c = np.zeros(d + 1)
    c[-1] = -1.0
    return c, np.hstack([A, np.ones((m, 1))]), b, [(None, None)] * d + [(None, cap)]


def _programs() -> list[tuple[str, Program]]:
    rng = np.random.default_rng(2026)
    out: list[tuple[str, Program]] = []
    for d in (2, 3):
        u = rng.standard_normal((60, d))
        out.append((f"random {d}-D", _chebyshev(u, rng.uniform(0.5, 2.0, 60))))
        # every row through one vertex: a degenerate optimum, ties among the bases
        out.append((f"all tight {d}-D", _chebyshev(u, np.zeros(60), cap=None)))
        # each row three times over (the halfspaces of several subsets)
        rep = np.repeat(u[:20], 3, axis=0)
        out.append((f"repeated {d}-D", _chebyshev(rep, np.repeat(rng.uniform(1, 2, 20), 3))))
        # a flat polytope: two opposite rows with touching offsets
        flat = np.vstack([u[:30], np.eye(d)[:1], -np.eye(d)[:1]])
        offsets = np.concatenate([rng.uniform(1, 2, 30), [0.25, -0.25]])
        out.append((f"flat {d}-D", _chebyshev(flat, offsets)))
        # offsets far apart: 1e-8 next to 1e8
        out.append((f"far {d}-D", _chebyshev(u[:40], 10.0 ** rng.uniform(-8, 8, 40))))
        # empty: x_0 <= -1 and -x_0 <= -1
        empty = np.vstack([np.eye(d)[:1], -np.eye(d)[:1], u[:10]])
        c, A, b, bounds = _chebyshev(empty, np.concatenate([[-1.0, -1.0], np.ones(10)]))
        out.append((f"negative radius {d}-D", (c, A, b, bounds)))
        out.append((f"infeasible {d}-D", (c, A, b, [*bounds[:-1], (0.0, 4.0)])))
    # signed zeros, an exactly zero row and column, integer-valued ties
    A = np.array([[1.0, -0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, -1.0, 0.0], [0.0, 0.0, 0.0],
                  [1.0, 1.0, -0.0]])
    out.append(("zeros", (np.array([-1.0, -1.0, 0.0]), A, np.array([1.0, 1.0, 0.0, 0.0, 1.0]),
                          [(0.0, None), (0.0, None), (-1.0, 1.0)])))
    # unbounded: minimise -x_0 with nothing above it
    out.append(("unbounded", (np.array([-1.0, 0.0]), np.array([[-1.0, 0.0], [0.0, 1.0]]),
                              np.array([0.0, 1.0]), [(None, None), (None, None)])))
    # the slack-maximising program of the implicit-equality test (a box of slacks)
    m = 12
    u = rng.standard_normal((m, 3))
    out.append(("slacks", (np.concatenate([np.zeros(3), -np.ones(m)]), np.hstack([u, np.eye(m)]),
                           rng.uniform(0, 1e-9, m), [(None, None)] * 3 + [(0.0, 1.0)] * m)))
    return out


def _same(expected: Any, got: highs.LPResult) -> None:
    assert got.status == expected.status
    assert got.message == expected.message
    assert got.nit == expected.nit
    assert (got.x is None) == (expected.x is None)
    if expected.x is not None:
        assert got.x is not None and got.marginals is not None
        assert got.x.tobytes() == np.asarray(expected.x).tobytes()
        assert got.fun == expected.fun
        assert got.marginals.tobytes() == np.asarray(expected.ineqlin.marginals).tobytes()


@pytest.mark.parametrize(("name", "program"), _programs(), ids=lambda v: v if isinstance(v, str) else "")
@pytest.mark.parametrize(("method", "extra"), METHODS, ids=lambda v: str(v))
def test_solve_is_linprog_bit_for_bit(name: str, program: Program, method: str,
                                      extra: dict[str, bool]) -> None:
    c, A, b, bounds = program
    options = {**_LP_OPTIONS, **extra}
    expected = linprog(c, A_ub=A, b_ub=b, bounds=bounds, method=method, options=options)
    got = highs.solve(c, A, b, bounds, method, options)
    _same(expected, got)


def test_the_programs_reach_every_answer() -> None:
    """The corpus is hostile enough to matter: solved, infeasible and unbounded all occur, and
    so does a simplex stopped by its iteration limit."""
    seen = {highs.solve(*program, "highs", _LP_OPTIONS).status for _, program in _programs()}
    assert {0, 2, 3} <= seen
    stopped = {highs.solve(*program, "highs", {**_LP_OPTIONS, "maxiter": 1}).status
               for _, program in _programs()}
    assert 1 in stopped


def test_the_binding_is_used_and_cheaper() -> None:
    """This scipy has the binding (else the speed-up is gone without a test failing)."""
    assert highs._binding() is not None


@pytest.mark.parametrize("route", ["no binding", "unknown option"])
def test_without_the_binding_it_is_linprog(route: str, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = {"n": 0}
    real = linprog

    def counted(*args: Any, **kwargs: Any) -> Any:
        calls["n"] += 1
        return real(*args, **kwargs)

    import scipy.optimize
    monkeypatch.setattr(scipy.optimize, "linprog", counted)
    options: dict[str, Any] = dict(_LP_OPTIONS)
    if route == "no binding":
        monkeypatch.setattr(highs, "_binding", lambda: None)
    else:
        options["time_limit"] = 100.0
    for _, (c, A, b, bounds) in _programs()[:4]:
        _same(real(c, A_ub=A, b_ub=b, bounds=bounds, method="highs", options=options),
              highs.solve(c, A, b, bounds, "highs", options))
    assert calls["n"] == 4


def test_a_program_highs_fails_on_fails_the_same_way() -> None:
    """A Chebyshev-centre program of campaign 2026 run 274 (3-D ``vaidya_garg``, offsets far
    apart in the unit frame) on which HiGHS gives up with presolve: the failure (status 4,
    its message) and what the retries answer are linprog's, bit for bit."""
    from pathlib import Path

    data = np.load(Path(__file__).parent / "data" / "highs-fails-2026-274.npz")
    bounds = [(None if np.isnan(lo) else float(lo), None if np.isnan(hi) else float(hi))
              for lo, hi in zip(data["lo"], data["hi"], strict=True)]
    statuses = []
    for method, extra in METHODS:
        options = {**_LP_OPTIONS, **extra}
        expected = linprog(data["c"], A_ub=data["A"], b_ub=data["b"], bounds=bounds,
                           method=method, options=options)
        got = highs.solve(data["c"], data["A"], data["b"], bounds, method, options)
        _same(expected, got)
        statuses.append(got.status)
    assert statuses[0] == 4  # the failure path is exercised


def test_a_binding_that_answers_otherwise_stands_down(monkeypatch: pytest.MonkeyPatch) -> None:
    """Another scipy whose internals answer differently (here: one ulp off) fails the
    self-check on first use: ``solve`` is then ``linprog`` itself."""
    import dataclasses

    real = highs._by_highs

    def off(*args: Any) -> highs.LPResult:
        res = real(*args)
        return res if res.x is None else dataclasses.replace(res, x=np.nextafter(res.x, np.inf))

    monkeypatch.setattr(highs, "_by_highs", off)
    highs._binding.cache_clear()
    try:
        assert highs._binding() is None
        c, A, b, bounds = _programs()[0][1]
        _same(linprog(c, A_ub=A, b_ub=b, bounds=bounds, method="highs", options=_LP_OPTIONS),
              highs.solve(c, A, b, bounds, "highs", _LP_OPTIONS))
    finally:
        highs._binding.cache_clear()


@pytest.mark.parametrize("bad", [np.inf, -np.inf, np.nan])
@pytest.mark.parametrize("where", ["c", "A_ub", "b_ub"])
def test_a_program_with_a_value_that_is_not_finite_is_refused_as_by_linprog(
        bad: float, where: str) -> None:
    # coordinates near the largest floats overflow into the program; linprog refuses it with a
    # ValueError (which the geometry's fallbacks catch) and so must solve, not answer it
    program = {"c": np.array([0.0, 0.0, -1.0]),
               "A_ub": np.array([[1.0, 0.0, 1.0], [-1.0, 0.0, 1.0], [0.0, 1.0, 1.0],
                                 [0.0, -1.0, 1.0]]),
               "b_ub": np.array([1.0, 1.0, 1.0, 1.0])}
    program[where] = program[where].copy()
    program[where].flat[1] = bad
    bounds = [(None, None)] * 3
    with pytest.raises(ValueError) as by_linprog:
        linprog(program["c"], A_ub=program["A_ub"], b_ub=program["b_ub"], bounds=bounds,
                method="highs")
    with pytest.raises(ValueError) as by_solve:
        highs.solve(program["c"], program["A_ub"], program["b_ub"], bounds)
    assert str(by_solve.value) == str(by_linprog.value)


def _stalling_region() -> tuple[np.ndarray, np.ndarray, float, tuple[np.ndarray, float]]:
    """The thin region of campaign 2026 run 4220 (3-D ``cpih_self``, two ``evaluating``
    attackers, round 15) whose implicit equalities ``polytope._implicit_equalities`` decides:
    258 distinct unit rows ``A x <= b + tol`` in the unit frame, with its Chebyshev centre."""
    from pathlib import Path

    data = np.load(Path(__file__).parent / "data" / "highs-ipm-stalls-2026-4220.npz")
    return data["A"], data["b"], float(data["tol"]), (data["x0"], float(data["radius"]))


def _stalling_program() -> Program:
    """Its slack program (maximise the capped slacks of every row). Every method fails on it,
    and HiGHS' interior-point method, which sets no iteration limit of its own, never
    converges: the run went on for over an hour at about 0.6 ms an iteration."""
    A, b, tol, _ = _stalling_region()
    m, d = A.shape
    return (np.concatenate([np.zeros(d), -np.ones(m)]), np.hstack([A, np.eye(m)]), b + tol,
            [(None, None)] * d + [(0.0, 1.0)] * m)


def test_the_interior_point_retries_stop_at_their_limit_as_linprog_does() -> None:
    c, A, b, bounds = _stalling_program()
    options = {**_LP_OPTIONS, "maxiter": _IPM_ITERATIONS}
    expected = linprog(c, A_ub=A, b_ub=b, bounds=bounds, method="highs-ipm", options=options)
    got = highs.solve(c, A, b, bounds, "highs-ipm", options)
    _same(expected, got)
    assert got.status == 1  # stopped by the limit (without it: no answer within an hour)


def test_every_interior_point_retry_has_an_iteration_limit() -> None:
    assert all(0 < extra.get("maxiter", 0) <= 10_000
               for method, extra in _LP_RETRIES if method == "highs-ipm")


def test_the_geometry_gives_up_on_the_stalling_program_instead_of_hanging() -> None:
    """``polytope._lp`` asks every method in turn and returns the last failure, which each
    caller meets by shrinking. In a child process with a deadline far above its cost (about
    a second), so that an unbounded retry fails this test instead of hanging the suite."""
    import subprocess
    import sys

    code = (
        "import numpy as np, tests.geometry.test_highs as t\n"
        "from cpih_net.geometry.polytope import _lp\n"
        "c, A, b, bounds = t._stalling_program()\n"
        "print(_lp(c, A, b, bounds).status)\n")
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["4"]  # the last retry's failure: no answer, no hang


def test_the_stalling_region_gets_the_row_by_row_answer() -> None:
    """Past the failed slack program, the certificates and the rows' own LPs decide every row
    as the definition does: one LP per row for its largest slack (``_max_slack_rows`` over all
    rows, the reference)."""
    from cpih_net.geometry import polytope

    A, b, tol, centre = _stalling_region()
    got = polytope._implicit_equalities(A, b, tol, centre)
    reference = polytope._max_slack_rows(A, b, tol, np.ones(A.shape[0], dtype=bool))
    assert got.tolist() == reference.tolist()
    assert 0 < int(got.sum()) < A.shape[0]  # a flat region: some rows tight, not all


def test_every_ask_of_the_geometry_has_an_iteration_limit(monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    """``polytope._lp`` on a program every method fails on (so that it asks them all): the
    first ask and the dual-simplex retry carry the program's simplex limit, the interior-point
    retries ``_IPM_ITERATIONS``; none runs unbounded."""
    from cpih_net.geometry import polytope

    asked: list[tuple[str, dict[str, Any]]] = []
    real = highs.solve

    def spy(c: Any, A: Any, b: Any, bounds: Any, method: str = "highs",
            options: Any = None) -> highs.LPResult:
        asked.append((method, dict(options or {})))
        return real(c, A, b, bounds, method, options)

    monkeypatch.setattr(highs, "solve", spy)
    c, A, b, bounds = _stalling_program()
    polytope._lp(c, A, b, bounds)
    assert [m for m, _ in asked] == ["highs", *[m for m, _ in _LP_RETRIES]]
    limit = highs.simplex_limit(*A.shape)
    assert limit >= 16 * sum(A.shape)
    assert [o["maxiter"] for _, o in asked] == [
        _IPM_ITERATIONS if m == "highs-ipm" else limit for m, _ in asked]


@pytest.mark.parametrize(("rows", "columns"), [(1, 1), (6, 4), (258, 261), (5000, 5003)])
def test_the_simplex_limit_is_far_above_what_solves_take(rows: int, columns: int) -> None:
    # the geometry's solves take at most 1.34 (rows + columns) iterations (bench/lp_iterations.py)
    limit = highs.simplex_limit(rows, columns)
    assert limit >= max(highs.SIMPLEX_ITERATIONS_FLOOR, 16 * (rows + columns))
    assert limit < 32 * (rows + columns) + highs.SIMPLEX_ITERATIONS_FLOOR
    assert limit & (limit - 1) == 0  # a power of two: few option sets


#: The attacker's hook, run in a child: every limit made tiny (an attacker who could make
#: solves need more iterations than the limits allow gets this), then the geometry asked about
#: the stalling region. Prints the first ask's status; whether every row the row-by-row
#: reference finds implicit is implicit (a face: only smaller); whether every vertex of the
#: region lies in the hull of the vertices found without the hook (only smaller), and how many.
_TINY_LIMITS = """
import numpy as np, tests.geometry.test_highs as t
from scipy.optimize import linprog
from cpih_net.geometry import highs, polytope
A, b, tol, centre = t._stalling_region()
whole = polytope._vertices_in_unit_frame(A, b, tol)
reference = polytope._max_slack_rows(A, b, tol, np.ones(A.shape[0], dtype=bool))
def in_hull(x):
    n = whole.shape[0]
    res = linprog(np.zeros(n), A_eq=np.vstack([whole.T, np.ones(n)]), b_eq=np.append(x, 1.0),
                  bounds=(0, None), method="highs", options={"primal_feasibility_tolerance": 1e-7})
    return res.status == 0
retries = polytope._LP_RETRIES
for limit in LIMITS:
    polytope.highs.simplex_limit = lambda rows, columns: limit
    polytope._LP_RETRIES = tuple((m, {**o, "maxiter": limit} if "maxiter" in o else o)
                                 for m, o in retries)
    c, lp_A, lp_b, bounds = t._stalling_program()
    print(highs.solve(c, lp_A, lp_b, bounds, "highs",
                      {**polytope._LP_OPTIONS, "maxiter": limit}).status)
    got = polytope._implicit_equalities(A, b, tol, centre)
    print(bool(np.all(got >= reference)), int(got.sum()), int(reference.sum()))
    v = polytope._vertices_in_unit_frame(A, b, tol)
    print(all(in_hull(x) for x in v), v.shape[0])
"""


def test_a_solve_stopped_by_its_limit_is_met_by_shrinking() -> None:
    """Every LP of the geometry stopped after 1 and after 30 iterations (status 1): the stopped
    solves are failures like any other, met by shrinking (more rows taken as implicit, a
    smaller or empty vertex set), never by a bigger region or an exception. In a child
    process with a deadline, so that an unbounded solve fails this test instead of hanging
    the suite."""
    import subprocess
    import sys
    from pathlib import Path

    limits = (1, 30)
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, "-c", f"LIMITS = {limits!r}\n" + _TINY_LIMITS],
                          cwd=root, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().split("\n")
    assert len(lines) == 3 * len(limits)
    sizes = []
    for k in range(len(limits)):
        first, implicit, vertices = lines[3 * k: 3 * k + 3]
        assert first == "1"  # the first ask stopped by its limit
        superset, got, reference = implicit.split()
        assert superset == "True" and int(got) >= int(reference) > 0
        inside, count = vertices.split()
        assert inside == "True"
        sizes.append(int(count))
    assert sizes[0] == 0 < sizes[1]  # all asks stopped: empty; some answered: the face
