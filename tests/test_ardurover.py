"""ArduRover as the vehicle, without the firmware (docs/ardurover.md): the frames' mixers
through the configs' thrusters, the RC inputs in the firmware's whole steps, the
frame-aware refusal, the builtin motorboat's current as SIM_TIDE_*.

The mixers are written here from ArduPilot's source (libraries/AR_Motors/AP_MotorsUGV.cpp:
setup_omni's OmniX factors, output_omni, output_skid_steering) and RC_Channel's integer
reading (pwm_to_angle_dz_trim), as oracles for the configs."""

import math
import stat
import tomllib

import numpy as np
import pytest
from cli_helpers import ROOT, run_cli

from bridge.core.control import feedback_quantise
from bridge.sitl.firmware import (
    FirmwareError,
    current_parameters,
    firmware_for,
    frame_axes,
    law_axes,
    refuse_missing_axes,
)
from sim.config import ConfigError, load, loads
from sim.thrusters import Allocation, Thruster, from_config
from sim.wire import codecs

OMNI = ROOT / "configs" / "rover-omni-bundled.toml"
SKID = ROOT / "configs" / "rover-skid-bundled.toml"
#: AP_MotorsUGV::setup_omni, FRAME_TYPE_OMNIX: (throttle, steering, lateral) per motor
OMNIX = ((1.0, -1.0, -1.0), (1.0, -1.0, 1.0), (1.0, 1.0, -1.0), (1.0, 1.0, 1.0))


def omni_pwm(throttle: float, steering: float, lateral: float) -> list[int]:
    """output_omni: each motor throttle·t + steering·s + lateral·l, all scaled back evenly
    when the largest exceeds 1, to 1500 ± 400 µs (SERVOn 1100/1900) on outputs 1-4."""
    out = [t * throttle + s * steering + lat * lateral for t, s, lat in OMNIX]
    scale = 1.0 / max(1.0, *(abs(v) for v in out))
    return [round(1500 + 400 * v * scale) for v in out] + [1500] * 12


def skid_pwm(throttle: float, steering: float) -> list[int]:
    """output_skid_steering (MOT_THST_ASYM 1, MOT_STR_THR_MIX 0.5, no saturation):
    ThrottleLeft = throttle + steering on output 1, ThrottleRight = throttle - steering on
    output 3."""
    pwm = [1500] * 16
    pwm[0] = round(1500 + 400 * (throttle + steering))
    pwm[2] = round(1500 + 400 * (throttle - steering))
    return pwm


def test_the_omni_config_is_driven_on_all_three_axes_one_to_one():
    cfg = load(OMNI)
    alloc = from_config(cfg)
    tau_max = cfg.scenario.model.tau_max
    # each input alone: its own axis at full scale, nothing on the others
    for axis, inputs in enumerate(((1, 0, 0), (0, 0, 1), (0, 1, 0))):  # thr, lat, steer
        tau = alloc.wrench(omni_pwm(*inputs))
        want = [0.0, 0.0, 0.0]
        want[axis] = tau_max[axis]
        assert np.allclose(tau, want, atol=1e-3), (inputs, tau)
    # linear where the mixer does not scale back: τ = diag(tau_max) (surge, sway, yaw)
    rng = np.random.default_rng(3)
    for _ in range(50):
        thr, steer, lat = rng.uniform(-0.33, 0.33, 3)
        tau = alloc.wrench(omni_pwm(thr, steer, lat))
        want = np.array([thr, lat, steer]) * tau_max
        assert np.allclose(tau, want, atol=0.01 * max(tau_max)), (thr, steer, lat)
    assert frame_axes(cfg, "ardurover", "bundled") == ("surge", "sway", "yaw")


def test_the_skid_config_has_surge_and_yaw_and_no_sway():
    cfg = load(SKID)
    alloc = from_config(cfg)
    tau_max = cfg.scenario.model.tau_max
    assert alloc.axes == ("surge", "yaw") == cfg.scenario.model.actuated
    assert frame_axes(cfg, "ardurover", "bundled") == ("surge", "yaw")
    assert np.allclose(alloc.wrench(skid_pwm(1.0, 0.0)), (tau_max[0], 0, 0), atol=0.05)
    assert np.allclose(alloc.wrench(skid_pwm(0.0, 1.0)), (0, 0, tau_max[2]), atol=0.05)
    rng = np.random.default_rng(4)
    for _ in range(50):
        thr, steer = rng.uniform(-0.5, 0.5, 2)
        tau = alloc.wrench(skid_pwm(thr, steer))
        assert tau[1] == 0.0  # no sway, ever
        assert tau[0] == pytest.approx(thr * tau_max[0], abs=0.005 * tau_max[0])
        assert tau[2] == pytest.approx(steer * tau_max[2], abs=0.005 * tau_max[2])


def manual_omni_pwm(throttle: float, steering: float, lateral: float) -> list[float]:
    """ArduRover MANUAL on the OmniX frame, written from its source: the mode
    (Rover/mode.cpp, get_pilot_desired_steering_and_throttle: have_skid_steering() is true
    for omni frames) divides throttle and steering by their saturation |t| + |s| when it
    exceeds 1; ModeManual passes lateral as read; output_omni sums each motor's factors and
    divides every motor by the largest |output| above 1. Pulses unrounded (1500 ± 400 µs)."""
    sat = abs(max(-1.0, min(1.0, steering))) + abs(max(-1.0, min(1.0, throttle)))
    if sat > 1.0:
        steering, throttle = steering / sat, throttle / sat
    out = [t * throttle + s * steering + lat * lateral for t, s, lat in OMNIX]
    largest = max(1.0, *(abs(v) for v in out))
    return [1500 + 400 * v / largest for v in out] + [1500] * 12


def manual_skid_pwm(throttle: float, steering: float) -> list[float]:
    """ArduRover MANUAL on a skid-steer pair: the mode's |t| + |s| scaling, then
    output_skid_steering (MOT_THST_ASYM 1, MOT_STR_THR_MIX 0.5) with its own saturation
    scaling (max(t + |s|, (t − |s|)/−1) above 1), ThrottleLeft on 1, ThrottleRight on 3."""
    sat = abs(steering) + abs(throttle)
    if sat > 1.0:
        steering, throttle = steering / sat, throttle / sat
    value = max(throttle + abs(steering), -(throttle - abs(steering)))
    if value > 1.0:  # STR_THR_MIX 0.5: steering kept at its fair share, throttle the rest
        steering /= value
        throttle = (1.0 - abs(steering)) if throttle >= 0.0 else (abs(steering) - 1.0)
    pwm = [1500.0] * 16
    pwm[0] = 1500 + 400 * (throttle + steering)
    pwm[2] = 1500 + 400 * (throttle - steering)
    return pwm


def test_the_omni_region_is_the_wrench_arduRovers_manual_chain_gives():
    """[bridge] mixer_region = "omni": the command the bridge tells its observer is, on
    every input (saturating ones above all), the wrench the firmware's MANUAL chain gives
    through the omni config's thrusters — and neither "box" nor "vectored" is, where the
    mode's throttle + steering scaling acts."""
    cfg = load(OMNI)
    alloc = from_config(cfg)
    tau_max = np.array(cfg.scenario.model.tau_max)
    rng = np.random.default_rng(20)
    wrong = {"box": 0, "vectored": 0}
    scaled = 0
    for n in [*rng.uniform(-1, 1, (400, 3)), (1, 0.5, 1), (1, 1, 0), (0, 1, 1), (-1, 1, -1),
              (0.3, 0.3, 0.3), (0.5, 0, 0.5)]:
        n = tuple(float(v) for v in n)
        got = alloc.wrench(manual_omni_pwm(n[0], n[2], n[1]))  # throttle, steering, lateral
        m, was = codecs.into_mixer_region(n, "omni")
        assert np.allclose(np.array(m) * tau_max, got, atol=1e-6 * tau_max.max()), n
        assert was == (abs(n[0]) + abs(n[2]) > 1 or sum(map(abs, n)) > 1)
        scaled += was
        for other in wrong:
            o, _ = codecs.into_mixer_region(n, other)
            wrong[other] += not np.allclose(np.array(o) * tau_max, got, atol=1e-3)
    assert scaled > 300 and wrong["box"] >= scaled and wrong["vectored"] > 100
    assert codecs.into_mixer_region((0.3, -0.3, 0.3), "omni") == ((0.3, -0.3, 0.3), False)
    # (1, 0.5, 1): the mode halves throttle and steering, then output_omni divides by 1.5
    m, _ = codecs.into_mixer_region((1.0, 0.5, 1.0), "omni")
    assert m == pytest.approx((1 / 3, 1 / 3, 1 / 3))
    # the skid-steer pair (no sway): the same region is its chain too
    skid = load(SKID)
    salloc = from_config(skid)
    smax = np.array(skid.scenario.model.tau_max)
    for thr, steer in [*rng.uniform(-1, 1, (200, 2)), (1, 1), (-1, 0.4), (0.2, -1)]:
        got = salloc.wrench(manual_skid_pwm(float(thr), float(steer)))
        m, _ = codecs.into_mixer_region((float(thr), 0.0, float(steer)), "omni")
        assert np.allclose(np.array(m) * smax, got, atol=2e-3 * smax.max()), (thr, steer)


def test_a_layout_that_pushes_on_an_axis_it_leaves_out_is_refused():
    side = Thruster(1, 0.0, 0.0, 90.0, 10.0)
    fwd = (Thruster(2, 0.0, -0.4, 0.0, 10.0), Thruster(3, 0.0, 0.4, 0.0, 10.0))
    Allocation(fwd, ("surge", "yaw"))
    with pytest.raises(ValueError, match="push on sway"):
        Allocation((*fwd, side), ("surge", "yaw"))
    with pytest.raises(ValueError, match="rank of B < 3"):
        Allocation(fwd)  # all three axes by default
    with pytest.raises(ValueError, match="axes must be"):
        Allocation(fwd, ("surge", "heave"))


def test_a_law_that_needs_sway_is_refused_on_the_skid_frame():
    cfg = load(SKID)
    assert law_axes("adaptive") == ("surge", "sway", "yaw")
    assert law_axes("under") == ("surge", "yaw")  # the registry's own axes (issue 21)
    assert cfg.scenario.controller_type == "under"
    refuse_missing_axes(cfg, "ardurover", "bundled", "under")
    refuse_missing_axes(cfg, "ardurover", "builtin", "under")  # the motorboat: surge, yaw
    with pytest.raises(FirmwareError, match=r"give only surge, yaw \(no sway\)"):
        refuse_missing_axes(cfg, "ardurover", "bundled", "adaptive")
    refuse_missing_axes(load(OMNI), "ardurover", "bundled", "adaptive")  # all three: fine
    with pytest.raises(FirmwareError, match=r"builtin motorboat give only surge, yaw"):
        refuse_missing_axes(cfg, "ardurover", "builtin", "adaptive")


def test_sitl_refuses_the_skid_frame_for_the_papers_law_in_one_line(tmp_path):
    r = run_cli("sitl", str(SKID), "--autopilot", "ardurover", "--physics", "bundled",
                "--controller", "adaptive", "--ardupilot-dir", tmp_path)
    assert r.returncode == 2, r.stderr
    # the vessel's own [vessel] actuated refuses it first (controller.registry.refusal)
    assert r.stderr.strip().count("\n") == 0 and "needs sway" in r.stderr
    assert "Traceback" not in r.stderr


def test_rover_inputs_in_whole_steps_reach_the_motors_exactly():
    """RC_Channel::pwm_to_angle_dz_trim reads (pwm − trim)·high / range in int32 arithmetic
    (truncated towards zero); the omni mixer then outputs range·control_in/high µs,
    truncated to a whole µs. Every pulse the encoder sends in 100 steps is read as exactly
    k % (throttle, lateral) or 45 k centidegrees (steering), and reaches the motors as
    exactly 4 k µs; a finer steering pulse does not."""
    rc = load(OMNI).rc
    assert rc.axis_quanta() == (0.01, 0.01, 0.01)
    for k in range(-100, 101):
        n = k / 100 + 0.004  # anything within half a step of k
        msg = codecs.encode_setpoint("rc_override", (n, n, n), target_system=1,
                                     target_component=1, time_usec=0, rc=rc)
        for ch, high in ((rc.surge_channel, 100), (rc.sway_channel, 100),
                         (rc.yaw_channel, 4500)):
            d = getattr(msg, f"chan{ch}_raw") - 1500
            control_in = int(high * d / 400)           # truncated towards zero, as C
            assert control_in == k * high // 100
            assert math.trunc(400 * control_in / high) == 4 * k  # the motor's µs
        sp = codecs.decode_setpoint(msg, system_id=1, component_id=1, rc=rc)
        assert sp.tau_norm == pytest.approx((k / 100,) * 3)
    # one µs of steering (the plain encoder) reads as 11 cd and loses its µs at the motor
    assert math.trunc(400 * int(4500 * 1 / 400) / 4500) == 0


def _servo_range(config, outputs) -> tuple[int, int, int]:
    """(min, trim, max) of the config's SERVOn on ``outputs`` (all alike)."""
    params = tomllib.loads(config.read_text())["autopilot"]["parameters"]
    got = {(params[f"SERVO{n}_MIN"], params[f"SERVO{n}_TRIM"], params[f"SERVO{n}_MAX"])
           for n in outputs}
    assert len(got) == 1, got
    return got.pop()


def _pwm_from_angle(scaled, servo, high):
    """SRV_Channel::pwm_from_angle in float32: trim ± uint16(|scaled| · (max − trim or
    trim − min) / high), the offset truncated towards trim."""
    lo, trim, hi = servo
    f = np.float32
    up = ((scaled * f(hi - trim)) / f(high)).astype(np.float32)
    down = ((-scaled * f(trim - lo)) / f(high)).astype(np.float32)
    return trim + np.where(scaled > 0, np.trunc(up), -np.trunc(down)).astype(int)


def _manual_steering(k):
    """ModeManual::update's steering of control_in 45 k cd, float32 as the firmware:
    4500.0 · input_expo(s / 4500, 0) (a double product stored as float)."""
    f = np.float32
    x = np.clip((f(45) * k.astype(np.float32)) / f(4500), f(-1), f(1)).astype(np.float32)
    x = ((f(1) - f(0)) * x / (f(1) - f(0) * np.abs(x))).astype(np.float32)
    return (4500.0 * x.astype(np.float64)).astype(np.float32)


def _omni_motors(t, lat, k, servo):
    """Each OmniX motor's µs offset for control_in t %, lateral lat %, steering 45 k cd:
    AP_MotorsUGV::output_omni's float32 sum (throttle·0.01f, steering/4500.0f,
    lateral·0.01f), ·100 (no scale-back here), then SRV_Channel::pwm_from_angle."""
    f = np.float32
    st = t.astype(np.float32) * f(0.01)
    ss = _manual_steering(k) / f(4500.0)
    sl = lat.astype(np.float32) * f(0.01)
    out = []
    for ft, fs, fl in OMNIX:
        v = ((st * f(ft) + ss * f(fs)).astype(np.float32) + sl * f(fl)).astype(np.float32)
        out.append(_pwm_from_angle((v * f(100.0)).astype(np.float32), servo, 100) - 1500)
    return out


def _skid_motors(t, k, servo):
    """output_skid_steering (MOT_THST_ASYM 1, no saturation): left/right = throttle ±
    steering in float32, output_throttle's ·100, set_output_scaled's ·10 on a ±1000
    range, then SRV_Channel::pwm_from_angle."""
    f = np.float32
    ts = t.astype(np.float32) * f(0.01)
    ss = _manual_steering(k) / f(4500.0)
    out = []
    for m in ((ts + ss).astype(np.float32), (ts - ss).astype(np.float32)):
        scaled = ((f(100.0) * m).astype(np.float32) * f(10.0)).astype(np.float32)
        out.append(_pwm_from_angle(scaled, servo, 1000) - 1500)
    return out


def test_the_firmwares_float32_mixer_gives_every_motor_its_whole_steps():
    """Rover's mixers sum the inputs in float32 (k · 0.01f is not k/100) and
    SRV_Channel::pwm_from_angle truncates the pulse towards trim: with SERVOn 1100/1900
    (k % · 400/100) a sum a few ulps under 4k µs becomes 4k − 1, one motor pulse in three
    (measured: every one of the 1040 distinct wrenches the plant applied in a 600 s run
    is this oracle's; 458 of them are on the 1 % lattice). The configs' 1099/1901
    (k % · 401/100 = 4k + 0.01k) truncate to exactly 4k µs on every motor, every input."""
    t, lat, k = (a.ravel() for a in np.meshgrid(np.arange(-100, 101), np.arange(-60, 61),
                                                 np.arange(-40, 41, 2), indexing="ij"))
    ideal = [4 * (t * ft + k * fs + lat * fl) for ft, fs, fl in OMNIX]
    inside = np.all([np.abs(m) < 400 for m in ideal], axis=0)  # no mixer scale-back
    t, lat, k = t[inside], lat[inside], k[inside]
    ideal = [m[inside] for m in ideal]
    lost = np.mean([_omni_motors(t, lat, k, (1100, 1500, 1900))[i] != ideal[i]
                    for i in range(4)])
    assert lost > 0.2  # the defect the configs avoid: a 1 µs loss on a third of pulses
    servo = _servo_range(OMNI, (1, 2, 3, 4))
    for got, want in zip(_omni_motors(t, lat, k, servo), ideal, strict=True):
        assert np.array_equal(got, want)
    full = _omni_motors(*(np.array([v]) for v in (100, 0, 0)), servo)
    assert all(int(m[0]) + 1500 >= 1900 for m in full)  # full scale still full thrust
    # the skid-steer pair: the same truncation, the same cure
    t, k = (a.ravel() for a in np.meshgrid(np.arange(-60, 61), np.arange(-39, 40),
                                           indexing="ij"))
    ideal = (4 * (t + k), 4 * (t - k))
    assert np.mean(_skid_motors(t, k, (1100, 1500, 1900))[0] != ideal[0]) > 0.1
    for got, want in zip(_skid_motors(t, k, _servo_range(SKID, (1, 3))), ideal, strict=True):
        assert np.array_equal(got, want)


def test_steps_default_off_keep_the_wire_quantum():
    rc = codecs.RcMapping(range_us=400)
    assert rc.axis_quanta() == (1 / 400,) * 3
    assert codecs.axis_quanta("rc_override", rc) == (1 / 400,) * 3
    assert codecs.axis_quanta("manual_control") == (1e-3,) * 3
    msg = codecs.encode_setpoint("rc_override", (0.1234, 0, 0), target_system=1,
                                 target_component=1, time_usec=0, rc=rc)
    assert msg.chan3_raw == round(1500 + 400 * 0.1234)
    with pytest.raises(ValueError, match="steps"):
        codecs.RcMapping(surge_steps=-1)


def test_error_feedback_per_axis_averages_to_the_command():
    q = (0.01, 0.01, 1 / 400)
    n = (0.1234, -0.0567, 0.00321)
    r = (0.0, 0.0, 0.0)
    sums = np.zeros(3)
    steps = 400
    for _ in range(steps):
        sent, r = feedback_quantise(n, r, q)
        for a, qa in zip(sent, q, strict=True):
            assert abs(a / qa - round(a / qa)) < 1e-9  # on each axis's own grid
        sums += sent
    assert np.allclose(sums / steps, n, atol=0.01 / steps * 2)
    assert feedback_quantise(n, (0, 0, 0), (0.0, 0.0, 0.0))[0] == n


def test_the_motorboats_current_is_sim_tide_from_where_it_comes(tmp_path):
    p = current_parameters((1.0, -1.0), "ardurover")
    assert p == {"SIM_TIDE_SPEED": pytest.approx(math.sqrt(2)),
                 "SIM_TIDE_DIR": pytest.approx(135.0)}  # flows to 315°: comes from 135°
    assert current_parameters((0.0, 0.0), "ardurover")["SIM_TIDE_SPEED"] == 0.0
    assert "SIM_WIND_SPD" in current_parameters((1.0, -1.0))  # ArduSub unchanged
    (tmp_path / "bin").mkdir()
    exe = tmp_path / "bin" / "ardurover"
    exe.write_text("#!/bin/sh\n")
    exe.chmod(stat.S_IRWXU)
    cfg = load(ROOT / "configs" / "paper.toml", overrides=["current.north_m_s=0.5",
                                                            "current.east_m_s=0.0"])
    fw = firmware_for(cfg, autopilot="ardurover", ardupilot_dir=tmp_path,
                      work_dir=tmp_path / "fw", speedup=10)
    assert fw.model == "motorboat"
    assert [d.name for d in fw.defaults] == ["rover.parm", "motorboat.parm"]
    assert fw.parameters["SIM_TIDE_SPEED"] == pytest.approx(0.5)
    assert fw.parameters["SIM_TIDE_DIR"] == pytest.approx(180.0)
    bundled = firmware_for(load(OMNI), autopilot="ardurover", ardupilot_dir=tmp_path,
                           work_dir=tmp_path / "fw2", speedup=10, physics="bundled")
    assert bundled.model == "JSON:127.0.0.1"
    assert [d.name for d in bundled.defaults] == ["rover.parm"]
    assert bundled.parameters["FRAME_TYPE"] == 2 and "SIM_TIDE_SPEED" not in bundled.parameters


def test_bad_steps_and_axes_are_one_line_config_errors():
    text = (ROOT / "configs" / "paper.toml").read_text()
    with pytest.raises(ConfigError, match="rc_override"):
        loads(text + "\n[rc_override]\nsurge_steps = -3\n")
    bad = text + ('\n[thrusters]\naxes = "surge"\n[[thrusters.thruster]]\nchannel = 1\n'
                  'x_m = 0.0\ny_m = 0.0\ndirection_deg = 0.0\nmax_thrust_N = 5.0\n')
    with pytest.raises(ConfigError, match="thrusters.axes"):
        from_config(loads(bad))
