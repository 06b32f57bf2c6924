"""Controller state checkpoints: (γ, γ̇, v̂_c, φ̂) written atomically, read back on restart.

So that a bridge killed mid-run (SIGKILL, power loss) and started again keeps what it
had learnt of the current and the damping instead of starting 30 % off again. The file
is JSON, replaced atomically (temporary file, fsync, rename): a reader sees the old
checkpoint or the new one, never half of one.
"""

from __future__ import annotations

import json
import math
import time

from controller.adaptive import ControllerState

from .output import write_json

VERSION = 1


class CheckpointError(Exception):
    """A checkpoint that exists but cannot be used (one line)."""


def save(path: str, state: ControllerState, unknown_names, t_us: int,
         wall_s: float | None = None) -> None:
    write_json(path, {
        "version": VERSION, "unknown_names": list(unknown_names),
        "gamma": state.gamma, "gamma_dot": state.gamma_dot,
        "vc_hat": list(state.vc_hat), "phi_hat": list(state.phi_hat),
        # ξ, χ (the anti-windup filter) are transients: they restart at zero
        "vehicle_time_us": t_us, "written_unix_s": time.time() if wall_s is None else wall_s,
    })


def load(path: str, unknown_names) -> tuple[ControllerState, float]:
    """(state, age in seconds). Raises FileNotFoundError if absent, CheckpointError if
    unusable (other terms, non-finite numbers, not JSON)."""
    try:
        with open(path, encoding="utf-8") as fh:
            d = json.load(fh)
    except FileNotFoundError:
        raise
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path}: unreadable: {exc}") from None
    try:
        if d["version"] != VERSION:
            raise CheckpointError(f"checkpoint {path}: version {d['version']} not {VERSION}")
        if list(d["unknown_names"]) != list(unknown_names):
            raise CheckpointError(f"checkpoint {path}: estimates of {d['unknown_names']}, "
                                  f"the config estimates {list(unknown_names)}")
        nums = [d["gamma"], d["gamma_dot"], *d["vc_hat"], *d["phi_hat"], *(0.0,) * 6]
        if len(d["vc_hat"]) != 2 or len(d["phi_hat"]) != len(unknown_names) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in nums):
            raise CheckpointError(f"checkpoint {path}: missing or non-finite numbers")
        state = ControllerState.from_sequence(nums)
        age = max(0.0, time.time() - float(d.get("written_unix_s", time.time())))
    except (KeyError, TypeError) as exc:
        raise CheckpointError(f"checkpoint {path}: malformed ({exc})") from None
    return state, age
