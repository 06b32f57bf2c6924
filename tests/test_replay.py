"""Replay of recorded tlogs through the bridge's own decoding and control path."""

import json
import struct

import pytest
from cli_helpers import ROOT, run_cli
from mavwire import Wire, heartbeat
from tlogtools import header, packets, write

from bridge.daemon.loop import bridge_settings
from bridge.replay.player import replay
from bridge.sitl.bundled import run_sitl
from sim.wire.mav import mavlink

PAPER = str(ROOT / "configs" / "paper.toml")


@pytest.fixture(scope="module", params=["actuator_control_target", "manual_control"])
def sitl_log(request, paper_config, tmp_path_factory):
    d = tmp_path_factory.mktemp(f"replay_{request.param}")
    run_sitl(config=paper_config, config_path=PAPER, encoder=request.param, duration_s=120.0,
             tlog_path=str(d / "run.tlog"), log=lambda line: None)
    return request.param, d / "run.tlog"


@pytest.mark.slow
def test_a_sitl_log_replays_to_identical_setpoints(sitl_log, tmp_path):
    encoder, tlog = sitl_log
    p = run_cli("replay", tlog, PAPER, "--check", "--out", tmp_path / "r.csv",
                "--summary", tmp_path / "s.json", cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    cmp = s["comparison"]
    assert cmp["steps_recorded"] == 2401 and cmp["steps_compared"] == 2401
    assert cmp["steps_differing"] == 0 and cmp["max_abs_dtau"] == [0.0, 0.0, 0.0]
    assert "reproduced exactly" in p.stdout
    assert s["velocity_source"] == "water"


@pytest.mark.slow
def test_check_fails_naming_the_first_differing_sample(sitl_log, tmp_path):
    _, tlog = sitl_log
    p = run_cli("replay", tlog, PAPER, "--check", "--set",
                "controller.K2=[150.0, 200.0, 200.0]", cwd=tmp_path)
    assert p.returncode == 1
    assert "--check failed: first at t = 0.000 s" in p.stderr


@pytest.mark.slow
def test_what_if_replay_reports_how_much_the_setpoints_differ(paper_config, sitl_log):
    _, tlog = sitl_log
    from sim.config import load
    base = replay(config=paper_config, path=str(tlog), settings=bridge_settings(paper_config))
    assert base.comparison()["steps_differing"] == 0
    cfg = load(PAPER, overrides=["controller.K2=[150.0, 150.0, 150.0]"])
    what = replay(config=cfg, path=str(tlog), settings=bridge_settings(cfg))
    c = what.comparison()
    assert c["steps_compared"] == 2401
    assert c["steps_differing"] > 1200  # most: quantised to 1/1000, some round alike
    # K2 scales the velocity-error feedback: a 25 % smaller K2 changes the surge force by
    # up to 0.25·K2·|z2| ≈ tens of newtons early on, and by less once converged
    assert 5.0 < c["max_abs_dtau"][0] < 200.0
    assert 0.0 < c["rms_dtau"][0] < c["max_abs_dtau"][0]


def _damaged_log(tlog, out):
    """No VEL_WATER, a foreign camera component and a GCS, parameter traffic, a 10 s gap,
    junk bytes, records cut short, a truncated tail."""
    gcs = Wire(255, 190)
    cam = Wire(1, 100)
    vehicle = Wire(1, 1)
    items = []
    n_vel = 0
    for i, (ts, pkt) in enumerate(packets(tlog)):
        sysid, comp, msgid = header(pkt)
        if msgid == mavlink.MAVLINK_MSG_ID_DEBUG_VECT and comp == 1:
            n_vel += 1
            continue
        if 6000 <= i < 8000:  # a stretch of the recording missing (about 20 s)
            continue
        items.append((ts, pkt))
        if i % 100 == 0:
            items.append((ts, vehicle.bytes(mavlink.MAVLink_param_value_message(
                b"SYSID_THISMAV", 1.0, mavlink.MAV_PARAM_TYPE_REAL32, 900, i // 100))))
        if i % 50 == 0:
            items.append((ts, gcs.bytes(heartbeat())))
            items.append((ts, cam.bytes(mavlink.MAVLink_attitude_message(0, 0, 0, 9.9, 0, 0, 0))))
        if i % 997 == 0:
            items.append((ts, b"\xfd\x20\x00garbage-not-a-packet" + bytes(range(40))))
        if i % 1499 == 0:
            items.append((ts, b"\x00" * 7))  # a record cut short
    write(out, items)
    data = out.read_bytes()
    out.write_bytes(data[:-37])  # truncated mid-packet
    return n_vel


@pytest.mark.slow
def test_a_damaged_foreign_style_log_replays_to_a_summary(paper_config, sitl_log, tmp_path):
    _, tlog = sitl_log
    bad = tmp_path / "damaged.tlog"
    n_vel = _damaged_log(tlog, bad)
    assert n_vel > 2000
    p = run_cli("replay", bad, PAPER, "--out", tmp_path / "r.csv", "--summary",
                tmp_path / "s.json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    assert "using the observer velocity source" in p.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["velocity_source"] == "observer"
    sk = s["skipped"]
    assert sk["other_component"] >= 2 * (n_vel // 60)
    assert sk["bad_data"] >= 3
    assert sk["bridge_output"] > 2000
    assert sk["unused_type"] >= 100  # PARAM_VALUE of the vehicle, skipped and counted
    assert s["steps"] > 1500
    # the observer-source controller computes its own setpoints: they differ from the log's
    assert s["comparison"]["steps_compared"] > 1500


def test_replay_of_a_missing_file_is_a_usage_error(tmp_path):
    p = run_cli("replay", tmp_path / "nope.tlog", PAPER, cwd=tmp_path)
    assert p.returncode == 2 and "no such log file" in p.stderr


@pytest.mark.parametrize("content, says", [
    (b"", "the log is empty"),
    (struct.pack(">Q", 1) + b"\x01\x02\x03" * 1000, "not a tlog"),
])
def test_replay_of_an_empty_or_junk_file_is_a_usage_error(tmp_path, content, says):
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(content)
    p = run_cli("replay", junk, PAPER, "--summary", tmp_path / "s.json",
                "--out", tmp_path / "r.csv", cwd=tmp_path)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0] and "Traceback" not in p.stderr
    assert not (tmp_path / "r.csv").exists()  # nothing half-written left behind


def _vehicle_only(path, types):
    veh = Wire(1, 1)
    items = []
    for k in range(40):
        t = 0.05 * k
        if "HEARTBEAT" in types:
            items.append((round(1.7e15 + t * 1e6), veh.bytes(heartbeat())))
        if "ATTITUDE" in types:
            items.append((round(1.7e15 + t * 1e6), veh.bytes(
                mavlink.MAVLink_attitude_message(round(t * 1000), 0, 0, 1.0, 0, 0, 0))))
    write(path, items)


@pytest.mark.parametrize("types, says", [
    ({"HEARTBEAT"}, "no usable telemetry"),
    ({"HEARTBEAT", "ATTITUDE"}, "the log has no position to control from"),
])
def test_replay_of_a_log_without_telemetry_or_position_says_so(tmp_path, types, says):
    log = tmp_path / "v.tlog"
    _vehicle_only(log, types)
    p = run_cli("replay", log, PAPER, "--out", tmp_path / "r.csv",
                "--summary", tmp_path / "s.json", cwd=tmp_path)
    assert p.returncode == 2 and says in p.stderr and len(p.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_the_running_summary_is_summarize_of_the_rows(paper_config, tmp_path):
    """Streaming changes nothing: the summary made row by row equals sim.metrics'
    summarize of all rows, and the CSV rows are the rows."""
    from benchmarks.replay_memory import write_synthetic_log
    from sim.metrics import summarize
    log = tmp_path / "syn.tlog"
    write_synthetic_log(log, 150.0)
    seen = []
    res = replay(config=paper_config, path=str(log), settings=bridge_settings(paper_config),
                 on_row=seen.append, keep_rows=True)
    assert seen == res.rows and res.n_rows == len(seen) > 100
    ref = summarize(res.rows, paper_config.scenario.model.unknown_names, current_ned=None,
                    phi_u_true=None)
    assert res.summary() == ref
    cmp = res.comparison()
    assert cmp["steps_recorded"] == cmp["steps_compared"] == 3000
    assert cmp["steps_differing"] > 0 and cmp["first_difference"]["t_s"] == 0.0


@pytest.mark.slow
def test_reading_a_tlog_in_chunks_changes_nothing(sitl_log, monkeypatch):
    """The same records with a tiny chunk (every record straddles a refill) as with the
    default; and the damaged-log reasons are unchanged (tested above at default size)."""
    from sim.wire import tlog as tl
    _, log = sitl_log
    ref = [(m.get_type(), getattr(m, "_timestamp", None)) for m in tl.read_tlog(log)]
    monkeypatch.setattr(tl, "_CHUNK", 700)
    small = [(m.get_type(), getattr(m, "_timestamp", None)) for m in tl.read_tlog(log)]
    assert small == ref and len(ref) > 10_000


@pytest.mark.slow
def test_replay_memory_does_not_grow_with_the_log(paper_config, tmp_path, monkeypatch):
    """tracemalloc peak of a replay of a 20 s and a 10x longer synthetic log (check,
    summary and CSV sink included): within 30 % + 64 KB. Reading the whole file, or
    keeping a record per step, would make the long one about 10x larger."""
    import tracemalloc

    from benchmarks.replay_memory import write_synthetic_log
    from sim.wire import tlog as tl
    monkeypatch.setattr(tl, "_CHUNK", 1 << 15)  # both logs several chunks long
    settings = bridge_settings(paper_config)
    peaks = []
    for seconds in (20.0, 200.0):
        log = tmp_path / f"syn{seconds:g}.tlog"
        write_synthetic_log(log, seconds)
        out = open(tmp_path / "rows.csv", "w")  # noqa: SIM115
        tracemalloc.start()
        res = replay(config=paper_config, path=str(log), settings=settings,
                     keep_rows=False, on_row=lambda r, out=out: out.write(repr(r)))
        res.summary()
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        out.close()
        assert res.rows is None and res.comparison()["steps_compared"] == seconds * 20
    assert peaks[1] <= 1.3 * peaks[0] + 65536, peaks


def test_the_verdict_gives_tau_in_newtons_and_names_the_recorded_config(tmp_path):
    from bridge.replay.verdict import check_verdict, recorded_config_hint
    cmp = {"steps_recorded": 2, "steps_compared": 2, "steps_differing": 1,
           "first_difference": {"t_s": 0.0, "computed": [281, 172, 500, 76, 0],
                                "recorded": [444, 165, 500, 83, 0],
                                "tau_computed": [168.6, 103.1, 7.587],
                                "tau_recorded": [266.7, 99.24, 8.277]}}
    rc, _, err = check_verdict(cmp)
    assert rc == 1 and "computed tau (168.6, 103.1, 7.587) N, N, N m" in err[0]
    assert "recorded tau (266.7, 99.24, 8.277)" in err[0] and "[444, 165, 500, 83, 0]" in err[0]
    recorded = {"config": PAPER, "overrides": ["controller.K2=[1,1,1]"], "tlog": "run.tlog"}
    hint = recorded_config_hint(recorded, "configs/circle.toml", [])
    assert f"recorded with {PAPER} --set controller.K2=[1,1,1]" in hint
    assert "replayed with configs/circle.toml" in hint
    assert recorded_config_hint(recorded, PAPER, ["controller.K2=[1,1,1]"]) is None
    assert recorded_config_hint(None, PAPER, []) is None
