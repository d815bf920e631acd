"""Faults as data: validation, determinism, link fates, and the in-process fault simulator."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

import cpih_net.sim.engine as engine
import cpih_net.sim.faultsim as faultsim
from cpih_net.errors import ScenarioError
from cpih_net.sim.engine import simulate
from cpih_net.sim.faults import (
    FaultSchedule,
    RandomFaults,
    down_agents,
    link_fate,
    make_fault,
    resolve_schedule,
)
from cpih_net.sim.scenario import load_scenario, scenario_from_dict, scenario_to_dict
from cpih_net.sim.step import Steps, agent_step, required_heard
from orchestrator.campaign import draw_scenario, minimise, to_toml


@pytest.mark.parametrize(("fault", "message"), [
    ({"kind": "crsh"}, "inject.faults[0].kind: must be one of"),
    ({"kind": "crash"}, "inject.faults[0].targets: a 'crash' fault needs"),
    ({"kind": "crash", "targets": [9]}, "inject.faults[0].targets: agent 9 is not in [0, 6)"),
    ({"kind": "drop", "p": 1.5}, "inject.faults[0].p: must be a probability"),
    ({"kind": "drop", "start": 4, "stop": 2}, "inject.faults[0].stop: must be 0"),
    ({"kind": "drop", "model": "bursty"}, "inject.faults[0].model: must be one of"),
    ({"kind": "delay", "delay_ms": -1.0}, "inject.faults[0].delay_ms: must be a finite"),
    ({"kind": "partition"}, "inject.faults[0].groups: a 'partition' fault needs"),
    ({"kind": "partition", "groups": [[0, 1], [1, 2]]}, "inject.faults[0].groups[1]: an agent"),
    ({"kind": "delay", "dealy_ms": 5}, "inject.faults[0].dealy_ms: unknown field (did you mean 'delay_ms'?)"),
    ({"kind": "drop", "los_bad": 0.5}, "inject.faults[0].los_bad: unknown field (did you mean 'loss_bad'?)"),
])
def test_invalid_faults_name_the_field(fault: dict[str, object], message: str) -> None:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict({"inject": {"faults": [fault]}})
    assert str(info.value).startswith(message), str(info.value)


def test_invalid_random_schedule_names_the_field() -> None:
    with pytest.raises(ScenarioError, match=r"^inject\.random\.kinds\[0\]: must be one of"):
        scenario_from_dict({"inject": {"random": {"count": 2, "kinds": ["meteor"]}}})


def test_a_scenario_without_faults_has_an_empty_schedule() -> None:
    s = scenario_from_dict({})
    assert s.inject.empty
    assert resolve_schedule(s.inject, seed=0, agents=6, rounds=10) == ()


def test_schedule_round_trips_through_dict_and_toml(tmp_path: Path) -> None:
    s = scenario_from_dict({"inject": {
        "faults": [{"kind": "crash", "targets": [2], "start": 3, "stop": 6},
                   {"kind": "partition", "groups": [[0, 1]], "start": 2, "stop": 4}],
        "random": {"count": 2}}})
    assert scenario_from_dict(scenario_to_dict(s)) == s
    path = tmp_path / "s.toml"
    path.write_text(to_toml(scenario_to_dict(s)))
    assert load_scenario(path) == s


def test_random_schedule_is_determined_by_the_seed() -> None:
    sched = FaultSchedule(random=RandomFaults(count=6))
    a = resolve_schedule(sched, seed=3, agents=7, rounds=20)
    assert a == resolve_schedule(sched, seed=3, agents=7, rounds=20)
    assert a != resolve_schedule(sched, seed=4, agents=7, rounds=20)
    assert len(a) == 6
    for spec in a:
        assert 1 <= spec.start <= 20
        assert all(0 <= t < 7 for t in spec.targets)


def test_random_schedule_spawns_one_stream_per_fault() -> None:
    """Adding faults to a random schedule does not change the ones drawn before."""
    few = resolve_schedule(FaultSchedule(random=RandomFaults(count=3)), seed=5, agents=6,
                           rounds=30)
    more = resolve_schedule(FaultSchedule(random=RandomFaults(count=5)), seed=5, agents=6,
                            rounds=30)
    assert more[:3] == few


def test_link_fates_are_deterministic_and_respect_groups() -> None:
    faults = (make_fault("drop", p=0.5, targets=(0, 1), peers=(2,)),)
    fates = [link_fate(faults, 9, r, 0, 2).dropped for r in range(1, 200)]
    assert fates == [link_fate(faults, 9, r, 0, 2).dropped for r in range(1, 200)]
    assert 60 < sum(fates) < 140
    assert not any(link_fate(faults, 9, r, 0, 3).dropped for r in range(1, 50))
    assert not any(link_fate(faults, 9, r, 2, 0).dropped for r in range(1, 50))


def test_partition_drops_exactly_the_crossing_links() -> None:
    faults = (make_fault("partition", groups=((0, 1),), start=2, stop=4),)
    assert link_fate(faults, 0, 2, 0, 3).dropped and link_fate(faults, 0, 3, 4, 1).dropped
    assert not link_fate(faults, 0, 2, 0, 1).dropped
    assert not link_fate(faults, 0, 2, 3, 4).dropped  # the rest form one side
    assert not link_fate(faults, 0, 4, 0, 3).dropped  # healed


def _burst_lengths(flags: list[bool]) -> list[int]:
    out, run = [], 0
    for f in flags:
        if f:
            run += 1
        elif run:
            out.append(run)
            run = 0
    return out + ([run] if run else [])


def test_gilbert_elliott_losses_come_in_bursts() -> None:
    ge = (make_fault("drop", model="gilbert_elliott", p_bad=0.1, r_good=0.2),)
    lost = [link_fate(ge, 1, r, 0, 1).dropped for r in range(1, 2001)]
    rate = sum(lost) / len(lost)
    iid = (make_fault("drop", p=rate),)
    lost_iid = [link_fate(iid, 1, r, 0, 1).dropped for r in range(1, 2001)]
    # stationary loss of the chain is p_bad / (p_bad + r_good) = 1/3
    assert 0.25 < rate < 0.42
    assert np.mean(_burst_lengths(lost)) > 2.5 * np.mean(_burst_lengths(lost_iid))


def test_each_fault_kind_changes_the_fate() -> None:
    one = {
        "delay": make_fault("delay", delay_ms=30, jitter_ms=10),
        "duplicate": make_fault("duplicate", p=1.0),
        "reorder": make_fault("reorder", p=1.0),
        "corrupt": make_fault("corrupt", p=1.0, bytes=3),
    }
    fate = {k: link_fate((v,), 0, 1, 0, 1) for k, v in one.items()}
    assert 0.030 <= fate["delay"].delay_s <= 0.040 and fate["delay"].delivered_in_round
    assert fate["duplicate"].duplicated and fate["duplicate"].delivered_in_round
    assert fate["reorder"].reordered and not fate["reorder"].delivered_in_round
    assert len(fate["corrupt"].corrupt) == 3 and not fate["corrupt"].delivered_in_round


def test_down_agents_covers_crash_and_pause_spans() -> None:
    faults = (make_fault("crash", targets=(1,), start=2, stop=4),
              make_fault("pause", targets=(3,), start=3))
    assert down_agents(faults, 1) == frozenset()
    assert down_agents(faults, 3) == {1, 3}
    assert down_agents(faults, 9) == {3}


def test_fault_simulator_without_faults_is_the_simulator() -> None:
    s = scenario_from_dict({"rounds": 15, "agents": 7, "imprecision": {"size": 0.3},
                            "adversary": {"count": 2, "strategy": "drift"}})
    assert np.array_equal(faultsim.simulate_faulty(s).result.states, simulate(s).states)


def test_crashed_agents_do_not_move_while_down() -> None:
    s = scenario_from_dict({"rounds": 8, "agents": 6, "rule": {"name": "mean"},
                            "inject": {"faults": [{"kind": "crash", "targets": [2],
                                                   "start": 3, "stop": 6}]}})
    run = faultsim.simulate_faulty(s)
    states = run.result.states
    assert np.array_equal(states[2, 2], states[5, 2])  # rounds 3, 4, 5: frozen
    assert not np.array_equal(states[5, 2], states[6, 2])  # moves again after restart
    assert run.counts["agent_rounds_down"] == 3


# --------------------------------------------------------------------------- the guard

STARVED = {"seed": 1, "rounds": 10, "agents": 7, "dim": 2, "imprecision": {"size": 0.2},
           "adversary": {"count": 2, "strategy": "random"},
           # agent 0 hears only itself and the two Byzantine agents
           "inject": {"faults": [{"kind": "drop", "targets": [1, 2, 3, 4], "peers": [0]}]}}


def test_cpih_stays_put_when_it_hears_too_few_neighbours() -> None:
    run = faultsim.simulate_faulty(scenario_from_dict(STARVED))
    assert run.result.resilience.all_sharp
    assert run.result.safety.held, run.result.safety
    assert run.counts["starved_agent_rounds"] == 0  # it heard 3 = the level: it may move...
    # ...but only inside the depth-3 region of {itself, two Byzantine}: its own state
    assert np.allclose(run.result.states[:, 0], run.result.states[0, 0])


def test_recomputing_the_level_from_the_heard_count_would_be_unsafe(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The bug the guard fixes: the default level, recomputed from 3 heard regions, is 1."""

    def unguarded(rule, own, values, si, *, sizes, kind, alpha, heard=None, memory=None,
                  per_distance=0.0, senders=None):  # type: ignore[no-untyped-def]
        out, empty = np.array(own, dtype=float), np.zeros(len(own), dtype=bool)
        for b in range(len(own)):
            keep = np.ones(values.shape[1], bool) if heard is None else np.array(heard[b])
            keep[si[b]] = True
            step = agent_step(rule, own[b], values[b][keep], int(np.cumsum(keep)[si[b]] - 1),
                              sizes=sizes[b][keep], kind=kind, alpha=alpha)
            out[b], empty[b] = step.state, step.empty
        return Steps(out, empty, np.zeros(len(own), dtype=bool), None)

    monkeypatch.setattr(engine, "guarded_steps", unguarded)
    run = faultsim.simulate_faulty(scenario_from_dict(STARVED))
    assert not run.result.safety.held


def test_required_heard_is_the_full_neighbourhood_level() -> None:
    assert required_heard(7, 2, None) == 3
    assert required_heard(3, 2, None) == 1
    assert required_heard(10, 1, 4) == 4


# --------------------------------------------------------------------------- campaign bits


def test_campaign_scenarios_are_deterministic_and_valid() -> None:
    for i in range(20):
        a = draw_scenario(11, i)
        assert a == draw_scenario(11, i)
        assert scenario_from_dict(tomllib.loads(to_toml(scenario_to_dict(a)))) == a


def test_minimise_keeps_the_failure_and_shrinks() -> None:
    s = scenario_from_dict({"rounds": 30, "inject": {"random": {"count": 4}}})

    def fails(t):  # type: ignore[no-untyped-def]
        return t.rounds >= 7  # any fault set; needs 7 rounds

    small = minimise(s, fails)
    assert fails(small) and small.rounds == 7 and small.inject.faults == ()


def test_bad_campaign_arguments_are_named() -> None:
    done = subprocess.run([sys.executable, "-m", "cpih_net.cli", "campaign", "--runs", "-3",
                           "--seed", "1"], capture_output=True, text=True, check=False)
    assert done.returncode == 2
    assert "--runs" in done.stderr and "must be >= 0" in done.stderr


def test_bad_scenario_for_cpih_run_names_the_field(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('[[inject.faults]]\nkind = "crash"\ntargets = [1]\nstart = 0\n')
    done = subprocess.run([sys.executable, "-m", "cpih_net.cli", "run", str(path), "--out",
                           str(tmp_path / "out")], capture_output=True, text=True, check=False)
    assert done.returncode == 2
    assert "inject.faults[0].start: must be a round >= 1" in done.stderr
