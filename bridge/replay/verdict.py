"""The ``replay --check`` verdict: did the replay reproduce the recorded setpoints?

Pure: the replay's comparison (:meth:`bridge.replay.player.ReplayResult.comparison`) in, an
exit status and the lines to print out. A log holds no record of which controller flew
it; a replay with another controller is compared all the same, and a difference is
reported as what it then is: a different controller, not a broken decode path.
"""

from __future__ import annotations


def _tau(first: dict, side: str) -> str:
    """One side of the first difference: tau in N, N, N m, then the message's own fields."""
    tau = first.get(f"tau_{side}")
    fields = f"message fields {first[side]}"
    if tau is None:
        return fields
    return "tau (" + ", ".join(f"{x:.4g}" for x in tau) + f") N, N, N m ({fields})"


def recorded_config_hint(summary: dict | None, config: str, overrides) -> str | None:
    """A line naming the config a log was recorded with (its run's summary), if it is not
    the one replayed (another file, or other --set overrides); None otherwise."""
    import os

    if not summary or not isinstance(summary.get("config"), str):
        return None
    rec, rec_sets = summary["config"], list(summary.get("overrides") or [])
    same_file = (os.path.exists(rec) and os.path.exists(config)
                 and os.path.samefile(rec, config)) or rec == config
    if same_file and rec_sets == list(overrides):
        return None
    def said(path, sets):
        return path + "".join(f" --set {s}" for s in sets)
    return (f"vesselguide replay: the log was recorded with {said(rec, rec_sets)} (its run's "
            f"summary), replayed with {said(config, overrides)}: replay with the recording's "
            "config to check the decode path")


def check_verdict(cmp: dict, controller: str | None = None,
                  config_controller: str | None = None) -> tuple[int, list[str], list[str]]:
    """(exit status, lines for stdout, lines for stderr) of ``replay --check``.

    ``controller`` is the controller the replay ran; ``config_controller`` the config's
    ``[controller] type`` (the one a bridge started from that config flies)."""
    if not cmp["steps_recorded"]:
        return 1, [], ["vesselguide replay: --check: no recorded setpoints in the log"]
    other = controller is not None and config_controller is not None and (
        controller != config_controller)
    if cmp["steps_differing"] or cmp["steps_compared"] < cmp["steps_recorded"]:
        first = cmp["first_difference"]
        where = (f"first at t = {first['t_s']:.3f} s: computed {_tau(first, 'computed')}, "
                 f"recorded {_tau(first, 'recorded')}" if first else
                 f"{cmp['steps_recorded'] - cmp['steps_compared']} recorded steps were "
                 "not reproduced")
        err = [f"vesselguide replay: --check failed: {where}"]
        if other:
            err.append(f"vesselguide replay: --check compares with the recording, but this "
                       f"replay ran controller {controller} (--controller) and the config's "
                       f"is {config_controller}: setpoints of another controller differ by "
                       "design; --check applies to a replay with the recording's controller")
        return 1, [], err
    return 0, [f"check: all {cmp['steps_compared']} recorded setpoints reproduced exactly"], []
