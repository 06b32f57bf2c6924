"""benchmarks.latency --trace: the bridge's busy periods, collections and writer passes, and
the attribution of each latency sample to them (benchmarks/latency_trace.py)."""

from __future__ import annotations

import pytest
from conftest import PAPER

from benchmarks.latency import causes, explain, measure


def test_a_sample_is_charged_with_what_overlaps_its_interval_only():
    # two samples: 1 ms from t = 10 s, 6 ms from t = 11 s
    trace = {
        # [start, end, cpu_s, voluntary, involuntary]
        "busy": [[9.0, 9.0005, 0.0005, 0, 0],  # before the first sample: not charged
                 [10.0002, 10.0009, 0.0006, 0, 0],
                 [11.0040, 11.0058, 0.0009, 1, 2]],
        "gc": [[11.0045, 11.0050, 2], [12.0, 12.1, 0]],  # [start, end, generation]
        "drains": [[10.5, 10.6, 7], [11.0, 11.0042, 30]],  # [start, end, items]
    }
    quick, slow = explain([1.0, 6.0], [10.0, 11.0], trace)
    assert quick["wake_ms"] == pytest.approx(0.2)
    assert quick["busy_cpu_ms"] == pytest.approx(0.6)
    assert quick["gc"] == [] and quick["writer_ms"] == 0.0 and quick["involuntary"] == 0
    assert slow["wake_ms"] == pytest.approx(4.0)  # woken 4 ms after the send
    assert slow["busy_ms"] == pytest.approx(1.8) and slow["busy_cpu_ms"] == pytest.approx(0.9)
    assert (slow["involuntary"], slow["voluntary"]) == (2, 1)
    assert slow["gc"] == [(0.5, 2)]
    assert slow["writer_ms"] == pytest.approx(4.2) and slow["writer_items"] == 30
    assert quick["causes"] == [] and slow["causes"] == ["woken late", "writer"]
    assert causes(dict(slow, wake_ms=0.1, writer_ms=0.0, involuntary=1, busy_ms=3.0,
                       busy_cpu_ms=0.5, latency_ms=6.0)) == ["preempted", "after the answer"]
    # a collection in the measuring process is charged to it, not to the bridge
    late, = explain([12.0], [20.0], {"busy": [[20.0001, 20.0008, 0.0007, 0, 0]], "gc": [],
                                     "drains": []}, peer_gc=[[20.001, 20.0115, 2]])
    assert late["peer_gc_ms"] == pytest.approx(10.5)
    assert late["causes"] == ["peer gc", "after the answer"]


@pytest.mark.slow
def test_a_traced_bridge_records_a_busy_period_for_every_answered_state(tmp_path):
    from benchmarks.inprocess import trajectory_pairs
    from sim.config import load

    sc = load(PAPER).scenario
    _, _, traj = trajectory_pairs(sc, duration_s=5.0, n_pairs=10)
    trace = tmp_path / "trace.json"
    res = measure(config_path=PAPER, states=traj.plant_states[:50], current=sc.current_ned,
                  rate_hz=sc.control_rate_hz, warmup=10, with_files=True, trace=trace)
    assert res.bridge_returncode == 0 and len(res.latencies_ms) >= 35
    import json
    why = explain(res.latencies_ms, res.sent_at, json.loads(trace.read_text()))
    # most answers were computed in a busy period overlapping their interval (the others left
    # the bridge before the peer stamped its send: the peer descheduled between its last
    # sendto and its clock read), and most of those in one that started after the state was
    # sent (else the thread was already busy, say on a tick)
    normal = [w for w in why if w["busy_ms"] > 0]
    assert len(normal) >= 0.5 * len(why)
    assert all(w["busy_cpu_ms"] > 0 for w in normal)
    woke = [w for w in normal if w["wake_ms"] is not None]
    assert len(woke) >= 0.8 * len(normal)
    assert all(0 <= w["wake_ms"] <= w["latency_ms"] for w in woke)
