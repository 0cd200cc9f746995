"""noise_source events: on a change of V's source, at most one a second, with the changes in
between counted (service.noise_events)."""

from __future__ import annotations

import itertools

from repc_companion.service.noise_events import NoiseSourceEvents


def _run(seq, dt_s=0.01):
    """Feed (source) per cycle; the (cycle index, event) pairs returned."""
    ev = NoiseSourceEvents(197, 0.2)
    out = []
    for k, src in enumerate(seq):
        e = ev.update(src, "ODOMETRY", k * dt_s)
        if e is not None:
            out.append((k, e))
    return out


def test_no_event_while_the_autopilot_is_the_source_from_the_start():
    assert _run(["autopilot"] * 500) == []


def test_the_first_source_report_and_its_loss_are_events():
    got = _run(["autopilot"] * 10 + ["vo"] * 200 + ["autopilot"] * 10)
    assert [k for k, _ in got] == [10, 210]
    first, lost = got[0][1], got[1][1]
    assert first.severity == "info" and first.data == {"source": "vo", "message": "ODOMETRY",
                                                       "changes": 1}
    assert "ODOMETRY (component 197)" in first.message
    assert lost.severity == "warning" and lost.data["source"] == "autopilot"
    assert "0.2 s" in lost.message and "changes since" not in lost.message


def test_a_stuttering_source_gives_at_most_one_event_a_second_and_counts_the_flips():
    # 5 s of a source that is lost for 3 cycles every 15 (0.15 s): ~67 flips
    seq = ["vo"] * 100 + (["vo"] * 12 + ["autopilot"] * 3) * 33 + ["vo"] * 100
    got = _run(seq)
    times = [k * 0.01 for k, _ in got]
    assert 2 <= len(got) <= 7
    assert all(b - a >= 1.0 - 1e-9 for a, b in itertools.pairwise(times))
    changes = sum(e.data["changes"] for _, e in got)
    flips = sum(a != b for a, b in itertools.pairwise(seq))
    assert changes <= flips and changes >= flips - 2   # the last ones may be still pending
    assert any("changes since the last report" in e.message for _, e in got[1:])
    # the last word is the source at the end
    ev = NoiseSourceEvents(197, 0.2)
    last = None
    for k, src in enumerate(seq + ["vo"] * 200):
        e = ev.update(src, "ODOMETRY", k * 0.01)
        last = e or last
    assert last.data["source"] == "vo"
