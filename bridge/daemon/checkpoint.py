"""Controller state checkpoints: the controller's whole state, written atomically, read back.

So that a bridge killed mid-run (SIGKILL, power loss) and started again keeps what it
had learnt of the current and the damping instead of starting 30 % off again. The file
is JSON, replaced atomically (``sim.output.atomic_write``: temporary file, fsync, rename):
a reader sees the old checkpoint or the new one, never half of one.

Version 2 adds the observer's state (``"observer"``, see ``controller.observer``) when the
bridge runs the observer velocity source; version-1 files (no observer) still load.
Version 2 files also name the controller (``"controller"``, see ``controller.registry``)
and hold its state as named fields (``"state"``); a checkpoint of another controller is
refused (one line). A file without a name (older ones) is the adaptive controller's.

Version 3 restores the whole controller state: for the adaptive laws the anti-windup
filter (ξ, χ) comes back from the named fields too (versions 1 and 2 restart it at zero),
and ``"bridge"`` holds what of the core's own state the next step depends on (see
:func:`capture`): the local origin learnt from the vehicle's first fix (a bridge resumed
without it would take the vessel's position *now* as the origin and shift the path under
it), the setpoint quantiser's error-feedback residual, and the last step's time and
measurement, so that the resumed bridge's first step advances the state from the
checkpointed step exactly as the uninterrupted bridge did (across a gap longer than
``max_gap_s`` it holds the state instead, as after any gap). Older files load as before.
"""

from __future__ import annotations

import json
import math
import time
from typing import NamedTuple

from controller.adaptive import ControllerState, Measurement
from controller.interface import named
from controller.observer import ObserverSnapshot
from sim.output import atomic_write

VERSION = 3
READABLE = (1, 2, 3)
ADAPTIVE_KINDS = ("adaptive", "oracle")  # the (γ, γ̇, v̂_c, φ̂) layout of versions 1, 2


class CheckpointError(Exception):
    """A checkpoint that exists but cannot be used (one line)."""


class Resumed(NamedTuple):
    """What a checkpoint gives back: the controller state, its age [s], the observer's
    state (or None) and the core's own (``"bridge"``: {} for files before version 3)."""

    state: object
    age_s: float
    observer: ObserverSnapshot | None
    bridge: dict


def capture(core) -> dict:
    """The core's own state the next step depends on (the ``bridge`` argument of
    :func:`save`): the origin in force ([lat, lon] or None) and the quantiser's
    error-feedback residual. Taken on the control thread."""
    origin = core.assembler.origin
    out = {"origin": None if origin is None else [float(origin[0]), float(origin[1])],
           "feedback_residual": [float(v) for v in core.control.quant_residual]}
    c, rec = core.control, core.last_record
    if c.prev is not None and rec is not None and c.t_last == rec.t_us:
        meas = c.prev[0]  # the step's measurement, held until the next step (the lazy advance)
        out.update(step_t_us=int(c.t_last),
                   step_measurement=[float(v) for v in (*meas.eta, *meas.nu_r)])
    return out


def restore(core, bridge: dict, log=lambda line: None) -> None:
    """Put :func:`capture`'s part back into a fresh core: the origin only when the
    configuration gives none (a configured origin wins), the residual as it was."""
    origin = bridge.get("origin")
    if origin is not None and core.s.origin is None:
        core.assembler.origin = (origin[0], origin[1])
        log(f"origin {origin[0]:.7f}, {origin[1]:.7f} from the checkpoint (the first fix "
            "of the run before)")
    res = bridge.get("feedback_residual")
    if res is not None:
        core.control.quant_residual = tuple(res)
    if "step_t_us" in bridge:  # the first step advances from the checkpointed one (or holds
        core.control.t_last = bridge["step_t_us"]  # across a gap > max_gap_s, as any gap)
        m = bridge["step_measurement"]
        core.control.prev = (Measurement(tuple(m[:3]), tuple(m[3:])), None)


def save(path: str, state, unknown_names, t_us: int,
         wall_s: float | None = None, observer: ObserverSnapshot | None = None,
         controller=None, bridge: dict | None = None) -> None:
    """``controller``: the :class:`controller.interface.Controller` whose ``state`` this
    is (None: the adaptive controller's ControllerState); ``bridge``: :func:`capture`'s."""
    extra = {} if observer is None else {"observer": observer.as_dict()}
    if bridge is not None:
        extra["bridge"] = bridge
    name = "adaptive" if controller is None else controller.name
    if controller is not None:
        extra["state"] = named(controller, state)
    elif isinstance(state, ControllerState):
        extra["state"] = dict(zip(_adaptive_names(unknown_names, bool(state.obs)),
                                  state.as_tuple(), strict=True))
    est = controller.estimates(state) if controller is not None else state
    if est is not None:  # the layout of versions 1 and 2, kept for readers of it
        extra.update(vc_hat=list(est.vc_hat), phi_hat=list(est.phi_hat))
    # one C-encoded string, one write (json.dump's chunked Python encoder held the
    # interpreter for milliseconds on the writer thread)
    atomic_write(path, json.dumps({**extra,
        "version": VERSION, "controller": name, "unknown_names": list(unknown_names),
        "gamma": state.gamma, "gamma_dot": state.gamma_dot,
        "vehicle_time_us": t_us, "written_unix_s": time.time() if wall_s is None else wall_s,
    }))


def load(path: str, unknown_names, controller=None) -> tuple[ControllerState, float]:
    """(state, age in seconds). Raises FileNotFoundError if absent, CheckpointError if
    unusable (another controller's, other terms, non-finite numbers, not JSON)."""
    r = load_full(path, unknown_names, controller)
    return r.state, r.age_s


def load_all(path: str, unknown_names, controller=None
             ) -> tuple[ControllerState, float, ObserverSnapshot | None]:
    """(state, age in seconds, observer state or None); errors as :func:`load`.
    ``controller``: the Controller that will run (None: the adaptive one)."""
    r = load_full(path, unknown_names, controller)
    return r.state, r.age_s, r.observer


def _adaptive_names(unknown_names, observer: bool) -> tuple[str, ...]:
    from controller.registry import adaptive_fields
    return tuple(f.name for f in adaptive_fields(unknown_names, observer))


FILTER_NAMES = ("xi_u", "xi_v", "xi_r", "chi_u", "chi_v", "chi_r")


def load_full(path: str, unknown_names, controller=None) -> Resumed:
    """Everything a checkpoint holds (:class:`Resumed`); errors as :func:`load`."""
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
            # the anti-windup filter: saved from version 3 on, else it restarts at zero
            filt = ([d["state"][n] for n in FILTER_NAMES] if d["version"] >= 3
                    else [0.0] * len(FILTER_NAMES))
            nums = [d["gamma"], d["gamma_dot"], *d["vc_hat"], *d["phi_hat"], *filt]
            ok = len(d["vc_hat"]) == 2 and len(d["phi_hat"]) == len(unknown_names)
            # a law with a current observer: its η̂, b̂ (named fields after the filter)
            extra = [] if controller is None else \
                [f.name for f in controller.state_fields[len(nums):]]
            saved = dict(d.get("state", {}))
            if extra and "observer_pole" not in saved and extra[-1] == "observer_pole":
                # written before the pole schedule: the observer ran at its constant pole
                saved["observer_pole"] = controller.law.current_observer_rad_s
            if extra and not all(n in saved for n in extra):
                raise CheckpointError(f"checkpoint {path}: no current-observer state "
                                      f"({', '.join(extra)}); this bridge's law has one")
            nums += [saved[n] for n in extra]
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
        bridge = _bridge_part(d.get("bridge") or {}, path)
    except (KeyError, TypeError) as exc:
        raise CheckpointError(f"checkpoint {path}: malformed ({exc})") from None
    return Resumed(state, age, snap, bridge)


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _bridge_part(b: dict, path: str) -> dict:
    """The checked ``"bridge"`` part: an origin of two finite numbers within ±90°/±180°
    (or none), a residual of three finite numbers within ±1 (else zero)."""
    if not isinstance(b, dict):
        raise CheckpointError(f"checkpoint {path}: malformed bridge state")
    out = {}
    o = b.get("origin")
    if o is not None:
        if not (isinstance(o, list) and len(o) == 2 and all(map(_finite, o))
                and abs(o[0]) <= 90.0 and abs(o[1]) <= 180.0):
            raise CheckpointError(f"checkpoint {path}: origin {o!r} is not a latitude "
                                  "and longitude")
        out["origin"] = (float(o[0]), float(o[1]))
    r = b.get("feedback_residual")
    if r is not None:
        if not (isinstance(r, list) and len(r) == 3 and all(map(_finite, r))
                and all(abs(v) <= 1.0 for v in r)):
            raise CheckpointError(f"checkpoint {path}: feedback residual {r!r} out of range")
        out["feedback_residual"] = tuple(float(v) for v in r)
    t, m = b.get("step_t_us"), b.get("step_measurement")
    if t is not None:
        if not (isinstance(t, int) and not isinstance(t, bool) and 0 <= t < (1 << 63)
                and isinstance(m, list) and len(m) == 6 and all(map(_finite, m))):
            raise CheckpointError(f"checkpoint {path}: malformed last step")
        out["step_t_us"], out["step_measurement"] = t, tuple(float(v) for v in m)
    return out
