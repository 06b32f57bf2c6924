"""Summary figures of a run, computed from its rows (pure: no files, no clock)."""

from __future__ import annotations

import math
from collections.abc import Sequence

CONVERGED_POS_ERR_M = 0.1
RMS_WINDOW_S = 100.0  # the "last 100 s" of the summary (the whole run if it is shorter)


def time_to_converge(t: Sequence[float], err: Sequence[float],
                     threshold: float = CONVERGED_POS_ERR_M) -> float | None:
    """First time after which ``err`` stays below ``threshold`` to the end; None if never."""
    if not err or not err[-1] < threshold:
        return None
    i = len(err) - 1
    while i > 0 and err[i - 1] < threshold:
        i -= 1
    return float(t[i])


def rms_last(t: Sequence[float], err: Sequence[float], window_s: float) -> float:
    """RMS of ``err`` over the samples with t ≥ t_end − window_s."""
    t_end = t[-1]
    sel = [e for ti, e in zip(t, err, strict=True) if ti >= t_end - window_s - 1e-9]
    return math.sqrt(sum(e * e for e in sel) / len(sel))


def summarize(rows: Sequence[dict], unknown_names: Sequence[str], *,
              current_ned: tuple[float, float] | None,
              phi_u_true: Sequence[float] | None) -> dict:
    """The summary.json figures (see README). Truth-dependent fields are None without it."""
    if not rows:
        raise ValueError("no rows to summarise")
    t = [r["t"] for r in rows]
    pos = [r["pos_err"] for r in rows]
    last = rows[-1]
    # a controller without estimates (a PID) has None in these columns: None here too
    vc_hat = ([last["vc_hat_n"], last["vc_hat_e"]] if last.get("vc_hat_n") is not None
              else None)
    phi_hat = ({n: last[f"phi_hat_{n}"] for n in unknown_names}
               if all(last.get(f"phi_hat_{n}") is not None for n in unknown_names)
               and vc_hat is not None else None)
    out: dict = {
        "duration_s": t[-1] - t[0],
        "final_pos_err_m": last["pos_err"],
        "final_heading_err_rad": last["heading_err"],
        "t_converge_s": time_to_converge(t, pos),
        "rms_pos_err_last_100s_m": rms_last(t, pos, RMS_WINDOW_S),
        "max_pos_err_last_100s_m": max(e for ti, e in zip(t, pos, strict=True)
                                       if ti >= t[-1] - RMS_WINDOW_S - 1e-9),
        # the window those two figures cover: 100 s, or the whole run if shorter
        "rms_window_s": min(RMS_WINDOW_S, t[-1] - t[0]),
        "vc_hat": vc_hat,
        "vc_err_m_s": None,
        "phi_hat": phi_hat,
        "phi_rel_err_pct": None,
        "V4_max_increase": None,
        "max_abs_tau": [max(abs(r[k]) for r in rows) for k in ("tau_u", "tau_v", "tau_r")],
        "saturated_fraction": sum(r.get("saturated") or 0.0 for r in rows) / len(rows),
        "control_effort": control_effort(rows),
    }
    if current_ned is not None and vc_hat is not None:
        out["vc_err_m_s"] = math.hypot(current_ned[0] - vc_hat[0], current_ned[1] - vc_hat[1])
    if phi_u_true is not None and phi_hat is not None:
        out["phi_rel_err_pct"] = {
            n: 100.0 * (true - phi_hat[n]) / true if true != 0.0 else None
            for n, true in zip(unknown_names, phi_u_true, strict=True)
        }
    V = [r.get("V4") for r in rows]
    if len(V) > 1 and all(v is not None for v in V):
        out["V4_max_increase"] = max(b - a for a, b in zip(V, V[1:], strict=False))
    return out


def control_effort(rows: Sequence[dict]) -> list[float]:
    """∫|τ_i| dt per axis by the trapezoid rule over the rows [N·s, N·s, N·m·s]."""
    out = []
    for k in ("tau_u", "tau_v", "tau_r"):
        acc = 0.0
        for a, b in zip(rows, rows[1:], strict=False):
            acc += 0.5 * (abs(a[k]) + abs(b[k])) * (b["t"] - a["t"])
        out.append(acc)
    return out
