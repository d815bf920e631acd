"""The ``cpih`` command line: parses the command name and hands over to the module that owns it.

Command modules are imported lazily, inside the command that needs them, so that ``cpih --help``
stays fast and lower layers never depend on the runtime's imports.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

__all__ = ["COMMANDS", "main"]

#: command name -> (module that implements it, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("cpih_net.demo", "compute and show the CPIH safe region of the paper's six-agent example"),
    "simulate": ("cpih_net.sim.cli_simulate", "run a scenario in-process and write its results"),
    "sweep": ("cpih_net.sim.cli_sweep", "run a grid of scenarios and seeds on all cores"),
    "run": ("orchestrator.cli_run", "run a scenario over Zenoh: router, orchestrator, one process per agent"),
    "orchestrate": ("orchestrator.cli_orchestrate", "the orchestrator process of a distributed run"),
    "agent": ("agents.cli", "one agent process of a distributed run"),
    "campaign": ("orchestrator.cli_campaign", "randomised fault-injection campaign with a report"),
    "deploy": ("orchestrator.cli_deploy", "per-host bundles (keys, router configs, TLS, commands) "
               "from an inventory"),
    "router": ("cpih_net.net.router", "a Zenoh router (a deployment bundle's zenoh/router.json5)"),
    "report": ("orchestrator.cli_report", "rebuild the report of a run, a campaign or a sweep table"),
}


def _top_parser() -> argparse.ArgumentParser:
    lines = "\n".join(f"  {name:<12} {text}" for name, (_, text) in COMMANDS.items())
    return argparse.ArgumentParser(
        prog="cpih",
        description="Resilient consensus under state imprecision (CPIH).",
        epilog=f"commands:\n{lines}\n\nRun 'cpih COMMAND --help' for a command's options.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cpih`` console script; returns the process exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    top = _top_parser()
    top.add_argument("command", choices=sorted(COMMANDS), metavar="COMMAND")
    if not args or args[0] in ("-h", "--help"):
        top.print_help()
        return 0 if args else 2
    if args[0] not in COMMANDS:
        top.print_usage(sys.stderr)
        print(f"cpih: error: unknown command {args[0]!r} (choose from {', '.join(COMMANDS)})",
              file=sys.stderr)
        return 2
    name = args[0]
    module_name, text = COMMANDS[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:  # a command whose layer has not landed yet
        if exc.name and module_name.startswith(exc.name):
            print(f"cpih: command {name!r} is not available in this build", file=sys.stderr)
            return 2
        raise
    parser = argparse.ArgumentParser(prog=f"cpih {name}", description=text)
    module.configure(parser)
    namespace = parser.parse_args(args[1:])  # exits 2 with a clear message on bad arguments
    return int(module.run(namespace))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
