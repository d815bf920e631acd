"""Router access control for deployments: each agent may speak only on its own keys.

``python -m orchestrator.acl --agents N --out DIR`` writes

``DIR/zenoh-router-acl.json5``
    A router configuration with user/password authentication (``transport/auth/usrpwd``) and
    ``access_control`` with ``default_permission: "deny"``: agent ``i`` (user ``agent-i``)
    may publish only STATE messages ``cpih/*/state/i/*``, its REPORT ``cpih/*/report/i``,
    evidence ``cpih/*/evidence/i`` and its failure notice ``cpih/*/failed/i``, declare only
    its own liveliness tokens (``cpih/*/alive/i``, ``cpih/*/barrier/*/i``), put its signed
    control messages ``cpih/*/control/i`` and serve its report and state caches
    (``cpih/*/reports/i``, ``cpih/*/state/i/*``); the orchestrator (user
    ``orchestrator``) alone may put on and answer queries for ``cpih/*/control/orchestrator``
    (round openings, abort), and nobody may declare the old abort token
    ``cpih/*/control/abort``. Everything may be delivered to everyone (integrity, not secrecy,
    is the goal: the signatures already give it end to end, this stops a Byzantine agent from
    even injecting messages in another's name).
``DIR/credentials.txt``
    The router's user/password dictionary (``user:password`` per line, mode 0600).
``DIR/<participant>.json5``
    One client configuration per participant with its credentials (mode 0600), to pass as
    ``--zenoh-config`` (users ``agent-<i>``, ``orchestrator``, and ``observer``, which may
    only listen: for a fault harness or a monitor).

Only a trusted router enforces these rules; the Ed25519 signatures of the wire protocol are
the end-to-end guarantee.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["ALL_MESSAGES", "OBSERVER", "acl_rules", "client_config", "main",
           "write_deploy_config"]

#: The message kinds of zenoh 1.x access control.
ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")


#: The user of a process that only listens (a fault harness, a monitor).
OBSERVER = "observer"


def _user(participant: int | str) -> str:
    return "orchestrator" if participant in (-1, "orchestrator") else f"agent-{participant}"


def acl_rules(n_agents: int) -> dict[str, Any]:
    """The ``access_control`` section for agents ``0 .. n_agents - 1`` and the orchestrator."""
    listen_keys = ["cpih/*/state/**", "cpih/*/report/*", "cpih/*/evidence/*",
                   "cpih/*/failed/*", "cpih/*/reports/*", "cpih/*/barrier/*/*", "cpih/*/alive/*",
                   "cpih/*/control/*"]
    rules: list[dict[str, Any]] = [{
        "id": "deliver", "permission": "allow", "flows": ["egress"],
        "messages": list(ALL_MESSAGES), "key_exprs": ["cpih/**"],
    }, {
        "id": "listen", "permission": "allow", "flows": ["ingress"],
        "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query",
                     "query"],
        "key_exprs": listen_keys,
    }]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for i in [*range(n_agents), "orchestrator"]:
        name = _user(i)
        me = "orchestrator" if i == "orchestrator" else str(i)
        speak: list[dict[str, Any]] = [
            {"id": f"{name}-tokens", "permission": "allow", "flows": ["ingress"],
             "messages": ["liveliness_token"],
             "key_exprs": [f"cpih/*/alive/{me}", f"cpih/*/barrier/*/{me}"]},
            {"id": f"{name}-control", "permission": "allow", "flows": ["ingress"],
             "messages": ["put"], "key_exprs": [f"cpih/*/control/{me}"]},
        ]
        if i == "orchestrator":
            speak.append({"id": f"{name}-control-cache", "permission": "allow",
                          "flows": ["ingress"], "messages": ["declare_queryable", "reply"],
                          "key_exprs": ["cpih/*/control/orchestrator"]})
        if i != "orchestrator":
            speak.append({"id": f"{name}-put", "permission": "allow", "flows": ["ingress"],
                          "messages": ["put"],
                          "key_exprs": [f"cpih/*/state/{me}/*", f"cpih/*/report/{me}",
                                        f"cpih/*/evidence/{me}", f"cpih/*/failed/{me}"]})
            speak.append({"id": f"{name}-cache", "permission": "allow", "flows": ["ingress"],
                          "messages": ["declare_queryable", "reply"],
                          "key_exprs": [f"cpih/*/reports/{me}", f"cpih/*/state/{me}/*"]})
        rules.extend(speak)
        subjects.append({"id": name, "usernames": [name]})
        policies.append({"id": f"{name}-policy", "subjects": [name],
                         "rules": ["deliver", "listen", *[r["id"] for r in speak]]})
    # a fault harness or a monitor: listens, says nothing
    subjects.append({"id": OBSERVER, "usernames": [OBSERVER]})
    policies.append({"id": f"{OBSERVER}-policy", "subjects": [OBSERVER],
                     "rules": ["deliver", "listen"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(text)


def write_deploy_config(directory: str | os.PathLike[str], n_agents: int, *,
                        listen: str = "tcp/0.0.0.0:7447",
                        connect: str = "tcp/router:7447") -> dict[str, str]:
    """Write the router and client configurations; return ``participant -> password``.

    Parameters
    ----------
    directory : path-like
    n_agents : int
    listen : str
        The router's endpoint.
    connect : str
        The endpoint clients connect to.
    """
    root = Path(directory)
    root.mkdir(parents=True, exist_ok=True)
    passwords = {_user(i): secrets.token_hex(16) for i in [*range(n_agents), "orchestrator"]}
    passwords[OBSERVER] = secrets.token_hex(16)
    router_user, router_password = "router", secrets.token_hex(16)
    dictionary = root / "credentials.txt"
    _write_private(dictionary, "".join(f"{u}:{p}\n" for u, p in passwords.items()))
    router = {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"user": router_user, "password": router_password,
                                          "dictionary_file": str(dictionary.resolve())}}},
        "access_control": acl_rules(n_agents),
    }
    (root / "zenoh-router-acl.json5").write_text(
        "// generated by python -m orchestrator.acl; see its docstring\n"
        + json.dumps(router, indent=2) + "\n", encoding="utf-8")
    for user, password in passwords.items():
        client = {"mode": "client", "connect": {"endpoints": [connect]},
                  "scouting": {"multicast": {"enabled": False}},
                  "transport": {"auth": {"usrpwd": {"user": user, "password": password}}}}
        _write_private(root / f"{user}.json5", json.dumps(client, indent=2) + "\n")
    return passwords


def client_config(directory: str | os.PathLike[str], participant: int | str) -> Path:
    """The client configuration :func:`write_deploy_config` wrote for ``participant`` (an
    agent id, ``-1`` or ``"orchestrator"``, or :data:`OBSERVER`)."""
    name = OBSERVER if participant == OBSERVER else _user(participant)
    return Path(directory) / f"{name}.json5"


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: write a deployment's access-control configuration."""
    parser = argparse.ArgumentParser(prog="python -m orchestrator.acl", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agents", type=int, required=True, help="number of agents")
    parser.add_argument("--out", required=True, help="directory to write into")
    parser.add_argument("--listen", default="tcp/0.0.0.0:7447", help="router endpoint")
    parser.add_argument("--connect", default="tcp/router:7447",
                        help="endpoint the clients connect to")
    args = parser.parse_args(argv)
    if args.agents < 1:
        parser.error("--agents: must be at least 1")
    write_deploy_config(args.out, args.agents, listen=args.listen, connect=args.connect)
    print(f"wrote {args.out}/zenoh-router-acl.json5, credentials.txt and one client config "
          f"per participant")
    return 0


if __name__ == "__main__":
    sys.exit(main())
