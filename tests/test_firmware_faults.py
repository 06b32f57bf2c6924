"""Faults in the vehicle against real ArduSub SITL firmware (benchmarks/firmware_faults.py's
harness, short runs: the fault a few seconds after arming, at --speedup 20; skipped when
the firmware is absent). What is asserted is on the vehicle's clock or in the files: the
bridge's STATUSTEXTs and their order, how old the data under any setpoint was, no
steering while it says thrust is zeroed, every step in the state CSV."""


import pytest
from conftest import firmware_dir_or_skip

pytestmark = pytest.mark.slow


@pytest.fixture(autouse=True)
def _firmware():
    firmware_dir_or_skip("ardusub")


def _fly(name, tmp_path, at_s=5.0, after_s=12.0, fault=None):
    from benchmarks.firmware_faults import FAULTS, figures, fly
    run = fly(fault or FAULTS[name], at_s=at_s, after_s=after_s, speedup=20.0,
              work=tmp_path, log=lambda line: None, timeout_s=240.0)
    return run, figures(run)


def _common(r):
    assert r["rows_complete"] and r["steps"] > 150, r
    assert r["max_setpoint_data_age_s"] <= r["telemetry_timeout_s"] + 0.1, r
    assert r["steered_while_zeroed"] == 0, r


def test_gnss_lost_dead_reckoning_then_hold_then_back(tmp_path):
    from dataclasses import replace

    from benchmarks.firmware_faults import FAULTS
    fault = replace(FAULTS["gnss_loss_20s"], duration_s=14.0)  # past the EKF's 7.5 s
    run, r = _fly("gnss_loss_20s", tmp_path, fault=fault)
    _common(r)
    texts = r["bridge_statustexts"]
    want = ["vesselguide: GNSS lost, dead reckoning",
            "vesselguide: no position, holding against current",
            "vesselguide: GNSS back, control resumed"]
    assert [t for t in texts if t in want] == want, texts
    assert r["statustext"] == want[0]
    assert r["statustext_latency_vehicle_s"] <= 1.0, r
    names = [e[0] for e in r["events"]]
    assert "gps_lost" in names and "gps_back" in names


def test_link_cut_stale_failsafe_then_resumes(tmp_path):
    run, r = _fly("link_cut_10s", tmp_path)
    _common(r)
    texts = r["bridge_statustexts"]
    assert "vesselguide: telemetry stale, thrust zeroed" in texts, texts
    assert texts.index("vesselguide: telemetry stale, thrust zeroed") < texts.index(
        "vesselguide: telemetry back, control resumed")
    assert r["relay"]["dropped"] > 100   # the bridge's socket really saw nothing
    blog = run.files.bridge_log.read_text()
    assert "no fresh telemetry" in blog
    # ArduSub's GCS failsafe disarms it during a 10 s cut (FS_GCS_ENABLE, read back): the
    # bridge waits for the operator, never arms it itself; the harness's operator re-arms
    names = [e[0] for e in r["events"]]
    if r["firmware_params"].get("FS_GCS_ENABLE"):
        assert names.index("disarmed") < names.index("operator arms") < names.index("armed")
        # (the operator re-arms as soon as the link is back, so the bridge may never
        # see the disarmed heartbeat; it must not arm the vehicle itself either way)
        assert "--arm: arming" not in blog
    after = [e for e in r["events"] if e[0] == "armed"]
    assert after and after[-1][1] < r["at_s"] + 10.0 + 12.0 - 5.0   # commanding again


def test_reboot_is_recognised_and_not_rearmed(tmp_path):
    run, r = _fly("reboot", tmp_path, at_s=5.0, after_s=10.0)   # + RESTART_WAIT_S
    assert r["rows_complete"] and r["steered_while_zeroed"] == 0, r
    texts = r["bridge_statustexts"]
    assert "vesselguide: disarmed, commands stopped" in texts, texts
    assert "vesselguide: vehicle rebooted, not arming it" in texts, texts
    assert texts.index("vesselguide: vehicle rebooted, not arming it") < texts.index(
        "vesselguide: control handed back, commanding")
    # SYSTEM_TIME asked at the new boot's first heartbeat: within 1 s of it (was 7 s)
    assert r["statustext"] == "vesselguide: vehicle rebooted, not arming it", r
    assert r["statustext_latency_vehicle_s"] <= 1.0, r
    blog = run.files.bridge_log.read_text()
    assert "--arm: arming" not in blog and "1 reboots" in blog
    names = [e[0] for e in r["events"]]
    # re-armed by the harness's operator only, after the reboot
    assert names.index("rebooted") < names.index("operator arms") < len(names)


def test_operator_takeover_stops_commands_then_hand_back(tmp_path):
    from dataclasses import replace

    from benchmarks.firmware_faults import FAULTS
    run, r = _fly("operator_takeover", tmp_path,
                  fault=replace(FAULTS["operator_takeover"], duration_s=8.0))
    _common(r)
    texts = r["bridge_statustexts"]
    assert texts[:2] == ["vesselguide: mode changed, commands stopped",
                         "vesselguide: control handed back, commanding"], texts
    assert r["statustext_latency_vehicle_s"] <= 1.0, r


def test_gnss_glitch_is_held_against_not_steered_on(tmp_path):
    """A 20 m GNSS jump: the bridge distrusts the position from the first jumped fix
    (before the EKF's GPS_GLITCHING, ~1.2 s later), holds against the current while the
    EKF flags it, and resumes when the flag clears."""
    run, r = _fly("glitch_20m", tmp_path, after_s=15.0)
    _common(r)
    texts = r["bridge_statustexts"]
    want = ["vesselguide: no position, holding against current",
            "vesselguide: GNSS back, control resumed"]
    assert [t for t in texts if t in want] == want, texts
    assert "vesselguide: GNSS lost, dead reckoning" not in texts   # not steered on
    assert r["statustext"] == want[0] and r["statustext_latency_vehicle_s"] <= 1.0, r
    blog = run.files.bridge_log.read_text()
    assert "the GNSS jumped 20." in blog
    names = [e[0] for e in r["events"]]
    assert any(n.startswith("gps_jump +20") for n in names), names
