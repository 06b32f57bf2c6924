"""The fair contest's common ground: scenarios, sensor classes, controllers from a design,
one closed loop for all of them, and its figures (docs/tuning.md).

Every controller — the paper's adaptive law, its oracle, the PID and the LOS (ALOS/ILOS)
baselines — runs in the same loop, :func:`sim.observed.run_observed`: the plant's RK4 at
100 Hz, control at the bridge's 20 Hz with a zero-order hold, saturation at tau_max, and
the controller's measurement as the bridge builds it. With a sensor class other than
``none`` the measurement is the bridge's own observer (``sim.estimation``) on quantised
GNSS fixes with noise and latency, noisy heading and yaw rate; with ``none`` it is the
exact state (water velocity, the paper's assumption). The same seed gives every
controller the same noise draws.

A *design* is a dict of the parameters :mod:`benchmarks.tune` searches, per controller
(:data:`SPACES`); :func:`controller_for` builds the controller of a design on a scenario.
The tuned designs live in ``configs/tuned/<controller>.toml`` (written by the tuner);
:func:`tuned_design` reads them. Nothing here is imported by the project.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

from controller.adaptive import OBSERVER_DECAY_DEFAULT

ROOT = Path(__file__).resolve().parent.parent
TUNED_DIR = ROOT / "configs" / "tuned"

#: The evaluation scenarios (the table's rows): a scenario file and ``--set`` overrides.
SCENARIOS: dict[str, tuple[str, tuple[str, ...]]] = {
    "paper": ("configs/paper.toml", ()),
    "circle": ("configs/circle.toml", ()),
    "loop6": ("configs/loop6.toml", ()),
    "drift": ("configs/paper-drift.toml", ()),
    "tidal": ("configs/paper-tidal.toml", ()),
    "step": ("configs/paper-step.toml", ()),
}

#: Sensor classes: standard deviations, GNSS fix rate and latency; the observer is told
#: the same numbers (with ObserverTuning's floor). ``none``: the exact state.
SENSORS = {
    "none": None,
    "rtk": dict(position_std_m=0.02, heading_std_deg=0.2, yaw_rate_std_deg_s=0.05,
                ground_velocity_std_m_s=0.02, gnss_hz=10.0, gnss_latency_s=0.1),
    "standard": dict(position_std_m=0.5, heading_std_deg=0.5, yaw_rate_std_deg_s=0.1,
                     ground_velocity_std_m_s=0.1, gnss_hz=5.0, gnss_latency_s=0.2),
}

#: The paper's Γ (configs/paper.toml), which the adaptive design scales as a whole.
PAPER_GAMMA = {"X_|u|u": 10.0, "Y_|r|v": 1e4, "Y_|v|v": 2e2, "N_|r|r": 1e7}
PAPER_BETA = 0.01


@dataclass(frozen=True)
class Param:
    """A searched parameter: log-uniform in [low, high] (``log``), else uniform; or one of
    ``choices``."""

    low: float = 0.0
    high: float = 0.0
    log: bool = True
    choices: tuple = ()


#: What the tuner searches, per controller, and the shipped design it starts from.
SPACES: dict[str, dict[str, Param]] = {
    "adaptive": {
        "K1": Param(0.01, 5.0),           # 1/s, all three axes (24); was ≤ 1, its winner's edge
        "K2": Param(20.0, 2000.0),        # all three axes
        "lambda": Param(0.001, 0.5),      # was ≥ 0.005 (fourth round: its winner 0.0063)
        "Sigma1": Param(1e-5, 0.3),       # current adaptation (24a), both axes; was ≥ 1e-4
        "Gamma_scale": Param(0.03, 30.0),  # × the paper's Γ (24b)
        # issue 23's law (branch i23-law): (24a), or the kinematic current observer
        "current_estimator": Param(choices=("gradient", "observer")),
        "current_observer_rad_s": Param(0.003, 0.3),  # its pole, when chosen
        # its pole schedule (issue 23, third round): p̂(0) (below the pole: none) and κ
        "current_observer_start_rad_s": Param(0.3, 8.0),
        "current_observer_decay": Param(6.0, 64.0),
    },
    "pid": {
        "omega_xy_rad_s": Param(0.2, 8.0),  # was ≤ 2.5, its winner's edge (fourth round)
        "omega_psi_rad_s": Param(0.3, 2.0),
        "damping_ratio": Param(0.2, 1.5),
        "integral_ratio": Param(1.0, 10.0),
    },
    "los": {
        "compensation": Param(choices=("adaptive", "integral")),
        "lookahead_m": Param(0.05, 5.0),  # was ≥ 0.25 m, its winner's edge
        "integral_gain": Param(0.3, 30.0),
        "omega_along_rad_s": Param(0.5, 4.0),
        "omega_v_rad_s": Param(1.0, 16.0),
        "omega_psi_rad_s": Param(0.5, 4.0),  # was ≤ 2 (fourth round: its winner 1.87)
    },
}
SHIPPED: dict[str, dict] = {
    "adaptive": {"K1": 0.04, "K2": 200.0, "lambda": 0.05, "Sigma1": 1e-3, "Gamma_scale": 1.0,
                 "current_estimator": "gradient", "current_observer_rad_s": 0.05,
                 "current_observer_start_rad_s": 0.3,
                 "current_observer_decay": OBSERVER_DECAY_DEFAULT},
    "pid": {"omega_xy_rad_s": 1.2, "omega_psi_rad_s": 1.0, "damping_ratio": 0.2,
            "integral_ratio": 5.0},
    "los": {"compensation": "adaptive", "lookahead_m": 0.25, "integral_gain": 30.0,
            "omega_along_rad_s": 4.0, "omega_v_rad_s": 16.0, "omega_psi_rad_s": 1.0},
}
#: the controller whose design the oracle shares (it is the same law given the truth)
DESIGN_OF = {"adaptive": "adaptive", "oracle": "adaptive", "pid": "pid", "los": "los"}


def feasible(controller: str, design: dict) -> bool:
    """The PID keeps half the Routh bound on its integral gain (benchmarks.tune_pid)."""
    if controller == "pid":
        return 2.0 * design["damping_ratio"] * design["integral_ratio"] >= 2.0
    return True


def adaptive_overrides(design: dict) -> tuple[str, ...]:
    """The ``--set`` overrides that give the configured adaptive law this design."""
    k1, k2, lam, s = design["K1"], design["K2"], design["lambda"], design["Sigma1"]
    g = design["Gamma_scale"]
    out = [f"controller.K1=[{k1!r}, {k1!r}, {k1!r}]", f"controller.K2=[{k2!r}, {k2!r}, {k2!r}]",
           f"controller.lambda={lam!r}", f"controller.Sigma1=[{s!r}, {s!r}]",
           # not searched: the paper's β on every scenario (a scenario file may set its own)
           f"controller.beta={design.get('beta', PAPER_BETA)!r}"]
    out += [f'controller.Gamma."{n}"={float(f"{v * g:.6g}")!r}' for n, v in PAPER_GAMMA.items()]
    if "current_estimator" in design:
        p = design["current_observer_rad_s"] if design["current_estimator"] == "observer" else 0
        out.append(f"controller.current_observer_rad_s={float(p)!r}")
        if p and "current_observer_start_rad_s" in design:  # the pole schedule
            out += [f"controller.current_observer_start_rad_s="
                    f"{float(design['current_observer_start_rad_s'])!r}",
                    f"controller.current_observer_decay="
                    f"{float(design.get('current_observer_decay', OBSERVER_DECAY_DEFAULT))!r}"]
    extra = {k: v for k, v in design.items() if k not in SHIPPED["adaptive"] and k != "beta"}
    out += [f"controller.{k}={_toml(v)}" for k, v in extra.items()]  # e.g. the law's new keys
    return tuple(out)


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return repr(v)


def load_scenario(name_or_path: str, overrides: tuple[str, ...] = ()):
    from sim.config import load

    path, base = SCENARIOS.get(name_or_path, (name_or_path, ()))
    return load(ROOT / path, (*base, *overrides))


def controller_for(name: str, sc, design: dict):
    """The controller ``name`` on scenario ``sc`` with ``design`` (adaptive and oracle:
    already in ``sc`` through :func:`adaptive_overrides`)."""
    from controller.registry import build, tracker_builder

    if name in ("adaptive", "oracle"):
        return build(name, sc)
    if name == "pid":
        from controller.baselines import Bandwidth, tuned_gains

        base = build("pid", sc)
        return replace(base, law=replace(base.law, gains=tuned_gains(sc.model,
                                                                     Bandwidth(**design))))
    if name == "los":
        from controller.los import LosDesign, LosPathFollower, tuned_los

        c = sc.controller
        law = LosPathFollower(sc.model, c.path, c.speed, tuned_los(sc.model, LosDesign(**design)),
                              phi_u_nominal=sc.initial_controller_state.phi_hat)
        return tracker_builder("los", lambda _sc: law)(sc)
    raise ValueError(f"unknown controller {name!r}")


def run(controller: str, design: dict, scenario: str, sensors: str, *, seed: int = 1,
        duration_s: float | None = None, scenario_overrides: tuple[str, ...] = (),
        observer_prior: str | None = None, rows: list | None = None) -> dict:
    """One closed loop; returns :func:`figures` of its rows (plus what ran).

    ``observer_prior`` (a diagnostic; the contest uses the default, None: the
    controller's initial estimates, as the bridge seeds it): ``"configured"`` starts the
    bridge's observer at the scenario's configured current and damping, ``"truth"`` at
    the true ones, whatever the controller. ``rows``: a list the run's rows are added to.
    """
    from controller.observer import ObserverTuning
    from sim.config import DEFAULT_ORIGIN
    from sim.estimation import EstimatorSettings
    from sim.observed import GnssModel, run_observed
    from sim.sensors import SensorNoise

    ov = adaptive_overrides(design) if DESIGN_OF[controller] == "adaptive" else ()
    cfg = load_scenario(scenario, (*scenario_overrides, *ov))
    sc = cfg.scenario
    ctrl = controller_for(controller, sc, design)
    T = sc.duration_s if duration_s is None else duration_s
    n = SENSORS[sensors]
    prior = None
    if observer_prior is not None:
        from controller.interface import Estimates

        x0 = sc.initial_controller_state
        prior = {"configured": Estimates(tuple(x0.vc_hat), tuple(x0.phi_hat)),
                 "truth": Estimates(tuple(sc.current_ned), tuple(sc.model.phi_u))
                 }[observer_prior]
    if n is None:
        res = run_observed(sc, source="water", seed=seed, duration_s=T, controller=ctrl)
    else:
        noise = SensorNoise(position_std_m=n["position_std_m"],
                            heading_std_rad=math.radians(n["heading_std_deg"]),
                            yaw_rate_std_rad_s=math.radians(n["yaw_rate_std_deg_s"]),
                            ground_velocity_std_m_s=n["ground_velocity_std_m_s"])
        floor = ObserverTuning()
        tuning = replace(
            floor, position_std_m=max(floor.position_std_m, n["position_std_m"]),
            ground_velocity_std_m_s=max(floor.ground_velocity_std_m_s,
                                        n["ground_velocity_std_m_s"]),
            heading_std_rad=max(floor.heading_std_rad, math.radians(n["heading_std_deg"])),
            yaw_rate_std_rad_s=max(floor.yaw_rate_std_rad_s,
                                   math.radians(n["yaw_rate_std_deg_s"])))
        res = run_observed(sc, source="observer", noise=noise, seed=seed, duration_s=T,
                           gnss=GnssModel(rate_hz=n["gnss_hz"], latency_s=n["gnss_latency_s"],
                                          quantised=True, origin=cfg.origin or DEFAULT_ORIGIN),
                           estimator=EstimatorSettings(tuning=tuning), controller=ctrl,
                           observer_prior=prior)
    if rows is not None:
        rows.extend(res.rows)
    return {"controller": controller, "scenario": scenario, "sensors": sensors, "seed": seed,
            **figures(res.rows)}


def figures(rows: list[dict], window_s: float = 100.0, settled_from_s: float = 300.0) -> dict:
    """RMS and max path error over the last ``window_s``, max after ``settled_from_s``
    (or half the run), convergence time below 0.1 m (None: never), the settling time
    into max(0.1 m, 2 × that RMS) (the objective's; T if never), saturated share."""
    from sim.metrics import CONVERGED_POS_ERR_M, time_to_converge

    t = [r["t"] for r in rows]
    err = [r["pos_err"] for r in rows]
    if not all(math.isfinite(e) for e in err):
        return {"rms_m": math.inf, "max_last_m": math.inf, "max_settled_m": math.inf,
                "t_conv_s": None, "t_settle_s": t[-1], "saturated": 1.0, "t_end_s": t[-1]}
    T = t[-1]
    late = [e for ti, e in zip(t, err, strict=True) if ti >= T - window_s - 1e-9]
    rms = math.sqrt(sum(e * e for e in late) / len(late))
    settled = [e for ti, e in zip(t, err, strict=True) if ti >= min(settled_from_s, T / 2)]
    band = max(CONVERGED_POS_ERR_M, 2.0 * rms)
    ts = time_to_converge(t, err, band)
    return {"rms_m": rms, "max_last_m": max(late), "max_settled_m": max(settled),
            "t_conv_s": time_to_converge(t, err, CONVERGED_POS_ERR_M),
            "t_settle_s": T if ts is None else ts,
            "saturated": sum(r["saturated"] for r in rows) / len(rows), "t_end_s": T}


def tuned_design(controller: str) -> dict:
    """The design in ``configs/tuned/<controller>.toml`` (the oracle: the adaptive one);
    the shipped design if the tuner has not written one."""
    path = TUNED_DIR / f"{DESIGN_OF[controller]}.toml"
    if not path.exists():
        return dict(SHIPPED[DESIGN_OF[controller]])
    return dict(tomllib.loads(path.read_text())["design"])
