"""Deterministic in-process simulation of synchronous resilient consensus.

The layer the researchers use to compare CPIH with the alternatives, and that the distributed
runtime is checked against. It imports :mod:`cpih_net.geometry` only.

Examples
--------
>>> from cpih_net.sim import scenario_from_dict, simulate
>>> result = simulate(scenario_from_dict({"rounds": 5, "rule": {"name": "wmsr"}}))
>>> result.record()["rule"], len(result.trajectory_records())
('wmsr', 36)
"""

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the names below, for type checkers; at run time they load on first use
    from cpih_net.sim.adversaries import (
        STRATEGIES,
        Adversary,
        AdversaryContext,
        Strategy,
        make_strategy,
    )
    from cpih_net.sim.checks import AgreementReport, HullDistance, RunMonitor, SafetyReport, diameter
    from cpih_net.sim.engine import initial_states, simulate
    from cpih_net.sim.executor import DaskExecutor, Executor, LocalExecutor, RunFailure
    from cpih_net.sim.network import Network, ResilienceReport, check_resilience, make_network
    from cpih_net.sim.observe import observe, observe_many, region_around
    from cpih_net.sim.random import StreamKind, random_batch, stream
    from cpih_net.sim.results import SimulationResult, write_outputs
    from cpih_net.sim.rules import RULES, Rule, UpdateRule, make_rule
    from cpih_net.sim.scenario import (
        Scenario,
        load_scenario,
        scenario_from_dict,
        scenario_to_dict,
        with_overrides,
    )
    from cpih_net.sim.step import StepOutcome, agent_step
    from cpih_net.sim.sweep import SweepPoint, expand_grid, run_sweep


#: public name -> the module that defines it. Importing ``cpih_net.sim`` loads none of them:
#: an agent process that needs the step function does not pay for sweeps, executors or plots.
_EXPORTS: dict[str, str] = {
    "Adversary": "cpih_net.sim.adversaries",
    "AdversaryContext": "cpih_net.sim.adversaries",
    "STRATEGIES": "cpih_net.sim.adversaries",
    "Strategy": "cpih_net.sim.adversaries",
    "make_strategy": "cpih_net.sim.adversaries",
    "AgreementReport": "cpih_net.sim.checks",
    "HullDistance": "cpih_net.sim.checks",
    "RunMonitor": "cpih_net.sim.checks",
    "SafetyReport": "cpih_net.sim.checks",
    "diameter": "cpih_net.sim.checks",
    "initial_states": "cpih_net.sim.engine",
    "simulate": "cpih_net.sim.engine",
    "DaskExecutor": "cpih_net.sim.executor",
    "Executor": "cpih_net.sim.executor",
    "LocalExecutor": "cpih_net.sim.executor",
    "RunFailure": "cpih_net.sim.executor",
    "Network": "cpih_net.sim.network",
    "ResilienceReport": "cpih_net.sim.network",
    "check_resilience": "cpih_net.sim.network",
    "make_network": "cpih_net.sim.network",
    "observe": "cpih_net.sim.observe",
    "observe_many": "cpih_net.sim.observe",
    "region_around": "cpih_net.sim.observe",
    "StreamKind": "cpih_net.sim.random",
    "random_batch": "cpih_net.sim.random",
    "stream": "cpih_net.sim.random",
    "SimulationResult": "cpih_net.sim.results",
    "write_outputs": "cpih_net.sim.results",
    "RULES": "cpih_net.sim.rules",
    "Rule": "cpih_net.sim.rules",
    "UpdateRule": "cpih_net.sim.rules",
    "make_rule": "cpih_net.sim.rules",
    "Scenario": "cpih_net.sim.scenario",
    "load_scenario": "cpih_net.sim.scenario",
    "scenario_from_dict": "cpih_net.sim.scenario",
    "scenario_to_dict": "cpih_net.sim.scenario",
    "with_overrides": "cpih_net.sim.scenario",
    "StepOutcome": "cpih_net.sim.step",
    "agent_step": "cpih_net.sim.step",
    "SweepPoint": "cpih_net.sim.sweep",
    "expand_grid": "cpih_net.sim.sweep",
    "run_sweep": "cpih_net.sim.sweep",
}


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'cpih_net.sim' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


__all__ = [
    "RULES",
    "STRATEGIES",
    "Adversary",
    "AdversaryContext",
    "AgreementReport",
    "DaskExecutor",
    "Executor",
    "HullDistance",
    "LocalExecutor",
    "Network",
    "ResilienceReport",
    "Rule",
    "RunFailure",
    "RunMonitor",
    "SafetyReport",
    "Scenario",
    "SimulationResult",
    "StepOutcome",
    "Strategy",
    "StreamKind",
    "SweepPoint",
    "UpdateRule",
    "agent_step",
    "check_resilience",
    "diameter",
    "expand_grid",
    "initial_states",
    "load_scenario",
    "make_network",
    "make_rule",
    "make_strategy",
    "observe",
    "observe_many",
    "random_batch",
    "region_around",
    "run_sweep",
    "scenario_from_dict",
    "scenario_to_dict",
    "simulate",
    "stream",
    "with_overrides",
    "write_outputs",
]
