"""The geometry's linear programs, solved by HiGHS exactly as ``scipy.optimize.linprog`` solves
them, without its per-call set-up.

``linprog(method="highs")`` on the small dense programs of the geometry (a Chebyshev centre
over a few hundred rows in 3-D) spends about twice the solve itself on what surrounds it: it
parses and validates the inputs, checks each option against a new HiGHS options manager, builds
a sparse matrix and packs the answer (campaign 2026's 3-D runs: 3.2 times the solve). :func:`solve`
hands HiGHS the same model with the same options (set once per method, by the rules of scipy's
own wrapper) and reads back the same fields, so every answer has the same bits: the same
status, the same ``x``, the same marginals. It needs scipy's HiGHS binding
(``scipy.optimize._highspy``, scipy >= 1.15) and calls ``linprog`` itself without it, for
options it does not know, or when the binding answers a few probe programs otherwise than
``linprog`` (checked once, on first use: internals of another shape stand down).
``tests/geometry/test_highs.py`` holds the two to the same bits on ties, infeasible, unbounded,
degenerate and far-apart programs.

Examples
--------
>>> res = solve(np.array([-1.0, -1.0]), np.array([[1.0, 2.0], [3.0, 1.0]]), np.array([4.0, 6.0]),
...             [(0.0, None), (0.0, None)])
>>> res.status, res.x.round(6).tolist()
(0, [1.6, 1.2])
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["LPResult", "simplex_limit", "solve"]

FloatArray = NDArray[np.float64]
Bounds = Sequence[tuple[float | None, float | None]]

#: ``linprog``'s HiGHS methods and the solver each asks for (``None``: HiGHS chooses).
_SOLVERS: dict[str, str | None] = {"highs": None, "highs-ds": "simplex", "highs-ipm": "ipm"}

#: The options :func:`solve` passes on itself; any other goes to ``linprog``.
_KNOWN = frozenset({"presolve", "dual_feasibility_tolerance", "primal_feasibility_tolerance",
                    "maxiter"})

#: ``linprog``'s default ``tol``, from which its final feasibility check derives its own.
_CHECK_TOL = 1e-9

#: Simplex iterations allowed per row and column of a program (:func:`simplex_limit`).
SIMPLEX_ITERATIONS_PER_SIZE = 16
#: The fewest simplex iterations any program is allowed.
SIMPLEX_ITERATIONS_FLOOR = 1024


def simplex_limit(rows: int, columns: int) -> int:
    """The simplex iterations a program of ``rows`` x ``columns`` is allowed: ``16 (rows +
    columns)`` rounded up to a power of two, at least 1,024.

    HiGHS sets no limit of its own, so a program an attacker shapes could keep it pivoting
    without bound. The geometry's programs take at most ``1.34 (rows + columns)`` simplex
    iterations (``bench/lp_iterations.py``; campaign 2026's first 275 runs with d = 2-3 and no
    attacker evaluating the receiver's rule, 13,775 programs, and its first 30 with d = 2-3
    and every strategy, 17,407 programs: most take 4-15 iterations, the slack programs of thin
    regions up to 332 with 321 rows; the geometry's test corpus, 6,057 programs, at most 110),
    so the limit is twelve times above any solve seen, and a program stopped by it (status 1)
    is a solver failure like any other. Each iteration's work is bounded by the
    program's size, so the limit bounds the whole solve's. A power of two, so that few
    distinct option sets are built (:func:`_options` caches them).

    Examples
    --------
    >>> simplex_limit(6, 4), simplex_limit(258, 261)
    (1024, 16384)
    """
    wanted = SIMPLEX_ITERATIONS_PER_SIZE * (int(rows) + int(columns))
    return max(SIMPLEX_ITERATIONS_FLOOR, 1 << max(wanted - 1, 0).bit_length())


@dataclass(frozen=True)
class LPResult:
    """What the geometry reads of a linear program's answer (``linprog``'s fields)."""

    #: 0 solved, 1 iteration or time limit, 2 infeasible, 3 unbounded, 4 numerical trouble
    status: int
    message: str
    #: the solution (``None`` unless HiGHS found an optimum)
    x: FloatArray | None
    #: the objective's value at ``x`` (``None`` with ``x``)
    fun: float | None
    #: the marginals of the inequality rows (``None`` with ``x``)
    marginals: FloatArray | None
    #: iterations HiGHS made (``linprog``'s ``nit``: simplex iterations, else interior-point
    #: ones; 0 when it did not run)
    nit: int = 0


def solve(c: FloatArray, A_ub: FloatArray, b_ub: FloatArray, bounds: Bounds,
          method: str = "highs", options: Mapping[str, Any] | None = None) -> LPResult:
    """``min c x`` subject to ``A_ub x <= b_ub`` and the ``bounds`` (``(lo, hi)`` per variable,
    ``None`` unbounded), as ``scipy.optimize.linprog(..., method=method, options=options)``.

    Parameters
    ----------
    c : ndarray, shape (n,)
    A_ub : ndarray, shape (m, n)
        Dense, finite.
    b_ub : ndarray, shape (m,)
    bounds : sequence of (float or None, float or None)
    method : {"highs", "highs-ds", "highs-ipm"}
    options : mapping, optional
        ``presolve``, the two feasibility tolerances and ``maxiter`` (``linprog``'s: the limit
        of both simplex and interior-point iterations); any other option goes to ``linprog``.

    Returns
    -------
    LPResult
        The same bits as ``linprog``'s ``status``, ``x`` and ``ineqlin.marginals``.
    """
    opts = dict(options or {})
    core = _binding()
    cost = np.array(c, dtype=np.float64).reshape(-1)
    A = np.array(A_ub, dtype=np.float64)
    rhs = np.array(b_ub, dtype=np.float64).reshape(-1)
    if core is None or method not in _SOLVERS or not set(opts) <= _KNOWN or \
            not (np.isfinite(cost).all() and np.isfinite(A).all() and np.isfinite(rhs).all()):
        # linprog also checks its input: a program with a value that is not finite (coordinates
        # near the largest floats overflow) gets its ValueError, not the binding's answer
        return _by_linprog(c, A_ub, b_ub, bounds, method, opts)
    return _by_highs(core, cost, A, rhs, bounds, _options(method, tuple(sorted(opts.items()))))


def _by_linprog(c: FloatArray, A_ub: FloatArray, b_ub: FloatArray, bounds: Bounds, method: str,
                options: dict[str, Any]) -> LPResult:
    from scipy.optimize import linprog

    res: Any = linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=list(bounds), method=method,
                       options=options)
    marginals = res.get("ineqlin", {}).get("marginals") if res.x is not None else None
    return LPResult(int(res.status), str(res.message), res.x,
                    None if res.x is None else float(res.fun),
                    None if marginals is None else np.asarray(marginals), int(res.nit))


@lru_cache(maxsize=1)
def _binding() -> Any:
    """scipy's HiGHS binding, or ``None`` without it or when it does not answer a few programs
    exactly as ``linprog`` does (another scipy's internals: the fast path stands down)."""
    b = _load()
    if b is None:
        return None
    try:
        agrees = all(_agree(_by_highs(b, *program, _options(method, given)),
                            _by_linprog(*program, method, dict(given)))
                     for program in _PROBES for method, given in _PROBE_METHODS)
    except Exception:  # internals of another shape: linprog does the work
        return None
    return b if agrees else None


#: What :func:`_binding` asks both ways: a Chebyshev-centre program (solved) and one with no
#: feasible point.
_PROBES: tuple[tuple[FloatArray, FloatArray, FloatArray, Bounds], ...] = (
    (np.array([0.0, 0.0, -1.0]),
     np.array([[1.0, 0.0, 1.0], [-1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [-0.6, -0.8, 1.0]]),
     np.array([1.0, 1.0, 2.0, 1.0]), [(None, None), (None, None), (None, 4.0)]),
    (np.array([1.0, 0.0]), np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([-1.0, -1.0]),
     [(None, None), (0.0, 1.0)]),
)
_PROBE_METHODS: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...] = (
    ("highs", (("dual_feasibility_tolerance", 1e-10), ("primal_feasibility_tolerance", 1e-10))),
    ("highs-ds", (("presolve", False),)),
)


def _agree(a: LPResult, b: LPResult) -> bool:
    """The same answer, bit for bit."""
    def bits(v: FloatArray | None) -> bytes | None:
        return None if v is None else np.asarray(v, dtype=np.float64).tobytes()
    return (a.status, a.message, bits(a.x), a.fun, bits(a.marginals), a.nit) == \
        (b.status, b.message, bits(b.x), b.fun, bits(b.marginals), b.nit)


@lru_cache(maxsize=1)
def _load() -> Any:
    """scipy's HiGHS binding and the helpers ``linprog`` judges its answer with, or ``None``."""
    try:
        import scipy.optimize._highspy._core as core
        from scipy.optimize._highspy import _highs_options
        from scipy.optimize._highspy._highs_wrapper import check_option
        from scipy.optimize._linprog_highs import _highs_to_scipy_status_message
        from scipy.optimize._linprog_util import _check_result
    except ImportError:
        return None
    needed = ("HighsLp", "_Highs", "HighsOptions", "HighsOptionType", "HighsStatus",
              "HighsModelStatus", "HighsDebugLevel", "MatrixFormat", "kHighsInf",
              "simplex_constants")
    if not all(hasattr(core, name) for name in needed):
        return None
    return _Binding(core, _highs_options, check_option, _highs_to_scipy_status_message,
                    _check_result)


@dataclass(frozen=True)
class _Binding:
    core: Any
    options_module: Any
    check_option: Any
    to_scipy_status: Any
    check_result: Any


@lru_cache(maxsize=64)
def _options(method: str, given: tuple[tuple[str, Any], ...]) -> Any:
    """The HiGHS options ``linprog`` sets for ``method`` and ``given``, by its wrapper's rules
    (an option HiGHS refuses is left at its default), once per method and options."""
    b = _load()
    core = b.core
    opts = dict(given)
    # linprog's _linprog_highs: every option it names, in its order, ``None`` where unset
    wanted: dict[str, Any] = {
        "presolve": opts.get("presolve", True),
        "solver": _SOLVERS[method],
        "time_limit": None,
        "highs_debug_level": core.HighsDebugLevel.kHighsDebugLevelNone,
        "dual_feasibility_tolerance": opts.get("dual_feasibility_tolerance"),
        "ipm_optimality_tolerance": None,
        "log_to_console": False,
        "mip_max_nodes": None,
        "output_flag": False,
        "primal_feasibility_tolerance": opts.get("primal_feasibility_tolerance"),
        "simplex_dual_edge_weight_strategy": None,
        "simplex_strategy": core.simplex_constants.SimplexStrategy.kSimplexStrategyDual,
        "ipm_iteration_limit": opts.get("maxiter"),
        "simplex_iteration_limit": opts.get("maxiter"),
        "mip_rel_gap": None,
    }
    highs = core._Highs()
    out = core.HighsOptions()
    manager = b.options_module.HighsOptionsManager()
    for key, val in wanted.items():
        if val is None:
            continue
        kind = manager.get_option_type(key)
        if kind == -1:
            continue
        if key == "presolve":
            val = "on" if val else "off"
        kind = core.HighsOptionType(kind)
        status, _msg = b.check_option(highs, key, val)
        if kind == core.HighsOptionType.kBool and not isinstance(val, bool):
            continue
        if status == 0:
            setattr(out, key, val)
    return out


def _by_highs(b: _Binding, c: FloatArray, A: FloatArray, rhs: FloatArray, bounds: Bounds,
              options: Any) -> LPResult:
    """One program through the binding, as scipy's ``_highs_wrapper`` and ``linprog`` do it."""
    core = b.core
    m, n = A.shape
    limits = np.array([[-np.inf if lo is None else lo, np.inf if hi is None else hi]
                       for lo, hi in bounds], dtype=np.float64).reshape(n, 2)
    lb, ub = _finite(limits[:, 0].copy(), core), _finite(limits[:, 1].copy(), core)
    rhs = _finite(rhs.copy(), core)
    # column by column, the nonzeros (as scipy.sparse.csc_array of the dense matrix)
    cols, rows = np.nonzero(A.T)
    start = np.zeros(n + 1, dtype=np.int32)
    np.cumsum(np.bincount(cols, minlength=n), out=start[1:])
    lp = core.HighsLp()
    lp.num_col_ = n
    lp.num_row_ = m
    lp.a_matrix_.num_col_ = n
    lp.a_matrix_.num_row_ = m
    lp.a_matrix_.format_ = core.MatrixFormat.kColwise
    lp.col_cost_ = c
    lp.col_lower_ = lb
    lp.col_upper_ = ub
    lp.row_lower_ = np.full(m, -core.kHighsInf)
    lp.row_upper_ = rhs
    lp.a_matrix_.start_ = start
    lp.a_matrix_.index_ = rows.astype(np.int32)
    lp.a_matrix_.value_ = A.T[cols, rows]
    highs = core._Highs()
    failed = core.HighsStatus.kError
    if highs.passOptions(options) == failed:
        return _judged(b, highs.getModelStatus(),
                       highs.modelStatusToString(highs.getModelStatus()))
    if highs.passModel(lp) == failed:
        error = core.HighsModelStatus.kModelError
        return _judged(b, error, highs.modelStatusToString(error))
    if highs.run() == failed:
        return _judged(b, highs.getModelStatus(),
                       highs.modelStatusToString(highs.getModelStatus()))
    model = highs.getModelStatus()
    info = highs.getInfo()
    nit = int(info.simplex_iteration_count or info.ipm_iteration_count)
    if model != core.HighsModelStatus.kOptimal:
        return _judged(b, model, f"model_status is {highs.modelStatusToString(model)}; "
                       f"primal_status is "
                       f"{highs.solutionStatusToString(info.primal_solution_status)}", nit)
    solution = highs.getSolution()
    x = np.array(solution.col_value)
    slack = rhs - solution.row_value
    fun = info.objective_function_value
    status, message = b.to_scipy_status(model, highs.modelStatusToString(model))
    status, message = b.check_result(x, fun, status, slack, np.array(slack[m:]), limits,
                                     _CHECK_TOL, message, None)
    return LPResult(int(status), str(message), x, float(fun), np.array(solution.row_dual)[:m],
                    nit)


def _judged(b: _Binding, model: Any, text: str, nit: int = 0) -> LPResult:
    """A program HiGHS did not solve: ``linprog``'s status and message, no solution."""
    status, message = b.to_scipy_status(model, text)
    status, message = b.check_result(None, None, status, None, None, None, _CHECK_TOL, message,
                                     None)
    return LPResult(int(status), str(message), None, None, None, nit)


def _finite(x: FloatArray, core: Any) -> FloatArray:
    """``x`` with its infinities replaced by HiGHS' infinity (scipy's ``_replace_inf``)."""
    infs = np.isinf(x)
    with np.errstate(invalid="ignore"):
        x[infs] = np.sign(x[infs]) * core.kHighsInf
    return x
