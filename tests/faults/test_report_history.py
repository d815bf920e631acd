"""The history files survive crashes (the reports built from them: ``test_report_view.py``)."""

from __future__ import annotations

from pathlib import Path

from orchestrator.history import JsonlWriter, read_history


def test_history_is_append_only_and_survives_a_torn_last_line(tmp_path: Path) -> None:
    with JsonlWriter(tmp_path / "history.jsonl") as w:
        w.append({"type": "run", "run_id": "r"})
        w.append({"type": "round", "round": 1, "states": [[0.0]]})
    with (tmp_path / "history.jsonl").open("ab") as fh:
        fh.write(b'{"type": "round", "round": 2, "sta')  # the crash cut this record
    with JsonlWriter(tmp_path / "history.jsonl") as w:  # the restarted writer appends
        w.append({"type": "resume", "at_round": 1})
        w.append({"type": "round", "round": 2, "states": [[1.0]]})
    h = read_history(tmp_path)
    assert h.header == {"type": "run", "run_id": "r"}
    assert sorted(h.rounds) == [1, 2] and h.rounds[2]["states"] == [[1.0]]
    assert h.resumes == [1] and h.bad_lines == [3] and h.contiguous()
