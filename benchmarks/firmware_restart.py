"""Fault 7 against real firmware: the bridge SIGKILLed mid-run and restarted from its checkpoint.

ArduSub SITL with the bundled vessel as its JSON physics (``configs/ardusub-bundled.toml``,
as ``vesselguide sitl --autopilot ardusub --physics bundled``) flies the paper's scenario
with the bridge (``--checkpoint``, written every second). At ``kill_at_s`` of armed vehicle
time (converged) the bridge gets SIGKILL and is started again at once with the same
command line, as a supervisor (systemd ``Restart=always``) would. Measured:

* the restart: wall time from the kill to the new bridge's first setpoint, and the
  vehicle time that passed meanwhile;
* the data age of the new bridge's first setpoint: from the arrival of the oldest
  message of the state it was computed from to the setpoint's sending (both stamps from
  its tlog), against ``telemetry_timeout_s``; and whether any setpoint came before fresh
  telemetry (none may);
* its STATUSTEXT on resume (in its tlog, and as relayed by the firmware to the other port);
* the time after the kill until the path error (truth, the simulator's SIM_STATE) is back
  within 2× the undisturbed RMS (the 60 s before the kill) and stays there for 10 s,
  target ≤ 60 s;
* the files: the tlog and state CSV as they were right after the kill are a prefix of the
  final ones (nothing lost), and the second bridge's rows continue on the vehicle clock.

The firmware exits when its SERIAL0 client disconnects, so the truth recorder holds SERIAL0
and the bridge flies on SERIAL2 (the ports are equal for MAVLink; the firmware takes RC
overrides from system 255 on any of them).

``python -m benchmarks.firmware_restart [--quick] [--speedup F] [--json OUT]``; needs the
firmware ($VESSELGUIDE_ARDUPILOT_DIR, default ../shared/ardupilot-sitl).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "ardusub-bundled.toml"
#: the scenario each firmware flies (ArduRover: the omni boat, as benchmarks.firmware_faults)
CONFIGS = {"ardusub": CONFIG, "ardurover": ROOT / "configs" / "rover-omni-bundled.toml"}
RESUMED_TEXT = "vesselguide: resumed"
#: the firmware's failsafe parameters, read back during the run
FAILSAFE_PARAMS = ("FS_GCS_ENABLE", "FS_GCS_TIMEOUT")
PARAMS: dict[str, float] = {}
ARMED: list[tuple[int, bool]] = []  # (vehicle time [ms], armed) at each change


def _bridge(cmd, err_path: Path):
    from bridge.sitl.children import child_env
    err = open(err_path, "w")  # noqa: SIM115  (closed by the caller's finally)
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, env=child_env(),
                            stdin=subprocess.DEVNULL), err


def _pump_until(recorder, fw, t_ms: int, deadline: float, procs, texts: list, arm: bool):
    """Pump the recorder (arming after the release, as the run does) until vehicle time
    ``t_ms`` (None: until armed); RuntimeError if a child exits or time runs out."""
    from bridge.sitl.firmware import RELEASE_S
    while True:
        now = time.monotonic()
        recorder.request(now)
        _pump_texts(recorder, texts)
        if arm:
            recorder.arm_when_positioned(now, RELEASE_S)
        t0 = recorder.armed_since_ms
        if t0 is not None and (t_ms is None or recorder.t_ms >= t0 + t_ms):
            return
        for name, p in procs.items():
            if p is not None and p.poll() is not None:
                raise RuntimeError(f"the {name} exited early ({p.returncode})")
        if not fw.alive:
            raise RuntimeError("the firmware exited: " + fw.log_tail())
        if now > deadline:
            raise RuntimeError(f"timed out at vehicle time {recorder.t_ms / 1e3:.1f} s")


def _pump_texts(recorder, texts: list) -> None:
    """The recorder's pump, keeping the STATUSTEXTs it sees (vehicle time, source, text)."""
    conn = recorder.conn
    orig = conn.recv_match

    def recv_match(*a, **k):
        m = orig(*a, **k)
        if m is not None and m.get_type() == "STATUSTEXT":
            texts.append((recorder.t_ms, m.get_srcSystem(), m.text))
        elif m is not None and m.get_type() == "PARAM_VALUE":
            PARAMS[m.param_id] = m.param_value
        elif (m is not None and m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1
              and m.autopilot == 3):  # MAV_AUTOPILOT_ARDUPILOTMEGA: the vehicle's
            armed = bool(m.base_mode & 128)  # MAV_MODE_FLAG_SAFETY_ARMED
            if not ARMED or ARMED[-1][1] != armed:
                ARMED.append((recorder.t_ms, armed))
        return m

    conn.recv_match = recv_match
    try:
        recorder.pump()
    finally:
        conn.recv_match = orig


def _tlog(path: Path):
    """(stamp [s], message) of every packet of a tlog."""
    from sim.wire.mav import mavutil
    log = mavutil.mavlink_connection(str(path))
    out = []
    while (m := log.recv_match()) is not None:
        out.append((m._timestamp, m))
    return out


def run(quick: bool = False, *, speedup: float | None = None, kill_at_s: float | None = None,
        after_s: float | None = None, gcs_timeout_s: float | None = None, ardupilot_dir=None,
        work_dir: str | None = None, autopilot: str = "ardusub",
        log=lambda line: print(line, file=sys.stderr, flush=True)) -> dict:
    """Fly, kill, restart, measure (the module docstring). ``quick``: killed at 30 s,
    25 s after, ``--speedup 4`` and the firmware's GCS failsafe timeout raised to 60 s
    (a restart takes seconds of wall clock, four times as much vehicle time); default:
    killed at 300 s (converged), 120 s after, real time, the firmware's own failsafe.
    ``gcs_timeout_s``: FS_GCS_TIMEOUT [s] (None: the firmware's default, or 60 s quick).
    Raises FirmwareError when the firmware is absent."""
    from bridge.core.settings import bridge_settings
    from bridge.sitl.children import kill_child, stop_child
    from bridge.sitl.firmware import (
        FirmwareRun,
        TruthRecorder,
        _firmware_of,
        default_dir,
        start_json_plant,
    )
    from bridge.sitl.truth import merge, on_sample_clock
    from sim.config import load
    from sim.output import read_csv

    kill_at = kill_at_s if kill_at_s is not None else (30.0 if quick else 300.0)
    after = after_s if after_s is not None else (25.0 if quick else 120.0)
    if gcs_timeout_s is None and quick:
        gcs_timeout_s = 60.0
    speedup = speedup if speedup is not None else (4.0 if quick else 1.0)
    config = CONFIGS[autopilot]
    cfg = load(config)
    sc = cfg.scenario
    timeout_s = bridge_settings(cfg).telemetry_timeout_s
    tmp = None
    work = Path(work_dir) if work_dir else Path(tmp := tempfile.mkdtemp(prefix="vg-restart-"))
    work.mkdir(parents=True, exist_ok=True)
    ck, tlog, csv = work / "checkpoint.json", work / "run.tlog", work / "states.csv"
    frun = FirmwareRun(config=cfg, config_path=str(config), autopilot=autopilot,
                       physics="bundled", duration_s=kill_at + after, speedup=speedup,
                       extra_bridge_args=("--checkpoint", str(ck)))
    fw = _firmware_of(frun, ardupilot_dir or default_dir(), work)
    if gcs_timeout_s is not None:
        fw.parameters["FS_GCS_TIMEOUT"] = gcs_timeout_s
    PARAMS.clear()
    ARMED.clear()
    plant = a = b = recorder = None
    errs = []
    texts: list = []
    deadline = time.monotonic() + 180.0 + 2.5 * (60.0 + kill_at + after) / min(speedup, 1.0)
    try:
        plant = start_json_plant(fw, frun, work)
        fw.start()
        recorder = TruthRecorder(fw.url(0), fw.home, sc.current_ned,
                                 max(sc.control_rate_hz, 1.0 / sc.sample_period_s))
        if not fw.wait_for("SERIAL2 on TCP", 30.0):
            raise RuntimeError("the firmware did not open its other ports: " + fw.log_tail())
        for name in FAILSAFE_PARAMS:
            recorder.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
        cmd = frun.bridge_command(fw, str(tlog), csv)
        cmd[cmd.index("--connect") + 1] = fw.url(2)
        a, err = _bridge(cmd, work / "bridge-a.stderr")
        errs.append(err)
        log(f"firmware_restart: {autopilot} instance {fw.instance}, speedup {speedup:g}; bridge "
            f"on {fw.url(2)}; killing it at {kill_at:g} s armed")
        _pump_until(recorder, fw, round(kill_at * 1000), deadline,
                    {"JSON plant": plant, "bridge": a}, texts, arm=True)
        a.send_signal(signal.SIGKILL)
        a.wait()
        kill_wall, kill_ms = time.time(), recorder.t_ms
        tlog_at_kill, csv_at_kill = tlog.read_bytes(), csv.read_bytes()
        ck_at_kill = json.loads(ck.read_text())
        b, err = _bridge(cmd, work / "bridge-b.stderr")
        errs.append(err)
        _pump_until(recorder, fw, round((kill_at + after) * 1000), deadline,
                    {"JSON plant": plant, "bridge": b}, texts, arm=False)
        stop_child(b, wait_s=15.0)
    finally:
        if recorder is not None:
            recorder.close()
        kill_child(a)
        kill_child(b)
        fw.stop()
        stop_child(plant, wait_s=10.0)
        for e in errs:
            e.close()
    t0 = recorder.armed_since_ms
    states = read_csv(csv, omit_empty=True, skip_partial=True).rows
    recorder.origin = fw.home
    samples = on_sample_clock(recorder.truth(), t0_ms=t0, sample_period_s=1.0,
                              duration_s=kill_at + after)
    rows = merge(cfg, samples, states, t0_ms=t0)
    res = figures(rows, states, _tlog(tlog), tlog_at_kill, tlog.read_bytes(), csv_at_kill,
                  csv.read_bytes(), kill_wall=kill_wall, kill_s=(kill_ms - t0) / 1e3,
                  timeout_s=timeout_s, texts=texts, t0_ms=t0)
    res.update(autopilot=autopilot, speedup=speedup, kill_at_s=kill_at, after_s=after,
               firmware_failsafe={k: PARAMS.get(k) for k in FAILSAFE_PARAMS},
               armed_changes_s=[((t - t0) / 1e3, a) for t, a in ARMED if t0 is not None],
               checkpoint_vehicle_time_s=(ck_at_kill["vehicle_time_us"] / 1e3 - t0) / 1e3,
               checkpoint_version=ck_at_kill["version"],
               bridge_b_stderr=(work / "bridge-b.stderr").read_text().splitlines()[:6])
    if tmp:
        shutil.rmtree(tmp, ignore_errors=True)
    return res


def figures(rows, states, packets, tlog_at_kill: bytes, tlog_end: bytes, csv_at_kill: bytes,
            csv_end: bytes, *, kill_wall: float, kill_s: float, timeout_s: float, texts,
            t0_ms: int) -> dict:
    """The figures of the module docstring from the run's rows, states and tlog packets."""
    before = [r["pos_err"] for r in rows if kill_s - 60.0 <= r["t"] < kill_s]
    rms = math.sqrt(sum(e * e for e in before) / len(before)) if before else None
    back = None
    if rms is not None:
        for i, r in enumerate(rows):
            if r["t"] < kill_s:
                continue
            stay = [q for q in rows[i:] if q["t"] <= r["t"] + 10.0]
            if all(q["pos_err"] <= 2.0 * rms for q in stay) and stay[-1]["t"] >= r["t"] + 9.0:
                back = r["t"] - kill_s
                break
    # the second bridge: its packets are those stamped after the kill
    sent_b = [(ts, m) for ts, m in packets if ts > kill_wall and m.get_srcSystem() == 255]
    rx_b = [(ts, m) for ts, m in packets if ts > kill_wall and m.get_srcSystem() == 1]
    sps = [(ts, m) for ts, m in sent_b if m.get_type() == "RC_CHANNELS_OVERRIDE"]
    first_rx = rx_b[0][0] if rx_b else None
    first_sp = sps[0] if sps else None
    rows_b = [s for s in states if s["t_ms"] > (kill_s * 1e3 + t0_ms)]
    age = None
    if first_sp is not None and rows_b:
        t_state = rows_b[0]["t_ms"]
        parts = [ts for ts, m in rx_b if ts <= first_sp[0]
                 and getattr(m, "time_boot_ms", None) is not None
                 and m.get_type() in ("ATTITUDE", "GLOBAL_POSITION_INT")
                 and m.time_boot_ms >= t_state]
        age = first_sp[0] - min(parts) if parts else None
    resumed = [m.text for _, m in sent_b if m.get_type() == "STATUSTEXT"
               and m.text.startswith(RESUMED_TEXT)]
    relayed = [t for _, src, t in texts if t.startswith(RESUMED_TEXT)]
    t_ms = [s["t_ms"] for s in states]
    csv_rows_at_kill = csv_at_kill.count(b"\n") - 1
    # what the kill cost the files: the newest row and packet of the killed bridge on disk
    rows_a = [t for t in t_ms if t <= kill_s * 1e3 + t0_ms]
    before = [ts for ts, _ in packets if ts <= kill_wall]
    return dict(
        undisturbed_rms_m=rms, back_within_2x_rms_after_kill_s=back,
        back_target_met=back is not None and back <= 60.0,
        restart_wall_s=None if first_sp is None else first_sp[0] - kill_wall,
        first_telemetry_after_restart_wall_s=None if first_rx is None else first_rx - kill_wall,
        first_setpoint_data_age_s=age, telemetry_timeout_s=timeout_s,
        data_age_ok=age is not None and age <= timeout_s,
        setpoint_before_fresh_telemetry=bool(first_sp and first_rx and first_sp[0] < first_rx),
        first_row_after_restart_s=(rows_b[0]["t_ms"] - t0_ms) / 1e3 if rows_b else None,
        vehicle_time_lost_s=((rows_b[0]["t_ms"] - t0_ms) / 1e3 - kill_s) if rows_b else None,
        statustext_resumed=resumed[:1], statustext_relayed_by_firmware=bool(relayed),
        firmware_texts_after_kill=[t for tm, src, t in texts
                                   if src == 1 and tm >= kill_s * 1e3 + t0_ms][:8],
        tlog_prefix_intact=tlog_end.startswith(tlog_at_kill),
        tlog_bytes_at_kill=len(tlog_at_kill), tlog_bytes_end=len(tlog_end),
        csv_prefix_intact=csv_end.startswith(csv_at_kill.rsplit(b"\n", 1)[0]),
        csv_rows_at_kill=csv_rows_at_kill, csv_rows_end=len(states),
        csv_last_row_before_kill_s=(rows_a[-1] - t0_ms) / 1e3 if rows_a else None,
        csv_rows_missing_before_kill_s=(kill_s - (rows_a[-1] - t0_ms) / 1e3) if rows_a else None,
        tlog_last_packet_before_kill_s=(kill_wall - before[-1]) if before else None,
        csv_time_increasing=all(b > a for a, b in zip(t_ms, t_ms[1:], strict=False)),
        max_path_err_after_kill_m=max((r["pos_err"] for r in rows if r["t"] >= kill_s),
                                      default=None))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.firmware_restart",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="killed at 30 s, 25 s after, 4x, FS_GCS_TIMEOUT 60 s")
    ap.add_argument("--gcs-timeout", type=float, default=None,
                    help="the firmware's FS_GCS_TIMEOUT [s] (default: its own)")
    ap.add_argument("--speedup", type=float, default=None)
    ap.add_argument("--kill-at", type=float, default=None, help="armed vehicle time [s]")
    ap.add_argument("--after", type=float, default=None, help="flown after the kill [s]")
    ap.add_argument("--json", default=None)
    ap.add_argument("--work-dir", default=None)
    ap.add_argument("--autopilot", choices=sorted(CONFIGS), default="ardusub",
                    help="the firmware (ardurover: configs/rover-omni-bundled.toml)")
    a = ap.parse_args(argv)
    from bridge.sitl.firmware import FirmwareError
    try:
        res = run(a.quick, speedup=a.speedup, kill_at_s=a.kill_at, after_s=a.after,
                  gcs_timeout_s=a.gcs_timeout, work_dir=a.work_dir, autopilot=a.autopilot)
    except FirmwareError as exc:
        print(f"firmware_restart: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(res, indent=1, default=float)
    if a.json:
        Path(a.json).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    sys.exit(main())
