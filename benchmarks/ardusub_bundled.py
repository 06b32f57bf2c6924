"""The paper's scenario through real ArduSub SITL firmware, the bundled vessel as its JSON
physics (`vesselguide sitl configs/ardusub-bundled.toml --autopilot ardusub --physics
bundled`), at each --speedup asked; prints the issue's targets per run:

    converged below 0.1 m, RMS over the last 100 s ≤ 0.05 m, v̂_c within 0.02 m/s,

with the wall time, and the EKF's own errors against the plant's truth (what the bridge
is given to work with). Needs the firmware ($VESSELGUIDE_ARDUPILOT_DIR, default
../shared/ardupilot-sitl); one run after another (two cores).

    python -m benchmarks.ardusub_bundled [--duration 600] [--speedup 50 10] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "ardusub-bundled.toml"
TARGETS = {"rms_last_100s_m": 0.05, "converge_below_m": 0.1, "vc_err_m_s": 0.02}


def ekf_errors(work: Path, tlog: Path, origin, current) -> dict:
    """RMS of the EKF's GLOBAL_POSITION_INT (position, ground velocity) and ATTITUDE yaw
    against the plant's truth (truth-plant.csv), over the run (firmware time = plant time)."""
    import numpy as np

    from sim.output import read_csv
    from sim.wire.geodesy import ned_from_geodetic
    from sim.wire.mav import mavutil

    rows = read_csv(work / "truth-plant.csv").rows
    if len(rows) < 10:
        return {}
    tf = np.array([r["t_fw"] for r in rows])
    X = np.array([[r[k] for k in ("x", "y", "psi", "u_r", "v_r")] for r in rows])
    log = mavutil.mavlink_connection(str(tlog))
    G, A = [], []
    while (m := log.recv_match()) is not None:
        if m.get_srcSystem() != 1:
            continue
        if m.get_type() == "GLOBAL_POSITION_INT" and m.lat != 0:
            n, e = ned_from_geodetic(m.lat / 1e7, m.lon / 1e7, *origin)
            G.append((m.time_boot_ms / 1e3, n, e, m.vx / 100, m.vy / 100))
        elif m.get_type() == "ATTITUDE":
            A.append((m.time_boot_ms / 1e3, m.yaw))
    G, A = np.array(G), np.array(A)
    out = {}
    if len(G):
        t = G[:, 0]
        k = (t > tf[0] + 5) & (t < tf[-1])
        x, y, psi, u, v = (np.interp(t[k], tf, X[:, i]) for i in range(5))
        vc = current  # ground velocity from the truth: R ν_r + v_c
        vn = np.cos(psi) * u - np.sin(psi) * v + vc[0]
        ve = np.sin(psi) * u + np.cos(psi) * v + vc[1]
        out["ekf_pos_rms_m"] = float(np.sqrt(np.mean((G[k, 1] - x) ** 2 + (G[k, 2] - y) ** 2)))
        out["ekf_vel_rms_m_s"] = float(np.sqrt(np.mean((G[k, 3] - vn) ** 2
                                                       + (G[k, 4] - ve) ** 2)))
        out["ekf_vel_bias_m_s"] = [float(np.mean(G[k, 3] - vn)), float(np.mean(G[k, 4] - ve))]
    if len(A):
        t = A[:, 0]
        k = (t > tf[0] + 5) & (t < tf[-1])
        e = np.angle(np.exp(1j * (A[k, 1] - np.interp(t[k], tf, X[:, 2]))))
        out["ekf_yaw_rms_deg"] = float(np.degrees(np.sqrt(np.mean(e ** 2))))
    return out


def one_run(duration_s: float, speedup: float, keep: Path | None) -> dict:
    from bridge.sitl.firmware import default_dir, run_firmware_sitl
    from sim.config import DEFAULT_ORIGIN, load
    from sim.metrics import summarize

    cfg = load(CONFIG)
    sc = cfg.scenario
    work = keep or Path(tempfile.mkdtemp(prefix="vg-bench-fw-"))
    tlog = work / "run.tlog"
    res = run_firmware_sitl(config=cfg, config_path=str(CONFIG), autopilot="ardusub",
                            ardupilot_dir=default_dir(), physics="bundled",
                            duration_s=duration_s, speedup=speedup, tlog_path=str(tlog),
                            work_dir=str(work), log=lambda line: None)
    s = summarize(res.rows, sc.model.unknown_names, current_ned=sc.current_ned,
                  phi_u_true=sc.phi_u_true)
    out = {"speedup": speedup, "duration_s": s["duration_s"], "wall_s": round(res.wall_s, 1),
           "sim_per_wall": round(s["duration_s"] / res.wall_s, 2),
           "rms_last_100s_m": s["rms_pos_err_last_100s_m"],
           "final_pos_err_m": s["final_pos_err_m"], "t_converge_s": s["t_converge_s"],
           "vc_hat": s["vc_hat"], "vc_err_m_s": s["vc_err_m_s"],
           "max_abs_tau": s["max_abs_tau"], "saturated_fraction": s["saturated_fraction"]}
    out.update(ekf_errors(work, tlog, cfg.origin or DEFAULT_ORIGIN, sc.current_ned))
    out["met"] = {
        "converged_below_0.1_m": out["t_converge_s"] is not None,
        "rms_last_100s_le_0.05_m": out["rms_last_100s_m"] <= TARGETS["rms_last_100s_m"],
        "vc_within_0.02_m_s": out["vc_err_m_s"] <= TARGETS["vc_err_m_s"]}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--speedup", type=float, nargs="+", default=[50.0])
    ap.add_argument("--json", metavar="OUT", help="also write the figures here")
    ap.add_argument("--keep", metavar="DIR", help="keep each run's work dir under DIR")
    args = ap.parse_args(argv)
    from bridge.sitl.firmware import default_dir
    b = default_dir() / "bin" / "ardusub"
    if not (b.is_file() and os.access(b, os.X_OK)):
        print(f"no ArduSub SITL firmware at {b}: nothing to measure", file=sys.stderr)
        return 2
    results = []
    for f in args.speedup:
        keep = Path(args.keep) / f"speedup-{f:g}" if args.keep else None
        if keep:
            keep.mkdir(parents=True, exist_ok=True)
        r = one_run(args.duration, f, keep)
        r["load_avg"] = os.getloadavg()
        results.append(r)
        conv = "never" if r["t_converge_s"] is None else f"{r['t_converge_s']:.0f} s"
        print(f"speedup {f:g}: {r['duration_s']:.0f} s in {r['wall_s']:.1f} s wall "
              f"({r['sim_per_wall']:.1f}x); converged (< 0.1 m) {conv}; RMS last 100 s "
              f"{r['rms_last_100s_m']:.3f} m (target 0.05); final {r['final_pos_err_m']:.3f} m;"
              f" v_c error {r['vc_err_m_s']:.3f} m/s (target 0.02); EKF: position "
              f"{r.get('ekf_pos_rms_m', math.nan):.3f} m, ground velocity "
              f"{r.get('ekf_vel_rms_m_s', math.nan):.3f} m/s, yaw "
              f"{r.get('ekf_yaw_rms_deg', math.nan):.2f} deg RMS", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
