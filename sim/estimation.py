"""The observer velocity source: decoded telemetry → :class:`VelocityObserver` → ν̂_r.

Sits between the :class:`bridge.core.bridge.TelemetryAssembler` and the controller. Every
accepted sample is given to the observer with its vehicle timestamp (attitude: heading
and yaw rate; a position fix: position and, if enabled, velocity over ground); a control
step is due at each attitude sample once the observer has started, and the controller
then gets the observer's (η̂, ν̂_r) predicted to that instant. After the step the core
reports the wrench it sent (saturated), which drives the observer's model from then on.

Used by the bridge, replay (the same :class:`BridgeCore`) and the in-process sampled
simulation (``sim.observed``), so all three run the same code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import StrEnum

import numpy as np

from controller.adaptive import ControllerState, Measurement
from controller.model import VesselModel
from controller.observer import (
    N_STATES,
    VCE,
    VCN,
    Estimate,
    ObserverSnapshot,
    ObserverTuning,
    VelocityObserver,
)
from sim.wire.codecs import Attitude, Position

#: a position fix the observer's gate rejects is taken as the position (the filter
#: re-seated, VelocityObserver.reseat) when it comes more than this, and 3 fix intervals,
#: after the previous fix [s, vehicle time]
RESEAT_GAP_S = 1.0


class ObserverDamping(StrEnum):
    """Which uncertain damping coefficients the observer's model uses."""

    ESTIMATED = "estimated"    # the observer estimates φ_u itself, from φ̂(0) (joint EKF)
    CONTROLLER = "controller"  # the controller's current φ̂ (shared with the adaptation)
    NOMINAL = "nominal"        # the configured initial estimates φ̂(0), held


@dataclass(frozen=True)
class EstimatorSettings:
    tuning: ObserverTuning = field(default_factory=ObserverTuning)
    damping: ObserverDamping = ObserverDamping.ESTIMATED
    use_ground_velocity: bool = True
    #: a restored observer state is used only if the first fix is within this of it
    #: [s, vehicle time]; otherwise the observer restarts, keeping the current estimate
    resume_window_s: float = 5.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "damping", ObserverDamping(self.damping))
        object.__setattr__(self, "tuning", replace(
            self.tuning, estimate_damping=self.damping is ObserverDamping.ESTIMATED))


class VelocityEstimator:
    """Feeds the observer from decoded samples and gives the controller its measurement."""

    def __init__(self, model: VesselModel, settings: EstimatorSettings,
                 initial: ControllerState):
        self.s = settings
        self.model = model
        self._initial = initial
        self.observer = VelocityObserver(model, settings.tuning, initial.phi_hat)
        self._attitude: Attitude | None = None
        self._pending: ObserverSnapshot | None = None  # restored from a checkpoint
        self.last: Estimate | None = None
        self.fixes = 0                          # position fixes given to the observer
        self._carry = None  # (indices, x, P) of the current and damping across a reboot
        self._last_fix_us: int | None = None    # the newest one's time
        self._fix_interval_us: int | None = None  # the interval before it, if no gap

    @property
    def started(self) -> bool:
        return self.observer.started

    def reset(self, state: ControllerState | None = None) -> None:
        """A new timeline (vehicle reboot): start again at the next fix, keeping the
        current estimate of ``state`` (or the last one) and, if the observer ran, its
        current and damping estimates *with their covariance*: the water and the hull did
        not change with the vehicle's clock. (Restarted with the initial covariance, 1 m/s
        on the current, the new filter traded its current against ν_r while the new boot's
        EKF settled: the controller's v̂_c followed 0.14 m/s off and φ̂ to a bound, and the
        vessel wandered 9 cm off its path 40 s after the reboot's return.)"""
        old = self.observer
        cur = old.estimate(old.t_us).current if self.started else None
        self._carry = None
        if self.started:
            idx = [VCN, VCE] + list(range(N_STATES, old.n))
            self._carry = (idx, old.x[idx].copy(), old.P[np.ix_(idx, idx)].copy())
        self.observer = VelocityObserver(self.model, self.s.tuning, old.phi_u)
        self._attitude = None
        base = self._initial if state is None else state
        self._initial = base if cur is None else base._replace(vc_hat=cur)

    def restore(self, snap: ObserverSnapshot) -> None:
        """Resume from a checkpointed observer state at the first fix (see resume_window_s)."""
        self._pending = snap

    def snapshot(self) -> ObserverSnapshot | None:
        return self.observer.snapshot() if self.started else None

    def add(self, sample) -> bool:
        """Give an accepted sample to the observer. True if a control step is due now
        (an attitude sample, observer running)."""
        obs = self.observer
        if isinstance(sample, Attitude):
            self._attitude = sample
            if obs.started:
                obs.measure(sample.t_us, "attitude", (sample.yaw_rad, sample.yaw_rate_rad_s))
                return True
            return False
        if isinstance(sample, Position):
            if not obs.started:
                self._start(sample)
                return False
            after_gap = self._after_gap(sample.t_us)
            verdict = obs.measure(sample.t_us, "position", (sample.north_m, sample.east_m))
            vg = (sample.v_north_m_s, sample.v_east_m_s)
            if verdict == "rejected" and after_gap:
                # the model ran open-loop through the gap, on an input it could not know:
                # the fix is right and the filter wrong (not a jump of the sensor)
                obs.reseat(sample.t_us, sample.north_m, sample.east_m,
                           vg if self.s.use_ground_velocity else None)
            elif self.s.use_ground_velocity:
                obs.measure(sample.t_us, "ground_velocity", vg)
            self.fixes += 1
        return False

    def _after_gap(self, t_us: int) -> bool:
        """Whether a fix at ``t_us`` follows a gap in the fixes: more than RESEAT_GAP_S
        and 3 fix intervals after the previous fix (the time bookkeeping of the fixes)."""
        last, interval = self._last_fix_us, self._fix_interval_us
        if last is None or t_us <= last:
            self._last_fix_us = t_us if last is None else last
            return False
        gap = t_us - last
        self._last_fix_us = t_us
        limit = max(RESEAT_GAP_S * 1e6, 3 * (interval or 0))
        if gap > limit:
            return True
        self._fix_interval_us = gap
        return False

    def _start(self, pos: Position) -> None:
        att = self._attitude
        if att is None:
            return  # a heading is needed too
        snap, self._pending = self._pending, None
        obs = self.observer
        if snap is not None:
            if abs(pos.t_us - snap.t_us) <= self.s.resume_window_s * 1e6:
                obs.restore(snap)
                obs.measure(pos.t_us, "position", (pos.north_m, pos.east_m))
                return
            self._initial = self._initial._replace(vc_hat=(snap.x[6], snap.x[7]))
        vg = (pos.v_north_m_s, pos.v_east_m_s) if self.s.use_ground_velocity else None
        obs.start(pos.t_us, pos.north_m, pos.east_m, att.yaw_rad, self._initial.vc_hat, vg,
                  att.yaw_rate_rad_s)
        carry, self._carry = self._carry, None
        if carry is not None and len(obs.x) == len(carry[1]) + N_STATES - 2:
            idx, xs, Ps = carry
            obs.x[idx] = xs
            obs.P[np.ix_(idx, idx)] = Ps

    def measurement(self, t_us: int, state: ControllerState) -> Measurement:
        """The controller's measurement at ``t_us``: the observer's η̂ and ν̂_r there."""
        if self.s.damping is ObserverDamping.CONTROLLER:
            self.observer.set_damping(state.phi_hat)
        est = self.observer.estimate(t_us)
        self.last = est
        return Measurement(est.eta, est.nu_r)

    def applied(self, t_us: int, tau) -> None:
        """The wrench sent at ``t_us`` (saturated; zero when the bridge zeroes thrust)."""
        if all(math.isfinite(v) for v in tau):
            self.observer.set_input(t_us, tuple(tau))

    def counters(self) -> dict:
        o = self.observer
        return {"accepted": dict(o.accepted), "rejected": dict(o.rejected),
                "too_late": o.too_late, "reacquired": o.reacquired,
                **({"reseated": o.reseated} if o.reseated else {})}


def _describe_keys() -> None:
    from sim.config import describe
    describe("observer", {
        "damping": ("", "the observer model's damping: estimated (in the filter), nominal "
                        "(phi_hat(0)) or controller (the controller's phi_hat)"),
        "use_ground_velocity": ("", "fuse the velocity over ground as well as positions"),
        "position_std_m": ("m", "position measurement noise"),
        "ground_velocity_std_m_s": ("m/s", "ground-velocity measurement noise"),
        "heading_std_deg": ("deg", "heading measurement noise"),
        "yaw_rate_std_deg_s": ("deg/s", "yaw-rate measurement noise"),
        "force_noise_surge_N": ("N", "process noise: model error of the surge force"),
        "force_noise_sway_N": ("N", "process noise: model error of the sway force"),
        "force_noise_yaw_N_m": ("N m", "process noise: model error of the yaw moment"),
        "current_walk_m_s_sqrt_s": ("m/s/sqrt(s)", "random walk of the current"),
        "initial_position_std_m": ("m", "initial covariance of the position"),
        "initial_heading_std_deg": ("deg", "initial covariance of the heading"),
        "initial_velocity_std_m_s": ("m/s", "initial covariance of the velocity"),
        "initial_yaw_rate_std_deg_s": ("deg/s", "initial covariance of the yaw rate"),
        "initial_current_std_m_s": ("m/s", "initial covariance of the current"),
        "gate_chi2": ("", "chi-square gate of each measurement"),
        "gate_reset_count": ("", "consecutive rejections that make the observer re-acquire"),
        "history_s": ("s", "how late a fix may be and still be re-filtered"),
        "max_step_s": ("s", "longest prediction step"),
        "resume_window_s": ("s", "a checkpointed observer state is used if the first fix "
                                 "after a restart is this close to it"),
    })


_describe_keys()


def estimator_settings(config) -> EstimatorSettings:
    """The ``[observer]`` section of a scenario file, validated (units in the key names,
    angles in degrees, unknown keys are errors). Raises ConfigError."""
    sec = config.section("observer")
    d = ObserverTuning()
    e = EstimatorSettings()
    try:
        tuning = ObserverTuning(
            position_std_m=sec.number("position_std_m", d.position_std_m, positive=True),
            ground_velocity_std_m_s=sec.number("ground_velocity_std_m_s",
                                               d.ground_velocity_std_m_s, positive=True),
            heading_std_rad=math.radians(sec.number(
                "heading_std_deg", math.degrees(d.heading_std_rad), positive=True)),
            yaw_rate_std_rad_s=math.radians(sec.number(
                "yaw_rate_std_deg_s", math.degrees(d.yaw_rate_std_rad_s), positive=True)),
            force_noise_N=(
                sec.number("force_noise_surge_N", d.force_noise_N[0], non_negative=True),
                sec.number("force_noise_sway_N", d.force_noise_N[1], non_negative=True),
                sec.number("force_noise_yaw_N_m", d.force_noise_N[2], non_negative=True)),
            current_walk_m_s_sqrt_s=sec.number("current_walk_m_s_sqrt_s",
                                               d.current_walk_m_s_sqrt_s, non_negative=True),
            initial_position_std_m=sec.number("initial_position_std_m",
                                              d.initial_position_std_m, positive=True),
            initial_heading_std_rad=math.radians(sec.number(
                "initial_heading_std_deg", math.degrees(d.initial_heading_std_rad),
                positive=True)),
            initial_velocity_std_m_s=sec.number("initial_velocity_std_m_s",
                                                d.initial_velocity_std_m_s, positive=True),
            initial_yaw_rate_std_rad_s=math.radians(sec.number(
                "initial_yaw_rate_std_deg_s", math.degrees(d.initial_yaw_rate_std_rad_s),
                positive=True)),
            initial_current_std_m_s=sec.number("initial_current_std_m_s",
                                               d.initial_current_std_m_s, positive=True),
            gate_chi2=sec.number("gate_chi2", d.gate_chi2, positive=True),
            gate_reset_count=sec.integer("gate_reset_count", d.gate_reset_count, minimum=1),
            history_s=sec.number("history_s", d.history_s, non_negative=True),
            max_step_s=sec.number("max_step_s", d.max_step_s, positive=True),
        )
        out = EstimatorSettings(
            tuning=tuning,
            damping=sec.string("damping", e.damping.value,
                               tuple(m.value for m in ObserverDamping)),
            use_ground_velocity=sec.boolean("use_ground_velocity", e.use_ground_velocity),
            resume_window_s=sec.number("resume_window_s", e.resume_window_s, positive=True),
        )
    except ValueError as exc:
        raise sec.fail(None, str(exc)) from None
    sec.finish()
    return out
