"""Inventories: every bad one is refused with an error that names the field."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cpih_net.cli import main as cpih
from cpih_net.errors import InventoryError
from orchestrator.inventory import inventory_from_dict, load_inventory


def doc(**changes: Any) -> dict[str, Any]:
    base: dict[str, Any] = {"scenario": "s.toml", "hosts": [
        {"name": "a", "address": "10.0.0.1", "agents": [0, 1], "orchestrator": True},
        {"name": "b", "address": "10.0.0.2", "agents": [2, 3]},
        {"name": "c", "address": "10.0.0.3", "agents": [4, 5]}]}
    base.update(changes)
    return base


def hosts_with(index: int, **fields: Any) -> list[dict[str, Any]]:
    hosts = doc()["hosts"]
    hosts[index] = hosts[index] | fields
    return hosts


@pytest.mark.parametrize(("changes", "message"), [
    ({"hosts": hosts_with(1, agents=[1, 2])}, "hosts[1].agents: agent 1 is already placed on host 'a'"),
    ({"hosts": hosts_with(2, agents=[4, 4])}, "hosts[2].agents: agent 4 is listed twice"),
    ({"hosts": hosts_with(1, name="a")}, "hosts[1].name: host 'a' is listed twice"),
    ({"hosts": hosts_with(1, address="10.0.0.1")}, "hosts[1].address"),
    ({"hosts": hosts_with(1, orchestrator=True)}, "exactly one host must have orchestrator"),
    ({"hosts": hosts_with(0, orchestrator=False)}, "exactly one host must have orchestrator"),
    ({"hosts": hosts_with(1, agents=[], orchestrator=False)}, "hosts[1]: host 'b' runs no agent"),
    ({"hosts": hosts_with(1, agents="2,3")}, "hosts[1].agents: must be a list"),
    ({"hosts": hosts_with(1, agents=[-1])}, "hosts[1].agents: agent ids are 0 or more"),
    ({"hosts": hosts_with(1, name="b c")}, "hosts[1].name"),
    ({"hosts": hosts_with(1, address="")}, "hosts[1].address"),
    ({"hosts": hosts_with(1, cpu=4)}, "hosts[1]: unknown field 'cpu'"),
    ({"links": [{"from": "a", "to": "z"}]}, "links[0].to: unknown host 'z'"),
    ({"links": [{"from": "a", "to": "a"}]}, "links[0]: a host cannot link to itself"),
    ({"links": [{"from": "a", "to": "b"}, {"from": "b", "to": "a"}]},
     "links[1]: hosts 'b' and 'a' are already linked"),
    ({"links": [{"from": "a", "to": "b"}]}, "links: hosts c cannot reach host 'a'"),
    ({"client_port": 0}, "client_port: must be a port number"),
    ({"link_port": 7447}, "link_port: must differ from client_port"),
    ({"lease_ms": 10}, "lease_ms"),
    ({"round_timeout": float("nan")}, "round_timeout"),
    ({"overrides": ["rounds"]}, "overrides"),
    ({"hosts": []}, "hosts: must be a non-empty list"),
    ({"scenario": 3}, "scenario: must be the path"),
    ({"runid": "x"}, "inventory: unknown field 'runid'"),
])
def test_bad_inventories_name_the_field(changes: dict[str, Any], message: str) -> None:
    with pytest.raises(InventoryError) as info:
        inventory_from_dict(doc(**changes))
    assert message in str(info.value)


def test_agents_must_match_the_scenario() -> None:
    inventory = inventory_from_dict(doc())
    inventory.check_agents(6)
    with pytest.raises(InventoryError, match="agents 4–5 of the scenario's 6 are placed on no host"):
        inventory_from_dict(doc(hosts=doc()["hosts"][:2])).check_agents(6)
    with pytest.raises(InventoryError, match=r"agents 6–7 are placed, but the scenario has only 6"):
        inventory_from_dict(doc(hosts=hosts_with(2, agents=[4, 5, 6, 7]))).check_agents(6)


def test_default_links_join_every_pair_and_explicit_ones_may_form_a_star() -> None:
    full = inventory_from_dict(doc())
    assert {(link.source, link.target) for link in full.links} == {("b", "a"), ("c", "a"), ("c", "b")}
    star = inventory_from_dict(doc(links=[{"from": "b", "to": "a"}, {"from": "c", "to": "a"}]))
    assert len(star.links) == 2


def test_cpih_deploy_reports_a_bad_inventory_in_one_line(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text('name = "x"\nagents = 4\ndim = 2\nrounds = 2\n')
    inventory = tmp_path / "inv.toml"
    inventory.write_text(f'scenario = "{scenario.name}"\n[[hosts]]\nname = "a"\n'
                         f'address = "10.0.0.1"\nagents = [0, 1, 2]\norchestrator = true\n')
    assert cpih(["deploy", str(inventory), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "cpih deploy: error: hosts: agents 3 of the scenario's 4 are placed on no host"
    assert not (tmp_path / "b").exists()
    inventory.write_text("scenario = [")
    assert cpih(["deploy", str(inventory), "--out", str(tmp_path / "b")]) == 2
    assert "is not valid TOML" in capsys.readouterr().err
    assert cpih(["deploy", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "b")]) == 2
    assert "cannot read inventory" in capsys.readouterr().err


values = st.recursive(
    st.none() | st.booleans() | st.integers(-3, 70000) | st.floats(allow_nan=True)
    | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12)
fields = st.sampled_from(["scenario", "run_id", "hosts", "links", "client_port", "link_port",
                          "lease_ms", "round_timeout", "overrides", "name", "address", "agents",
                          "orchestrator", "from", "to"])


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(fields, values, max_size=6),
       st.lists(st.dictionaries(fields, values, max_size=5), max_size=3))
def test_any_document_gives_an_inventory_or_an_inventory_error(top: dict[str, Any],
                                                               hosts: list[dict[str, Any]]) -> None:
    if hosts:
        top = top | {"hosts": hosts}
    try:
        inventory_from_dict(top)
    except InventoryError as exc:
        assert ":" in str(exc)  # names a field


def test_load_inventory_resolves_the_scenario_next_to_the_file(tmp_path: Path) -> None:
    (tmp_path / "inv.toml").write_text('scenario = "s.toml"\n[[hosts]]\nname = "a"\n'
                                       'address = "10.0.0.1"\nagents = [0]\norchestrator = true\n')
    assert load_inventory(tmp_path / "inv.toml").scenario == tmp_path / "s.toml"
