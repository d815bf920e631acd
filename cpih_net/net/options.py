"""Command-line options shared by every process of a distributed run.

``cpih agent`` and ``cpih orchestrate`` declare the run options through :func:`add_run_options`,
so the two always agree on names, defaults and meaning.
"""

from __future__ import annotations

import argparse

from cpih_net.net.config import SessionSettings

__all__ = ["add_run_options", "scenario_overrides", "session_settings"]


def add_run_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``cpih agent`` and ``cpih orchestrate`` (must agree within a run)."""
    parser.add_argument("scenario", metavar="SCENARIO.toml", help="the scenario file")
    parser.add_argument("--run-id", required=True, help="the run's id (same in every process)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--connect", action="append", metavar="ENDPOINT", default=None,
                       help="router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    parser.add_argument("--zenoh-config", metavar="FILE",
                        help="a standard Zenoh json5 config (also read from $ZENOH_CONFIG)")
    keys = parser.add_mutually_exclusive_group()
    keys.add_argument("--keys", metavar="DIR",
                      help="key directory: public.json and this participant's private key")
    keys.add_argument("--unsigned", action="store_true",
                      help="send and accept unsigned messages (signing policy 'none')")
    parser.add_argument("--rounds", type=int, metavar="N", help="override the scenario's rounds")
    parser.add_argument("--seed", type=int, metavar="S", help="override the scenario's seed")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="override a scenario field (repeatable)")
    parser.add_argument("--round-timeout", type=float, default=10.0, metavar="SECONDS",
                        help="deadline for a round's messages (default 10)")
    parser.add_argument("--join-timeout", type=float, default=60.0, metavar="SECONDS",
                        help="how long to wait for every process to join (default 60)")
    parser.add_argument("--lease-ms", type=int, default=None, metavar="MS",
                        help="Zenoh transport lease: how fast a frozen process is noticed")
    parser.add_argument("--log-level", default="WARNING",
                        choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def scenario_overrides(args: argparse.Namespace) -> list[str]:
    """``--rounds``, ``--seed`` and ``--set`` as scenario overrides, in that order."""
    out = list(args.set)
    if args.rounds is not None:
        out.append(f"rounds={args.rounds}")
    if args.seed is not None:
        out.append(f"seed={args.seed}")
    return out


def session_settings(args: argparse.Namespace) -> SessionSettings:
    """The Zenoh session settings the run options describe (client mode)."""
    return SessionSettings(connect=tuple(args.connect or ()), config_file=args.zenoh_config,
                           connect_timeout_ms=int(args.join_timeout * 1000),
                           lease_ms=args.lease_ms)
