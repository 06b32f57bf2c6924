"""The real daemon against a hostile vehicle: defects 1, 6 and 7 of issue 9, whose fixes
are in bridge/core/bridge.py and the controller (a branch of their own: these tests pass once
both are merged). Assertions are behaviours, waited for on events."""

from __future__ import annotations

import math
import time

import pytest
from hostile_peer import HostilePeer
from hostile_run import bridge_against, wait_steps


def _steps_on_states(peer, t_from_ms, t_to_ms):
    return [m for _, m in peer.messages("DEBUG_VECT") if m.name == "VG_TAU"
            and t_from_ms * 1000 <= m.time_usec <= t_to_ms * 1000]


def _controlled_share_after(peer, inject, cycles=30, timeout=30.0):
    """Run ``inject()`` once, then the share of the next ``cycles`` genuine states that
    were controlled (the bridge steps at most once per control period)."""
    t_ms0 = peer.t_boot_ms()
    c0 = peer.cycles
    inject()
    end = time.monotonic() + timeout
    while peer.cycles < c0 + cycles and time.monotonic() < end:
        peer.wait_for(lambda m: False, 0.1)
    t_ms1 = peer.t_boot_ms()
    wait_steps(peer, 1, time.monotonic(), 2.0)  # the last state's step, if it comes
    return len(_steps_on_states(peer, t_ms0, t_ms1)) / cycles


@pytest.mark.parametrize("what,ahead_ms", [("ATTITUDE", 1_000_000), ("ATTITUDE", 2**32 - 1),
                                           ("LOCAL_POSITION_NED", 3_000)])
@pytest.mark.slow
def test_one_future_stamped_message_does_not_stop_control(tmp_path, what, ahead_ms):
    """Defect 1: one in-range message stamped ahead locked out every genuine one after it
    (for good at 1000 s or 2³²−1 ms; 3 s for a LOCAL_POSITION_NED 3 s ahead)."""
    with bridge_against(tmp_path, name="future") as (peer, proc):
        assert wait_steps(peer, 10, time.monotonic(), 30.0)

        def inject():
            t = min(peer.t_boot_ms() + ahead_ms, 2**32 - 1)
            att, pos, _ = peer.telemetry(t)
            peer.send(att if what == "ATTITUDE" else pos)

        share = _controlled_share_after(peer, inject)
    assert share >= 0.5, f"{share:.0%} of the genuine states controlled after the injection"


def _reports(peer, name, since=0.0):
    return [(t, m) for t, m in peer.messages("DEBUG_VECT", since) if m.name == name]


@pytest.mark.slow
def test_a_ten_km_position_jump_is_not_adapted_on(tmp_path):
    """Defect 6: one LOCAL_POSITION_NED 10 km away (inside the 100 km range limit) gave a
    saturated step and moved v̂_c by 1.2 m/s."""
    with bridge_against(tmp_path, name="jump") as (peer, proc):
        assert wait_steps(peer, 40, time.monotonic(), 30.0)
        vc0 = _reports(peer, "VG_VC")[-1][1]
        t_jump = time.monotonic()

        def jump(msgs):
            msgs[1].x += 10_000.0  # this cycle's LOCAL_POSITION_NED, 10 km north
            return msgs

        peer.mutate_next = jump
        assert wait_steps(peer, 40, t_jump, 30.0)
        after = [m for _, m in _reports(peer, "VG_VC", t_jump)]
        sps = [m for _, m in peer.messages("MANUAL_CONTROL", t_jump)]
    assert after
    moved = max(math.hypot(m.x - vc0.x, m.y - vc0.y) for m in after)
    assert moved < 0.2, f"current estimate moved {moved:.2f} m/s on one bad fix"
    assert not any(abs(m.x) >= 1000 or abs(m.y) >= 1000 for m in sps)


@pytest.mark.slow
def test_a_large_disturbance_leaves_the_estimates_physically_plausible(tmp_path):
    """Defect 7: full-thrust setpoints from a second sender pushed the vessel off and the
    damping estimates to anti-damping (φ̂ of Y_|r|v +1644, true −339), for good."""
    # the vessel's clock 4x the wall clock: 420 control steps in about 5 s of wall time
    # (what is checked is what the estimates do, not when; the bridge integrates on the
    # vehicle's stamps)
    with bridge_against(tmp_path, name="disturb", peer=HostilePeer(speedup=4.0)) as (peer,
                                                                                     proc):
        assert wait_steps(peer, 20, time.monotonic(), 30.0)
        t0 = time.monotonic()
        peer.override_tau = (600.0, 600.0, 100.0)  # the second sender's full thrust
        wait_steps(peer, 200, t0, 60.0)
        peer.override_tau = None
        t1 = time.monotonic()
        wait_steps(peer, 200, t1, 60.0)
        phis = [m for _, m in peer.messages("NAMED_VALUE_FLOAT", t0)
                if m.name.startswith("VG_PHI")]
        reports = [m for _, m in peer.messages("DEBUG_VECT", t0) if m.name.startswith("VG_")]
    assert phis and reports
    assert all(math.isfinite(v) for m in reports for v in (m.x, m.y, m.z))
    # every damping term of the paper's vessel is dissipative: its coefficient is negative
    wrong = sorted({(m.name, round(m.value, 1)) for m in phis if m.value > 0})
    assert not wrong, f"anti-damping estimates: {wrong[:5]}"
