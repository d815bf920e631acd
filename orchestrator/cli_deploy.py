"""``cpih deploy INVENTORY.toml --out DIR``: one bundle per host of a deployment.

The inventory (see :mod:`orchestrator.inventory`) names the scenario, the hosts, which
participants run where and how the routers link up. Each host's bundle (see
:mod:`orchestrator.deploy`) holds only that host's private keys, a router configuration with
access control and TLS, and the exact commands; ``docs/deploy.md`` walks through a run.

``--layout service`` writes one bundle per process instead (``router``, ``orchestrator``,
``agent-<i>``) for containers on one network; ``--compose FILE`` writes the docker-compose file
of a one-host inventory (one service per process, each mounting its own bundle only: see
:mod:`orchestrator.compose`) instead of bundles.

Exit codes: 0 written, 2 bad input (the message names the field).
"""

from __future__ import annotations

import argparse
import sys

from cpih_net.errors import CpihError

__all__ = ["configure", "run"]


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare ``cpih deploy``'s arguments."""
    parser.add_argument("inventory", metavar="INVENTORY.toml", help="the deployment's inventory")
    parser.add_argument("--out", metavar="DIR",
                        help="directory for the bundles (one subdirectory per host)")
    parser.add_argument("--run-id", help="the run's id (default: the inventory's run_id, "
                                         "else a fresh one)")
    parser.add_argument("--prefix", metavar="PATH",
                        help="where the bundles will live on the hosts, for the systemd units "
                             "(default /opt/cpih-net/RUN_ID)")
    parser.add_argument("--layout", choices=["host", "service"], default="host",
                        help="one bundle per host (default) or per process (containers)")
    parser.add_argument("--replace", action="store_true",
                        help="empty bundle directories that hold an earlier run's files")
    parser.add_argument("--owner", metavar="UID:GID",
                        help="give the written files to this user (containers)")
    parser.add_argument("--compose", metavar="FILE",
                        help="write the docker-compose file of a one-host inventory instead "
                             "of bundles")


def _owner(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    uid, sep, gid = text.partition(":")
    if not (uid.isdigit() and (not sep or gid.isdigit())):
        raise CpihError(f"--owner: must be UID or UID:GID in digits, got {text!r}")
    return int(uid), int(gid or uid)


def run(args: argparse.Namespace) -> int:
    """Write the bundles; see the module docstring."""
    from pathlib import Path

    from cpih_net.sim.scenario import load_scenario
    from cpih_net.wire.keys import new_run_id
    from cpih_net.wire.messages import check_run_id
    from orchestrator.deploy import write_bundles
    from orchestrator.inventory import load_inventory

    try:
        inventory = load_inventory(args.inventory)
        try:
            scenario = load_scenario(inventory.scenario, inventory.overrides)
        except CpihError as exc:
            raise CpihError(f"scenario ({inventory.scenario}): {exc}") from exc
        run_id = check_run_id(args.run_id or inventory.run_id or new_run_id(scenario.name))
        if args.compose:
            from orchestrator.compose import write_compose

            write_compose(inventory, args.inventory, Path(args.compose),
                          n_agents=scenario.agents)
            print(f"wrote {args.compose}")
            return 0
        if not args.out:
            raise CpihError("--out DIR is required (or --compose FILE)")
        bundles = write_bundles(inventory, args.out, run_id=run_id, n_agents=scenario.agents,
                                prefix=args.prefix, layout=args.layout,
                                owner=_owner(args.owner), replace=args.replace)
    except (CpihError, ValueError) as exc:
        print(f"cpih deploy: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"cpih deploy: error: {exc}", file=sys.stderr)
        return 2
    for bundle in bundles:
        names = ", ".join(p.name for p in bundle.processes)
        print(f"{bundle.directory}: {names}")
    print(f"run {run_id}: copy each directory to its host only; start the routers first "
          f"(see {Path(args.out) / bundles[0].host / 'README.md'})")
    return 0
