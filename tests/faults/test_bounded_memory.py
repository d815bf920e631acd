"""What a long run keeps is bounded: the agents' report caches hold only the rounds still asked for.

The 10,000-round soak (``bench/soak.py``, docs/reliability.md) measures the processes; these
tests pin the bounds that make them flat.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cpih_net.net.recovery import ReportCache
from cpih_net.wire.messages import ORCHESTRATOR, ReportMessage, decode
from cpih_net.wire.signing import Signer, seal

RUN = "bounded"


class _Session:
    def declare_queryable(self, key: str, handler: Any) -> Any:
        self.key, self.handler = key, handler
        return self

    def undeclare(self) -> None:
        pass


class _Publisher:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def put(self, data: bytes) -> None:
        self.sent.append(data)

    def undeclare(self) -> None:
        pass


class _Query:
    def __init__(self) -> None:
        self.replies: list[bytes] = []

    def reply(self, key: str, data: bytes) -> None:
        self.replies.append(data)


def _report(signer: Signer, r: int) -> bytes:
    return seal(ReportMessage(RUN, r, 0, ORCHESTRATOR, state=(float(r), 0.0)), signer)


def _rounds(payloads: list[bytes]) -> list[int]:
    return [decode(p).message.round for p in payloads]


def test_the_report_cache_keeps_only_the_rounds_still_asked_for(tmp_path: Path) -> None:
    signer = Signer.generate(0)
    pub = _Publisher()
    cache = ReportCache(_Session(), pub, RUN, 0, persist=tmp_path / "reports")  # type: ignore[arg-type]
    for r in range(1, 1001):
        cache.forget_before(r - 2)  # what the agent does in round r (opened = r) before it
        cache.put(_report(signer, r))  # reports round r
    assert len(pub.sent) == 1000  # everything was published
    assert len(cache) == 3
    query = _Query()
    cache._answer(query)  # type: ignore[arg-type]
    assert _rounds(query.replies) == [998, 999, 1000]
    # rounds reported while nobody opened any (orchestrator away) are all kept, up to the limit
    for r in range(1001, 1101):
        cache.put(_report(signer, r))
    cache.forget_before(1000)
    assert len(cache) == 101
    cache.undeclare()
    # a restarted agent serves its predecessor's reports from the file, bounded by the limit
    again = ReportCache(_Session(), _Publisher(), RUN, 0, limit=50,  # type: ignore[arg-type]
                        persist=tmp_path / "reports")
    assert len(again) == 50
    again.forget_before(1090)
    query = _Query()
    again._answer(query)  # type: ignore[arg-type]
    assert _rounds(query.replies) == list(range(1090, 1101))
    again.undeclare()


def test_a_report_put_with_its_round_is_kept_as_one_put_without(tmp_path: Path) -> None:
    """``put_report(data, r)`` (the agent tells the round: no decoding) keeps, serves, persists
    and forgets exactly as ``put(data)``, which decodes the round itself."""
    signer = Signer.generate(0)
    told = ReportCache(_Session(), _Publisher(), RUN, 0, persist=tmp_path / "told")  # type: ignore[arg-type]
    found = ReportCache(_Session(), _Publisher(), RUN, 0, persist=tmp_path / "found")  # type: ignore[arg-type]
    for r in [1, 2, 3, 3, 5, 4, 9]:
        told.put_report(_report(signer, r), r)
        found.put(_report(signer, r))
    for cache in (told, found):
        cache.forget_before(4)
    replies = []
    for cache in (told, found):
        query = _Query()
        cache._answer(query)  # type: ignore[arg-type]
        replies.append(_rounds(query.replies))
        cache.undeclare()
    assert replies[0] == replies[1] == [5, 4, 9]
    assert (tmp_path / "told").read_bytes() == (tmp_path / "found").read_bytes()
