"""bridge.daemon.writer: files written off the control path; a full queue drops and counts, close
drains; the daemon loses nothing it recorded on SIGTERM."""

from __future__ import annotations

import csv
import json
import signal
import threading
import time

import pytest
from hostile_peer import is_zero_setpoint
from hostile_run import bridge_against, wait_steps

from bridge.daemon.writer import BackgroundWriter
from sim.wire.tlog import TlogWriter, read_tlog


class _SlowCsv:
    """A CSV stand-in whose writes wait for a gate (a disk that stalls)."""

    def __init__(self):
        self.rows, self.gate, self.closed = [], threading.Event(), False

    def write(self, row):
        self.gate.wait(10)
        self.rows.append(row)

    def close(self):
        self.closed = True


def test_a_stalled_disk_drops_and_counts_instead_of_blocking(tmp_path):
    sink = _SlowCsv()
    w = BackgroundWriter(states=sink, row=lambda rec: {"k": rec}, maxsize=10)
    for k in range(100):
        w.step(k)  # returns at once although nothing is written
    assert w.dropped >= 100 - 11
    sink.gate.set()
    w.close()
    assert sink.closed and len(sink.rows) == 100 - w.dropped
    assert [r["k"] for r in sink.rows] == sorted(r["k"] for r in sink.rows)


def test_close_writes_everything_queued(tmp_path):
    tlog = TlogWriter(tmp_path / "a.tlog")
    w = BackgroundWriter(tlog=tlog)
    from sim.wire.mav import mavlink
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    for k in range(500):
        w.packet(mavlink.MAVLink_heartbeat_message(18, 8, 0, k % 256, 4, 3).pack(mav))
    w.close()
    assert w.dropped == 0
    assert len([m for m in read_tlog(tmp_path / "a.tlog")]) == 500


def test_close_does_not_yield_to_a_control_thread_that_has_stopped(tmp_path):
    """The control loop's last mark before it ends may be ``busy`` (it handled input, then
    the stop came): close must drain without waiting ``yield_s`` per item (here 30 s for
    each of 20 rows: ten minutes; a lockstep run's queue made a bridge miss the 15 s
    SIGTERM deadline)."""
    rows = []

    class _Csv:
        def write(self, row):
            rows.append(row)

        def close(self):
            pass

    w = BackgroundWriter(states=_Csv(), row=lambda rec: {"k": rec}, yield_s=30.0,
                         period_s=3600.0)
    w.busy()
    for k in range(20):
        w.step(k)
    closer = threading.Thread(target=w.close, daemon=True)
    closer.start()
    closer.join(timeout=20.0)   # bounded: a hang fails, it does not block the suite
    assert not closer.is_alive(), "close waited on a control thread that has stopped"
    assert [r["k"] for r in rows] == list(range(20))


def test_each_pass_hands_the_rows_and_packets_to_the_os_before_any_close(tmp_path):
    """What a SIGKILL leaves: the files as the OS has them while the writer still runs."""
    from sim.output import CsvStream
    from sim.wire.mav import mavlink

    states = CsvStream(tmp_path / "s.csv", ["k"])  # its own flush period: 1 s
    tlog = TlogWriter(tmp_path / "a.tlog")
    w = BackgroundWriter(tlog=tlog, states=states, row=lambda rec: {"k": rec}, period_s=0.01)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    try:
        for k in range(50):
            w.step(k)
            w.packet(mavlink.MAVLink_heartbeat_message(18, 8, 0, k, 4, 3).pack(mav))
        assert w.wait_passes()
        with open(tmp_path / "s.csv", newline="") as fh:
            assert [int(r["k"]) for r in csv.DictReader(fh)] == list(range(50))
        assert len(list(read_tlog(tmp_path / "a.tlog"))) == 50
    finally:
        w.close()


@pytest.mark.slow
def test_sigterm_loses_nothing_the_bridge_recorded(tmp_path):
    csv_path, ckpt = tmp_path / "s.csv", tmp_path / "c.json"
    with bridge_against(tmp_path, "--out", csv_path, "--checkpoint", ckpt,
                        name="term") as (peer, proc):
        assert wait_steps(peer, 30, time.monotonic(), 30.0)
        proc.signal(signal.SIGTERM)
        assert proc.p.wait(30) == 0
        zeros = peer.wait_for(is_zero_setpoint, 5.0, since=0.0)
    assert zeros is not None
    stopped = [line for line in proc.stderr.splitlines() if "stopped:" in line][-1]
    steps = int(stopped.split(" steps, ")[0].rsplit(" ", 1)[1])
    with open(csv_path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == steps  # every step's row, to the last
    sps = [m for m in read_tlog(tmp_path / "term.tlog") if m.get_type() == "MANUAL_CONTROL"]
    assert [(m.x, m.y, m.r) for m in sps[-3:]] == [(0, 0, 0)] * 3  # the final zero setpoints
    assert json.loads(ckpt.read_text())["vehicle_time_us"] // 1000 == int(rows[-1]["t_ms"])
