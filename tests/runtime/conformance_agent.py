"""An agent written from docs/protocol.md (version 2) alone: zenoh and msgpack, no cpih_net import.

It plays agent ID of an unsigned run on a complete graph, with the update
``x <- x + alpha * (mean(own and heard values) - x)`` (the scenario rule "mean", imprecision 0),
and sends its true state to everyone.

Usage: python conformance_agent.py ENDPOINT RUN_ID ID N ROUNDS ALPHA X0 [X0 ...]
"""

import sys
import threading
import time

import msgpack
import zenoh


def main() -> int:
    endpoint, run, me, n, rounds, alpha = sys.argv[1:7]
    me, n, rounds, alpha = int(me), int(n), int(rounds), float(alpha)
    state = [float(v) for v in sys.argv[7:]]
    others = [j for j in range(n) if j != me]

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    lock = threading.Condition()
    inbox = {}      # (round, sender) -> value
    tokens = set()  # (round, participant name)
    abort = []

    def on_state(sample):
        try:
            outer = msgpack.unpackb(sample.payload.to_bytes())
            version, kind, run_id, rnd, sender, receiver, body = msgpack.unpackb(outer[0])
            key_sender = int(str(sample.key_expr).split("/")[3])
        except (ValueError, TypeError, IndexError):
            return  # malformed: dropped
        ok = (version == 2 and kind == 1 and run_id == run and receiver == me
              and sender == key_sender and sender in others and len(body) == len(state))
        if ok:
            with lock:
                inbox.setdefault((rnd, sender), [float(x) for x in body])
                lock.notify_all()

    def on_barrier(sample):
        if sample.kind == zenoh.SampleKind.PUT:
            parts = str(sample.key_expr).split("/")
            with lock:
                tokens.add((int(parts[3]), parts[4]))
                lock.notify_all()

    def on_abort(sample):
        with lock:
            abort.append(True)
            lock.notify_all()

    live = session.liveliness()
    # section 3: subscriptions first, then the alive token
    subs = [
        session.declare_subscriber(f"cpih/{run}/state/*/{me}", on_state),
        live.declare_subscriber(f"cpih/{run}/barrier/*/orchestrator", on_barrier, history=True),
        live.declare_subscriber(f"cpih/{run}/control/abort", on_abort, history=True),
    ]
    held = {"alive": live.declare_token(f"cpih/{run}/alive/{me}")}
    pubs = {k: session.declare_publisher(f"cpih/{run}/state/{me}/{k}",
                                         congestion_control=zenoh.CongestionControl.BLOCK)
            for k in others}
    report_pub = session.declare_publisher(f"cpih/{run}/report/{me}",
                                           congestion_control=zenoh.CongestionControl.BLOCK)

    def seal(inner):
        return msgpack.packb([msgpack.packb(inner, use_bin_type=True), b""], use_bin_type=True)

    def barrier(rnd, timeout):
        # section 5: our own token in round 1 (dropped in round 3) and after the last round;
        # then wait for the orchestrator's token of rnd
        if rnd in (1, rounds + 1):
            held[rnd] = live.declare_token(f"cpih/{run}/barrier/{rnd}/{me}")
        if rnd - 2 in held:
            held.pop(rnd - 2).undeclare()
        deadline = time.monotonic() + timeout
        with lock:
            while not abort and (rnd, "orchestrator") not in tokens:
                if not lock.wait(max(0.0, deadline - time.monotonic())):
                    break
            return not abort

    try:
        for r in range(1, rounds + 1):
            if not barrier(r, 60 if r == 1 else 10):
                return 1
            for k, pub in pubs.items():
                pub.put(seal([2, 1, run, r, me, k, state]))
            deadline = time.monotonic() + 10
            with lock:
                while not all((r, j) in inbox for j in others):
                    if not lock.wait(max(0.0, deadline - time.monotonic())):
                        break
                heard = sorted(j for j in others if (r, j) in inbox)
                values = [state] + [inbox[(r, j)] for j in heard]
            mean = [sum(v[c] for v in values) / len(values) for c in range(len(state))]
            state = [x + alpha * (m - x) for x, m in zip(state, mean, strict=True)]
            body = {"state": state, "heard": heard, "rejected": {}, "empty": False}
            report_pub.put(seal([2, 2, run, r, me, -1, body]))
        barrier(rounds + 1, 30)
        return 0
    finally:
        for s in subs:
            s.undeclare()
        for t in held.values():
            t.undeclare()
        session.close()


if __name__ == "__main__":
    sys.exit(main())
