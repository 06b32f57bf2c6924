"""The fair loop with an autopilot's mixer between the law and the plant:
``python -m benchmarks.mixer_mismatch [--mixer vectored|omni] [--region box|vectored|omni]
[--design tuned|paper] [--sensors rtk|none] [--far]``.

Why the fair-tuned designs diverge through the firmware while they converge in process
(docs/status.md): the firmware's mixer clamps each motor (ArduSub's vectored frame: no
motor saturates only while |forward| + |lateral| + |yaw| ≤ 1 of the normalised inputs),
so a saturated combined wrench reaches the vessel distorted, while the bridge's law
(its anti-windup) and its observer (the velocity source without a DVL) are told the
per-axis clipped wrench. Here the plant applies ``sim.thrusters.vectored_mix`` of the
normalised command through the default thruster layout (what the firmware and the
bundled JSON plant do) and everything else is :func:`benchmarks.fair.run`; ``--ideal``
applies the per-axis clip instead (the fair loop as it is). ``--mixer omni`` puts
ArduRover's MANUAL chain on its OmniX frame in the plant instead (``sim.thrusters.
omnix_manual_mix`` through the thrusters of configs/rover-omni-bundled.toml: the mode scales
throttle + steering back, then output_omni every motor by the largest; the same full
scales, 600 N, 600 N, 60 N·m). Prints the figures of one run. Nothing imports this module.
"""

from __future__ import annotations

import argparse
import sys

from sim.wire.codecs import MIXER_REGIONS

from . import fair


def run(design: str, sensors: str, far: bool, ideal: bool, duration_s: float,
        region: str = "box", mixer: str = "vectored") -> dict:
    import sim.observed as observed_module
    import sim.plant as plant_module
    from sim.thrusters import DEFAULT_LAYOUT, omnix_manual_mix, pilot_full_scale, vectored_mix
    from sim.wire.codecs import into_mixer_region

    full = pilot_full_scale(DEFAULT_LAYOUT)
    if mixer == "omni":
        from pathlib import Path

        from sim.config import load
        from sim.thrusters import from_config

        layout = from_config(load(Path(__file__).resolve().parents[1] / "configs"
                                  / "rover-omni-bundled.toml"))

        def pulses(u):  # surge → throttle, yaw → steering, sway → lateral
            return omnix_manual_mix(u[0], u[2], u[1])
    else:
        layout = DEFAULT_LAYOUT

        def pulses(u):
            return vectored_mix(*u)
    original = plant_module.Plant.rk4_step
    cache: dict = {}

    def mixed(self, xp, tau, dt, t):
        key = tuple(tau)
        if key not in cache:
            if len(cache) > 10_000:
                cache.clear()
            u = [max(-1.0, min(1.0, tau[i] / full[i])) for i in range(3)]
            cache[key] = layout.wrench(pulses(u) + [1500] * 16)
        return original(self, xp, cache[key], dt, t)

    d = fair.tuned_design("adaptive") if design == "tuned" else dict(fair.SHIPPED["adaptive"])
    start = ("initial.x_m=41.0", "initial.y_m=-41.0") if far else ()
    saturate = observed_module.saturate

    def into_region(tau, tau_max):  # the bridge's [bridge] mixer_region, on the mixer's scale
        clipped, sat = saturate(tau, tau_max)
        n = tuple(max(-1.0, min(1.0, clipped[i] / full[i])) for i in range(3))
        n, scaled = into_mixer_region(n, region)
        return tuple(n[i] * full[i] for i in range(3)), sat or scaled

    if not ideal:
        plant_module.Plant.rk4_step = mixed
    if region != "box":
        observed_module.saturate = into_region
    try:
        return fair.run("adaptive", d, "paper", sensors, duration_s=duration_s,
                        scenario_overrides=start)
    finally:
        plant_module.Plant.rk4_step = original
        observed_module.saturate = saturate


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.mixer_mismatch",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--design", choices=("tuned", "paper"), default="tuned")
    ap.add_argument("--sensors", choices=tuple(fair.SENSORS), default="rtk")
    ap.add_argument("--far", action="store_true",
                    help="start where the firmware run armed (41, -41) m, not the paper's")
    ap.add_argument("--ideal", action="store_true", help="the per-axis clip (no mixer)")
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--mixer", choices=("vectored", "omni"), default="vectored",
                    help="the plant's mixer: ArduSub's vectored frame, or ArduRover's MANUAL "
                         "on its OmniX frame")
    ap.add_argument("--region", choices=MIXER_REGIONS, default="box",
                    help="the command brought into the mixer's linear region first "
                         "([bridge] mixer_region)")
    a = ap.parse_args(argv)
    f = run(a.design, a.sensors, a.far, a.ideal, a.duration, a.region, a.mixer)
    print(f"{'per-axis clip' if a.ideal else a.mixer + ' mixer'}, region {a.region}, "
          f"{a.design} design, "
          f"{a.sensors} sensors, {'far' if a.far else 'paper'} start, {a.duration:g} s: "
          f"RMS last 100 s {f['rms_m']:.4g} m, converged below 0.1 m from "
          f"{f['t_conv_s']} s, saturated {100 * f['saturated']:.1f} % of steps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
