"""Running one chunk of a campaign (in a worker): :func:`run_chunk`.

The runs of a controller with a vectorised form (:mod:`controller.registry`) that
:mod:`sim.batch` supports go through it, grouped by structure; the others, and a batch
that fails, through the scalar runner, one run at a time. Pure and deterministic.
"""

from __future__ import annotations

import math

import numpy as np

from controller.registry import entry
from sim import config as config_mod


def flat_summary(summary: dict) -> dict:
    """sim.metrics.summarize's figures as flat columns (the table's metric columns)."""
    out = {k: summary.get(k) for k in ("duration_s", "final_pos_err_m", "final_heading_err_rad",
                                       "t_converge_s", "rms_pos_err_last_100s_m",
                                       "max_pos_err_last_100s_m", "vc_err_m_s",
                                       "saturated_fraction")}
    if summary.get("vc_hat") is not None:
        out["vc_hat_n_m_s"], out["vc_hat_e_m_s"] = summary["vc_hat"]
    tau = summary["max_abs_tau"]
    out["max_abs_tau_u_N"], out["max_abs_tau_v_N"], out["max_abs_tau_r_N_m"] = tau
    eff = summary["control_effort"]
    out["effort_u_N_s"], out["effort_v_N_s"], out["effort_r_N_m_s"] = eff
    for n, v in (summary.get("phi_hat") or {}).items():
        out[f"phi_hat_{n}"] = v
    for n, v in (summary.get("phi_rel_err_pct") or {}).items():
        out[f"phi_rel_err_pct_{n}"] = v
    return out


def _scalar_metrics(scenario, controller: str, duration_s) -> dict:
    if not entry(controller).vectorised:
        from sim.runner import controller_summary

        rows, summary = controller_summary(scenario, controller, duration_s)
        out = flat_summary(summary)
    else:  # a variant of the adaptive law: the scenario's overrides realise it
        from sim.metrics import summarize
        from sim.runner import Mode, run

        rows = run(scenario, mode=Mode.SAMPLED, duration_s=duration_s, truth_known=False).rows
        out = flat_summary(summarize(rows, scenario.model.unknown_names,
                                     current_ned=scenario.plant.current_at(rows[-1]["t"]),
                                     phi_u_true=scenario.phi_u_true))
    out["max_pos_err_m"] = max(r["pos_err"] for r in rows)
    return out


def _finite_or_none(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def run_chunk(task: dict) -> list[dict]:
    """Run one chunk: ``task`` = base text and path, duration, threshold, runs (dicts).

    Pure and deterministic (no clock in the results): whichever process runs a chunk,
    it returns the same records. Never raises for a run: failures become records.
    """
    from sim.batch import Batch, structure_key, supported

    base_text, base_path = task["base_text"], task["base_path"]
    dur, div = task["duration_s"], task["diverged_pos_err_m"]
    records: dict[int, dict] = {}
    groups: dict[tuple, list] = {}
    for r in task["runs"]:
        rec = {"run_id": r["run_id"], "status": "ok", "error": None, "engine": None}
        records[r["run_id"]] = rec
        try:
            sc = config_mod.loads(base_text, source=base_path,
                                  overrides=r["overrides"]).scenario
        except (config_mod.ConfigError, ValueError) as exc:
            rec.update(status="failed", error=str(exc))
            continue
        rec["current_north_m_s"], rec["current_east_m_s"] = sc.current_ned
        if supported(sc, r["controller"]) is None:  # a vectorised form, a scenario it runs
            groups.setdefault(structure_key(sc, dur), []).append((rec, sc, r))
        else:
            _run_scalar(rec, sc, r["controller"], dur, div)
    for members in groups.values():
        try:
            res = Batch([sc for _, sc, _ in members], dur,
                        [r["controller"] for _, _, r in members]).run(diverged_pos_err_m=div)
        except Exception as exc:  # noqa: BLE001  correctness first: fall back, per run
            for rec, sc, r in members:
                rec["batch_error"] = f"{type(exc).__name__}: {exc}"
                _run_scalar(rec, sc, r["controller"], dur, div)
            continue
        for i, (rec, _sc, _r) in enumerate(members):
            rec["engine"] = "batch"
            for k, v in res.metrics.items():
                if k == "diverged":
                    rec[k] = bool(v[i])
                else:
                    rec[k] = _finite_or_none(v[i])
    return [records[r["run_id"]] for r in task["runs"]]


def _run_scalar(rec, sc, controller, dur, div) -> None:
    rec["engine"] = "scalar"
    try:
        with np.errstate(all="ignore"):
            m = _scalar_metrics(sc, controller, dur)
    except (ValueError, OverflowError, ZeroDivisionError, ArithmeticError) as exc:
        # a run that blows up (e.g. math.cos of an infinite heading) has diverged
        rec.update(diverged=True, error=f"{type(exc).__name__}: {exc}")
        return
    except Exception as exc:  # noqa: BLE001  a failing run never stops the rest
        rec.update(status="failed", error=f"{type(exc).__name__}: {exc}")
        return
    rec.update({k: _finite_or_none(v) for k, v in m.items()})
    e = m["max_pos_err_m"]  # over the whole run, as the batch engine checks it
    rec["diverged"] = not (math.isfinite(m["final_pos_err_m"]) and e <= div)
