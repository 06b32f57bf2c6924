"""A bridge killed mid-run and resumed from its checkpoint continues the uninterrupted run.

The oracle is the uninterrupted run itself: the same scenario is driven through the
daemon's core in process (telemetry built as the bundled plant sends it, the setpoints
decoded as the plant decodes them, the plant integrated between steps), once without a
break and once with the core thrown away after a step (as SIGKILL would) and a new one
built from the checkpoint by the daemon's own code (``bridge.daemon.loop.build_core``).
From the resume on, every controller state and every setpoint must be the same, bit for
bit. The sway thrust is limited so that the wrench saturates and the anti-windup filter
(ξ, χ) is far from zero at the checkpoint, and the quantiser's error feedback is on.
"""

import json

import pytest
from conftest import PAPER

from bridge.core.settings import bridge_settings
from bridge.daemon import checkpoint
from bridge.daemon.loop import build_core, save_checkpoint
from controller.registry import build as build_controller
from sim.config import load
from sim.wire import codecs
from sim.wire.mav import mavlink

SETS = ("vessel.tau_max_surge_N=100", "vessel.tau_max_sway_N=50", "bridge.error_feedback=true")
STEPS, KILL_AT = 240, 150  # 12 s of the paper run at 20 Hz, killed after 7.5 s


class _Wire:
    def __init__(self):
        self.tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rx = mavlink.MAVLink(None)

    def __call__(self, msg):
        return self.rx.parse_char(bytes(msg.pack(self.tx)))


def _heartbeat():
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0,
        mavlink.MAV_STATE_ACTIVE, 3)


def _drive(cfg, core, xp, k0, k1, tau, trace):
    """Steps k0 … k1−1: telemetry of the plant state, the core's setpoint, the plant moved
    on by one control period; (plant state, applied τ) after it. ``trace`` gets
    (k, controller state, setpoint bytes) per step."""
    from benchmarks.latency import telemetry

    sc = cfg.scenario
    s = core.s
    wire = _Wire()
    dt = 1.0 / sc.control_rate_hz
    n_sub = sc.plant_steps_per_control
    for k in range(k0, k1):
        t = k * dt
        out = []
        for m in telemetry(xp, round(t * 1e6), sc.current_ned):
            out += core.handle(wire(m), t)
        for m in out:
            sp = codecs.decode_setpoint(m, system_id=s.vehicle_system_id,
                                        component_id=s.vehicle_component_id, rc=s.rc)
            if sp is not None:
                tau = codecs.wrench_from_normalised(sp.tau_norm, sc.model.tau_max)
                trace.append((k, core.state, bytes(m.get_msgbuf())))
        for _ in range(n_sub):
            xp = sc.plant.rk4_step(xp, tau, dt / n_sub)
    return xp, tau


def _fresh(cfg, path=None):
    ctrl = build_controller(cfg.scenario.controller_type, cfg.scenario)
    core = build_core(ctrl, cfg, bridge_settings(cfg), checkpoint_path=path)
    core.handle(_Wire()(_heartbeat()), 0.0)
    return core, ctrl


def test_a_resumed_bridge_continues_the_uninterrupted_run_exactly(tmp_path):
    cfg = load(PAPER, overrides=SETS)
    names = cfg.scenario.model.unknown_names
    x0, zero = cfg.scenario.initial_plant_state, (0.0, 0.0, 0.0)

    whole = []
    core, _ = _fresh(cfg)
    _drive(cfg, core, x0, 0, STEPS, zero, whole)

    ck = str(tmp_path / "ck.json")
    before = []
    core, ctrl = _fresh(cfg)
    xp, tau = _drive(cfg, core, x0, 0, KILL_AT, zero, before)
    assert save_checkpoint(ck, core, ctrl, names)
    saved = json.loads(open(ck).read())
    assert saved["version"] == checkpoint.VERSION == 3
    st = core.state
    assert max(map(abs, (*st.xi, *st.chi))) > 1e-3, "the filter is active at the checkpoint"
    assert any(saved["bridge"]["feedback_residual"])
    del core  # SIGKILL: nothing of it survives but the file

    after = []
    resumed, _ = _fresh(cfg, ck)
    assert resumed.state == st  # the whole state, ξ and χ included
    _drive(cfg, resumed, xp, KILL_AT, STEPS, tau, after)

    assert [k for k, *_ in before] == list(range(KILL_AT))
    assert before == whole[:KILL_AT]
    assert [k for k, *_ in after] == list(range(KILL_AT, STEPS))
    for (k, s1, b1), (_, s2, b2) in zip(whole[KILL_AT:], after, strict=True):
        assert s2 == s1, f"controller state differs at step {k}"
        assert b2 == b1, f"setpoint differs at step {k}"


def test_an_older_checkpoint_restarts_the_filter_and_a_bad_bridge_part_is_refused(tmp_path):
    cfg = load(PAPER, overrides=SETS)
    names = cfg.scenario.model.unknown_names
    core, ctrl = _fresh(cfg)
    _drive(cfg, core, cfg.scenario.initial_plant_state, 0, KILL_AT, (0.0,) * 3, [])
    ck = tmp_path / "ck.json"
    assert save_checkpoint(str(ck), core, ctrl, names)
    d = json.loads(ck.read_text())
    v2 = {k: v for k, v in d.items() if k != "bridge"} | {"version": 2}
    (tmp_path / "v2.json").write_text(json.dumps(v2))
    old, _ = checkpoint.load(str(tmp_path / "v2.json"), names, ctrl)
    assert old == core.state._replace(xi=(0.0,) * 3, chi=(0.0,) * 3)  # as version 2 did
    for bad, why in (({"origin": [91.0, 0.0]}, "origin"),
                     ({"feedback_residual": [2.0, 0.0, 0.0]}, "residual"),
                     ({"step_t_us": 5, "step_measurement": [0.0]}, "last step")):
        (tmp_path / "bad.json").write_text(json.dumps({**d, "bridge": bad}))
        with pytest.raises(checkpoint.CheckpointError, match=why) as err:
            checkpoint.load_full(str(tmp_path / "bad.json"), names, ctrl)
        assert "\n" not in str(err.value)


def test_the_origin_learnt_from_the_first_fix_is_kept_across_a_restart(tmp_path):
    cfg = load(PAPER)
    names = cfg.scenario.model.unknown_names
    ctrl = build_controller(cfg.scenario.controller_type, cfg.scenario)
    from dataclasses import replace

    s = replace(bridge_settings(cfg), origin=None)
    core = build_core(ctrl, cfg, s)
    core.assembler.origin = (38.5, -9.25)  # as the first GLOBAL_POSITION_INT would set it
    core.st.last_record = None
    ck = tmp_path / "ck.json"
    checkpoint.save(str(ck), core.state, names, 0, controller=ctrl,
                    bridge=checkpoint.capture(core))
    said = []
    again = build_core(ctrl, cfg, s, checkpoint_path=str(ck), log=said.append)
    assert again.assembler.origin == (38.5, -9.25)
    assert any("origin 38.5000000, -9.2500000 from the checkpoint" in line for line in said)
    configured = build_core(ctrl, cfg, replace(s, origin=(1.0, 2.0)), checkpoint_path=str(ck))
    assert configured.assembler.origin == (1.0, 2.0)  # a configured origin wins


def test_a_resumed_core_says_so_once_the_vehicle_is_heard(tmp_path):
    cfg = load(PAPER)
    names = cfg.scenario.model.unknown_names
    core, ctrl = _fresh(cfg)
    _drive(cfg, core, cfg.scenario.initial_plant_state, 0, 40, (0.0,) * 3, [])
    ck = str(tmp_path / "ck.json")
    assert save_checkpoint(ck, core, ctrl, names)
    again = build_core(ctrl, cfg, bridge_settings(cfg), checkpoint_path=ck)

    def texts(msgs):
        return [m.text for m in msgs if m.get_type() == "STATUSTEXT"]

    assert texts(again.tick(0.0)) == []  # no vehicle yet: kept for it
    again.handle(_Wire()(_heartbeat()), 0.1)
    said = texts(again.tick(0.2))
    assert len(said) == 1 and said[0].startswith("vesselguide: resumed, checkpoint ")
    assert texts(again.tick(0.3)) == []  # once
    fresh = build_core(ctrl, cfg, bridge_settings(cfg))
    fresh.handle(_Wire()(_heartbeat()), 0.1)
    assert not any("resumed" in t for t in texts(fresh.tick(0.2)))


def test_a_resumed_run_continues_its_state_csv(tmp_path):
    from sim.output import CsvStream

    p = tmp_path / "s.csv"
    a = CsvStream(p, ("t_ms", "x"))
    a.write({"t_ms": 1, "x": 0.5})
    a.close()
    with open(p, "a") as fh:
        fh.write("2,0.2")  # a row cut short by SIGKILL
    b = CsvStream(p, ("t_ms", "x"), append=True)
    assert b.appended
    b.write({"t_ms": 3, "x": 0.25})
    b.close()
    assert p.read_text().splitlines() == ["t_ms,x", "1,0.5", "2,0.2", "3,0.25"]
    c = CsvStream(p, ("t_ms", "y"), append=True)  # another run's columns: replaced
    assert not c.appended
    c.close()
    assert p.read_text() == "t_ms,y\n"
