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

from cpih_net.sim.adversaries import STRATEGIES, AdversaryContext, Strategy, make_strategy
from cpih_net.sim.checks import AgreementReport, HullDistance, RunMonitor, SafetyReport, diameter
from cpih_net.sim.engine import initial_states, simulate
from cpih_net.sim.executor import DaskExecutor, Executor, LocalExecutor, RunFailure
from cpih_net.sim.network import Network, ResilienceReport, check_resilience, make_network
from cpih_net.sim.observe import observe, observe_many, region_around
from cpih_net.sim.random import StreamKind, random_batch, stream
from cpih_net.sim.results import SimulationResult, write_outputs
from cpih_net.sim.rules import RULES, UpdateRule, make_rule
from cpih_net.sim.scenario import (
    Scenario,
    load_scenario,
    scenario_from_dict,
    scenario_to_dict,
    with_overrides,
)
from cpih_net.sim.step import StepOutcome, agent_step
from cpih_net.sim.sweep import SweepPoint, expand_grid, run_sweep

__all__ = [
    "RULES",
    "STRATEGIES",
    "AdversaryContext",
    "AgreementReport",
    "DaskExecutor",
    "Executor",
    "HullDistance",
    "LocalExecutor",
    "Network",
    "ResilienceReport",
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
