"""Controller state checkpoints: (γ, γ̇, v̂_c, φ̂) written atomically, read back on restart.

So that a bridge killed mid-run (SIGKILL, power loss) and started again keeps what it
had learnt of the current and the damping instead of starting 30 % off again. The file
is JSON, replaced atomically (``sim.output.atomic_write``: temporary file, fsync, rename):
a reader sees the old checkpoint or the new one, never half of one.

Version 2 adds the observer's state (``"observer"``, see ``controller.observer``) when the
bridge runs the observer velocity source; version-1 files (no observer) still load.
Version 2 files also name the controller (``"controller"``, see ``controller.registry``)
and hold its state as named fields (``"state"``); a checkpoint of another controller is
refused (one line). A file without a name (older ones) is the adaptive controller's.
"""

from __future__ import annotations

import json
import math
import time

from controller.adaptive import ControllerState
from controller.interface import named
from controller.observer import ObserverSnapshot
from sim.output import write_json

VERSION = 2
READABLE = (1, 2)
ADAPTIVE_KINDS = ("adaptive", "oracle")  # the (γ, γ̇, v̂_c, φ̂) layout of versions 1, 2


class CheckpointError(Exception):
    """A checkpoint that exists but cannot be used (one line)."""


def save(path: str, state, unknown_names, t_us: int,
         wall_s: float | None = None, observer: ObserverSnapshot | None = None,
         controller=None) -> None:
    """``controller``: the :class:`controller.interface.Controller` whose ``state`` this
    is (None: the adaptive controller's ControllerState)."""
    extra = {} if observer is None else {"observer": observer.as_dict()}
    name = "adaptive" if controller is None else controller.name
    if controller is not None:
        extra["state"] = named(controller, state)
    est = controller.estimates(state) if controller is not None else state
    if est is not None:  # the layout of versions 1 and 2, kept for readers of it
        extra.update(vc_hat=list(est.vc_hat), phi_hat=list(est.phi_hat))
    write_json(path, {**extra,
        "version": VERSION, "controller": name, "unknown_names": list(unknown_names),
        "gamma": state.gamma, "gamma_dot": state.gamma_dot,
        # ξ, χ (the anti-windup filter) are transients: they restart at zero
        "vehicle_time_us": t_us, "written_unix_s": time.time() if wall_s is None else wall_s,
    })


def load(path: str, unknown_names, controller=None) -> tuple[ControllerState, float]:
    """(state, age in seconds). Raises FileNotFoundError if absent, CheckpointError if
    unusable (another controller's, other terms, non-finite numbers, not JSON)."""
    state, age, _ = load_all(path, unknown_names, controller)
    return state, age


def load_all(path: str, unknown_names, controller=None
             ) -> tuple[ControllerState, float, ObserverSnapshot | None]:
    """(state, age in seconds, observer state or None); errors as :func:`load`.
    ``controller``: the Controller that will run (None: the adaptive one)."""
    try:
        with open(path, encoding="utf-8") as fh:
            d = json.load(fh)
    except FileNotFoundError:
        raise
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path}: unreadable: {exc}") from None
    try:
        if d["version"] not in READABLE:
            raise CheckpointError(f"checkpoint {path}: version {d['version']}, this bridge "
                                  f"reads versions {', '.join(map(str, READABLE))}")
        want = "adaptive" if controller is None else controller.name
        have = d.get("controller", "adaptive")
        if have != want:
            raise CheckpointError(f"checkpoint {path}: the state of controller {have}, this "
                                  f"bridge runs controller {want}")
        if list(d["unknown_names"]) != list(unknown_names):
            raise CheckpointError(f"checkpoint {path}: estimates of {d['unknown_names']}, "
                                  f"the config estimates {list(unknown_names)}")
        if want in ADAPTIVE_KINDS:
            nums = [d["gamma"], d["gamma_dot"], *d["vc_hat"], *d["phi_hat"], *(0.0,) * 6]
            ok = len(d["vc_hat"]) == 2 and len(d["phi_hat"]) == len(unknown_names)
            # a law with a current observer: its η̂, b̂ (named fields after the filter)
            extra = [] if controller is None else \
                [f.name for f in controller.state_fields[len(nums):]]
            if extra and not all(n in d.get("state", {}) for n in extra):
                raise CheckpointError(f"checkpoint {path}: no current-observer state "
                                      f"({', '.join(extra)}); this bridge's law has one")
            nums += [d["state"][n] for n in extra]
        else:
            nums = [d["state"][f.name] for f in controller.state_fields]
            ok = True
        if not ok or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in nums):
            raise CheckpointError(f"checkpoint {path}: missing or non-finite numbers")
        state = (ControllerState.from_sequence(nums, bool(extra)) if want in ADAPTIVE_KINDS
                 else controller.unflatten(nums))
        age = max(0.0, time.time() - float(d.get("written_unix_s", time.time())))
        snap = None
        if d.get("observer") is not None:
            try:
                snap = ObserverSnapshot.from_dict(d["observer"], len(unknown_names))
            except ValueError as exc:
                raise CheckpointError(f"checkpoint {path}: {exc}") from None
    except (KeyError, TypeError) as exc:
        raise CheckpointError(f"checkpoint {path}: malformed ({exc})") from None
    return state, age, snap
