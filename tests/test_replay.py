"""Replay of recorded tlogs through the bridge's own decoding and control path."""

import json
import struct

import pytest
from cli_helpers import ROOT, run_cli
from mavwire import Wire, heartbeat
from tlogtools import header, packets, write

from bridge.daemon import bridge_settings
from bridge.mav import mavlink
from bridge.replay import replay
from bridge.sitl import run_sitl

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
    p = run_cli("replay", tlog, "--config", PAPER, "--check", "--out", tmp_path / "r.csv",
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
    p = run_cli("replay", tlog, "--config", PAPER, "--check", "--set",
                "controller.K2=[150.0, 200.0, 200.0]", cwd=tmp_path)
    assert p.returncode == 1
    assert "--check failed: first at t = 0.000 s" in p.stderr


@pytest.mark.slow
def test_what_if_replay_reports_how_much_the_setpoints_differ(paper_config, sitl_log):
    _, tlog = sitl_log
    from bridge.config import load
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
    p = run_cli("replay", bad, "--config", PAPER, "--out", tmp_path / "r.csv", "--summary",
                tmp_path / "s.json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    assert "using the ground velocity source" in p.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["velocity_source"] == "ground"
    sk = s["skipped"]
    assert sk["other_component"] >= 2 * (n_vel // 60)
    assert sk["bad_data"] >= 3
    assert sk["bridge_output"] > 2000
    assert sk["unused_type"] >= 100  # PARAM_VALUE of the vehicle, skipped and counted
    assert s["steps"] > 1500
    # the ground-source controller computes its own setpoints: they differ from the log's
    assert s["comparison"]["steps_compared"] > 1500


def test_replay_of_a_missing_file_is_a_usage_error(tmp_path):
    p = run_cli("replay", tmp_path / "nope.tlog", "--config", PAPER, cwd=tmp_path)
    assert p.returncode == 2 and "no such log file" in p.stderr


def test_replay_of_an_empty_or_junk_file_finishes_with_a_summary(tmp_path):
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(struct.pack(">Q", 1) + b"\x01\x02\x03" * 1000)
    p = run_cli("replay", junk, "--config", PAPER, "--summary", tmp_path / "s.json",
                "--out", tmp_path / "r.csv", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["steps"] == 0 and "no recorded bridge setpoints" in p.stdout
