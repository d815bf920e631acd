"""Thread-CPU timers for the processes of a ``bench/runtime.py`` run (``bench/thread_profile.py``).

Imported by every Python process started with this directory first on ``PYTHONPATH``; it does
nothing unless ``CPIH_PROF`` names an output directory. It then wraps the runtime's functions
with ``time.thread_time`` timers (inclusive, outermost call only, split by thread: ``@z`` marks
a Zenoh callback thread) and, between rounds ``CPIH_PROF_LO`` and ``CPIH_PROF_HI`` (default 20
and 80), writes each agent's and the orchestrator's CPU milliseconds and calls per round to
``<CPIH_PROF>/<pid>.json``. Thread CPU time, not samples: on a loaded machine a sampling
profiler counts a thread waiting for a core as busy. The timers add 15-30 % to what they time.
"""

from __future__ import annotations

import os

if os.environ.get("CPIH_PROF"):
    import collections
    import functools
    import json
    import sys
    import threading
    import time
    from typing import Any

    _OUT = os.environ["CPIH_PROF"]
    _LO = int(os.environ.get("CPIH_PROF_LO", "20"))
    _HI = int(os.environ.get("CPIH_PROF_HI", "80"))
    _clock = time.thread_time
    _spent: collections.defaultdict[str, float] = collections.defaultdict(float)
    _calls: collections.Counter[str] = collections.Counter()
    _state: dict[str, Any] = {"snap": None, "done": False}

    def _wrap(owner: Any, name: str, label: str | None = None) -> None:
        inner = getattr(owner, name, None)
        if inner is None:
            return
        tag = label or f"{getattr(owner, '__name__', owner)}.{name}"
        depth = threading.local()

        @functools.wraps(inner)
        def timed(*args: Any, **kwargs: Any) -> Any:
            if getattr(depth, "on", False):
                return inner(*args, **kwargs)
            depth.on = True
            start = _clock()
            try:
                return inner(*args, **kwargs)
            finally:
                depth.on = False
                key = tag if threading.current_thread() is threading.main_thread() \
                    else tag + "@z"
                _spent[key] += _clock() - start
                _calls[key] += 1

        setattr(owner, name, timed)

    def _mark(round_: int) -> None:
        if _state["done"]:
            return
        if round_ == _LO and _state["snap"] is None:
            _state["snap"] = (dict(_spent), dict(_calls), _clock(), time.process_time())
        elif round_ == _HI and _state["snap"] is not None:
            spent0, calls0, main0, proc0 = _state["snap"]
            n = _HI - _LO
            out = {k: [1e3 * (v - spent0.get(k, 0.0)) / n, (_calls[k] - calls0.get(k, 0)) / n]
                   for k, v in _spent.items()}
            out["MAIN_TOTAL"] = [1e3 * (_clock() - main0) / n, 0]
            out["PROCESS_TOTAL"] = [1e3 * (time.process_time() - proc0) / n, 0]
            with open(os.path.join(_OUT, f"{os.getpid()}.json"), "w", encoding="utf-8") as fh:
                json.dump({"argv": sys.argv, "per_round": out}, fh)
            _state["done"] = True

    def _install() -> None:
        import asyncio.base_events

        import agents.behaviour
        import agents.runtime
        import cpih_net.net.bridge
        import cpih_net.net.control
        import cpih_net.wire.accept
        import cpih_net.wire.signing

        _wrap(asyncio.base_events.BaseEventLoop, "_run_once", "loop._run_once")
        accept, signing = cpih_net.wire.accept, cpih_net.wire.signing
        _wrap(accept.Acceptor, "accept")
        _wrap(accept.ControlAcceptor, "accept")
        _wrap(signing.KeyRing, "verify")
        _wrap(signing.Signer, "sign")
        bridge, control = cpih_net.net.bridge, cpih_net.net.control
        _wrap(bridge.AsyncSubscriber, "_on_sample")
        _wrap(bridge.AsyncSubscriber, "flush")
        _wrap(getattr(bridge, "DirectSubscriber", None), "_on_sample")
        _wrap(control.ControlPlane, "_drain")
        _wrap(control.ControlPlane, "open")
        runtime = agents.runtime
        for method in ("drain", "push", "take_reply"):
            _wrap(runtime._Inbox, method)
        for function in ("_seal_round", "seal"):
            _wrap(runtime, function)
        _wrap(agents.behaviour.NormalBehaviour, "update")
        _wrap(runtime, "_report")
        timed_report = runtime._report

        def marked_report(reporter: Any, plan: Any, r: int, *args: Any, **kwargs: Any) -> Any:
            out = timed_report(reporter, plan, r, *args, **kwargs)
            _mark(r)  # an agent reported round r
            return out

        runtime._report = marked_report
        forget = accept.Acceptor.forget_before

        def forget_before(self: Any, round_: int) -> None:  # the orchestrator closed a round
            if self.receiver == -1:
                _mark(round_ - 1)
            forget(self, round_)

        accept.Acceptor.forget_before = forget_before  # type: ignore[method-assign]

    try:
        _install()
    except Exception as exc:  # a tree without one of these: say so, and run unprofiled
        print(f"thread_profile: not installed ({exc!r})", file=sys.stderr)
