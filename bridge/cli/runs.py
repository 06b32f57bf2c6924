"""Runs behind the command line: config loading with ``--controller``, and ``sim``.

Kept out of the parsers (:mod:`bridge.cli.main` and the ``*_cmds`` modules) so that other
tools can call :func:`run_sim` and :func:`load_config` without the parser.
"""

from __future__ import annotations

import math
from dataclasses import replace

from controller.registry import names as controller_names
from controller.registry import refusal as controller_refusal
from sim import config as config_mod


class UsageError(Exception):
    """Bad arguments or inputs, reported as one line with exit status 2."""


def with_controller(cfg, controller: str | None):
    """``cfg`` with ``--controller NAME`` over its ``[controller] type`` (None: as is)."""
    if controller is None:
        return cfg
    if controller not in controller_names():
        raise UsageError(f"--controller {controller}: unknown controller; one of "
                         f"{', '.join(controller_names())}")
    why = controller_refusal(controller, cfg.scenario.model)
    if why:
        raise UsageError(f"--controller {controller}: {cfg.source}: {why}")
    return replace(cfg, scenario=replace(cfg.scenario, controller_type=controller))


def load_config(path: str, sets=(), controller: str | None = None):
    try:
        cfg = config_mod.load(path, overrides=sets)
    except config_mod.ConfigError as exc:
        raise UsageError(str(exc)) from None
    return with_controller(cfg, controller)


def run_sim(*, config_path: str, mode: str = "sampled", duration_s: float | None = None,
            sample_period_s: float | None = None, velocity_source: str | None = None,
            overrides=(), controller: str | None = None
            ) -> tuple[list[str], list[dict], dict]:
    """Run a scenario in process; return (columns, rows, summary).

    ``controller``: a name of ``controller.registry`` (default the config's
    ``[controller] type``). Every controller gives the same columns and summary keys."""
    from sim.metrics import summarize
    from sim.runner import Mode, run

    cfg = load_config(config_path, overrides, controller)
    sc = cfg.scenario
    name = sc.controller_type
    try:
        if velocity_source is None:
            res = run(sc, mode=Mode(mode), duration_s=duration_s,
                      sample_period_s=sample_period_s)
        else:
            if mode != "sampled":
                raise UsageError("--velocity-source needs --mode sampled")
            res = _run_through_sensors(cfg, velocity_source, duration_s, sample_period_s)
    except ValueError as exc:
        raise UsageError(f"{config_path}: {exc}") from None
    vc_true = sc.plant.current_at(res.rows[-1]["t"]) if res.rows else sc.current_ned
    summary = summarize(res.rows, sc.model.unknown_names, current_ned=vc_true,
                        phi_u_true=sc.phi_u_true)
    summary.update(mode=mode, wall_s=res.wall_s, control_rate_hz=sc.control_rate_hz,
                   plant_rate_hz=sc.plant_rate_hz, config=config_path,
                   overrides=list(overrides), controller=name)
    est = getattr(res, "estimator", None)
    if velocity_source is not None:
        summary["velocity_source"] = velocity_source
    if est is not None:
        summary["observer"] = est.counters()
        last = res.rows[-1]
        if last.get("obs_vc_n") is not None:
            summary["observer"]["vc_err_m_s"] = math.hypot(last["obs_vc_n"] - vc_true[0],
                                                           last["obs_vc_e"] - vc_true[1])
    return list(res.columns), res.rows, summary


def _run_through_sensors(cfg, source: str, duration_s, sample_period_s):
    """sim.observed with the config's [plant] sensors and GNSS, [observer] and [bridge]."""
    from bridge.core.bridge import PositionSource
    from sim.config import DEFAULT_ORIGIN
    from sim.estimation import estimator_settings
    from sim.observed import GnssModel, run_observed
    from sim.plant_config import plant_settings

    try:
        ps = plant_settings(cfg)
        bs = _bridge_settings_of(cfg)
        est = estimator_settings(cfg)
    except config_mod.ConfigError as exc:
        raise UsageError(str(exc)) from None
    sc = cfg.scenario
    gnss = GnssModel(rate_hz=ps.gnss_hz or sc.control_rate_hz, latency_s=ps.gnss_latency_s,
                     quantised=bs.position_source is PositionSource.GLOBAL,
                     origin=cfg.origin or DEFAULT_ORIGIN)
    return run_observed(sc, source=source, noise=ps.noise, gnss=gnss, estimator=est,
                        seed=ps.seed, duration_s=duration_s, sample_period_s=sample_period_s,
                        controller=sc.controller_type)


def _bridge_settings_of(cfg):
    from bridge.core.settings import bridge_settings

    return bridge_settings(cfg)


