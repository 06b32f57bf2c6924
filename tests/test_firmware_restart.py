"""Fault 7 against ArduSub SITL (bundled physics): the bridge SIGKILLed and restarted from its
checkpoint (benchmarks/firmware_restart.py, a short form: killed at 20 s, 15 s after, 8×).
Skipped when the firmware is absent."""


import pytest
from conftest import firmware_dir_or_skip


@pytest.mark.slow
def test_a_killed_bridge_resumes_on_fresh_data_says_so_and_loses_no_record(tmp_path):
    firmware_dir_or_skip("ardusub")
    from benchmarks.firmware_restart import run

    r = run(quick=True, speedup=8.0, kill_at_s=20.0, after_s=15.0, work_dir=str(tmp_path),
            log=lambda line: None)
    assert r["checkpoint_version"] == 3
    assert r["statustext_resumed"], "no STATUSTEXT on resume"
    assert r["statustext_relayed_by_firmware"]  # a ground station on another port sees it
    assert r["restart_wall_s"] is not None, "the new bridge sent no setpoint"
    assert not r["setpoint_before_fresh_telemetry"]
    assert r["first_setpoint_data_age_s"] <= r["telemetry_timeout_s"]
    assert r["tlog_prefix_intact"] and r["tlog_bytes_end"] > r["tlog_bytes_at_kill"]
    assert r["csv_prefix_intact"] and r["csv_rows_end"] > r["csv_rows_at_kill"] + 50
    assert r["csv_time_increasing"]
    # armed once by the run (the operator), never disarmed: FS_GCS_TIMEOUT (60 s) covers
    # the restart, and the bridge armed nothing itself
    assert [a for _, a in r["armed_changes_s"]][-1] is True
    assert sum(a for _, a in r["armed_changes_s"]) == 1
