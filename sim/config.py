"""Scenario files (TOML): load, validate once, and build the frozen objects.

Units are in the key names; angles are in degrees only here and converted on load.
Every problem is reported as one :class:`ConfigError` line naming the file and the
key, e.g. ``configs/x.toml: controller.K2: must be three positive numbers``.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any

from controller.adaptive import AdaptivePathFollower, Gains
from controller.model import AXES, CoriolisModel, DampingTerm, VesselModel, parse_term_name
from controller.paths import (
    Circle,
    ConstantSpeed,
    LemniscateBernoulli,
    LemniscateGerono,
    SinusoidalSpeed,
    StraightLine,
    nearest_gamma,
    period,
)
from controller.registry import DEFAULT as DEFAULT_CONTROLLER
from controller.registry import names as controller_names
from controller.registry import refusal as controller_refusal
from sim.scenario import Scenario

from .wire.codecs import RcMapping

DEFAULT_ORIGIN = (38.7369, -9.1427)  # Lisbon (Instituto Superior Técnico), a harmless default


class ConfigError(Exception):
    """A configuration problem, already phrased as one line for the user."""


_MISSING = object()


class _Section:
    """A view of one TOML table that knows its dotted name, for error messages."""

    def __init__(self, source: str, data: dict, prefix: str,
                 set_keys: frozenset[str] = frozenset()):
        self.source, self.data, self.prefix = source, data, prefix
        self.set_keys = set_keys  # dotted keys given with --set, to name them in errors
        self.used: set[str] = set()

    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix else k

    def fail(self, k: str | None, msg: str) -> ConfigError:
        where = self.key(k) if k else (self.prefix or "(top level)")
        return ConfigError(f"{self.source}: {where}: {msg}")

    def get(self, k: str, default: Any = _MISSING) -> Any:
        self.used.add(k)
        if k not in self.data:
            if default is _MISSING:
                raise self.fail(k, "missing key")
            return default
        return self.data[k]

    def number(self, k: str, default: Any = _MISSING, *, positive: bool = False,
               non_negative: bool = False) -> float:
        v = self.get(k, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(k, f"must be a number, got {type(v).__name__} {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise self.fail(k, "must be finite")
        if positive and v <= 0.0:
            raise self.fail(k, f"must be positive, got {v:g}")
        if non_negative and v < 0.0:
            raise self.fail(k, f"must not be negative, got {v:g}")
        return v

    def numbers(self, k: str, n: int, default: Any = _MISSING, *, positive: bool = False,
                non_negative: bool = False) -> tuple[float, ...]:
        v = self.get(k, default)
        if not isinstance(v, list) or len(v) != n:
            raise self.fail(k, f"must be a list of {n} numbers, got {v!r}")
        out = []
        for x in v:
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise self.fail(k, f"must be a list of {n} finite numbers, got {v!r}")
            if positive and x <= 0.0:
                raise self.fail(k, f"must be {n} positive numbers, got {v!r}")
            if non_negative and x < 0.0:
                raise self.fail(k, f"must be {n} non-negative numbers, got {v!r}")
            out.append(float(x))
        return tuple(out)

    def integer(self, k: str, default: Any = _MISSING, *, minimum: int | None = None,
                maximum: int | None = None) -> int:
        v = self.get(k, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(k, f"must be a whole number, got {v!r}")
        if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
            raise self.fail(k, f"must be within {minimum}..{maximum}, got {v}")
        return v

    def string(self, k: str, default: Any = _MISSING, choices: tuple[str, ...] = ()) -> str:
        v = self.get(k, default)
        if not isinstance(v, str):
            raise self.fail(k, f"must be a string, got {v!r}")
        if choices and v not in choices:
            raise self.fail(k, f"must be one of {', '.join(choices)}; got {v!r}")
        return v

    def boolean(self, k: str, default: Any = _MISSING) -> bool:
        v = self.get(k, default)
        if not isinstance(v, bool):
            raise self.fail(k, f"must be true or false, got {v!r}")
        return v

    def table(self, k: str, default: Any = _MISSING) -> _Section:
        v = self.get(k, default)
        if not isinstance(v, dict):
            raise self.fail(k, "must be a table")
        return _Section(self.source, v, self.key(k), self.set_keys)

    def finish(self) -> None:
        """Reject keys nobody read: a typo must not silently fall back to a default.

        The message suggests the closest key this section knows (the reader asked for
        every key it accepts, defaulted or not), and says when the key came from --set.
        """
        extra = sorted(set(self.data) - self.used)
        if not extra:
            return
        k = extra[0]
        close = difflib.get_close_matches(k, sorted(self.used), n=1, cutoff=0.6)
        hint = f"; did you mean {self.key(close[0])}?" if close else ""
        dotted = self.key(k)
        given = [s for s in sorted(self.set_keys) if s == dotted or s.startswith(dotted + ".")]
        if given:
            raise ConfigError(f"--set {given[0]}: {dotted}: unknown key{hint}")
        raise self.fail(k, "unknown key" + hint)


PATH_TYPES = ("lemniscate_bernoulli", "lemniscate_gerono", "circle", "line", "waypoints")
SPEED_TYPES = ("constant", "sinusoid")


@dataclass(frozen=True)
class Config:
    """A loaded scenario file: the scenario, plus the settings of the other sections.

    ``origin`` is the latitude/longitude [deg] of the local NED origin from ``[origin]``
    (None without that section: the bridge then takes the vehicle's first fix, the
    plant publishes about :data:`DEFAULT_ORIGIN`); ``rc`` the RC_CHANNELS_OVERRIDE mapping
    shared by bridge and plant;
    ``sections`` the raw ``[bridge]`` and ``[plant]`` tables, validated by their readers
    through :func:`section`.
    """

    source: str
    scenario: Scenario
    origin: tuple[float, float] | None = None
    rc: RcMapping = RcMapping()
    sections: dict[str, dict] = field(default_factory=dict)
    set_keys: frozenset[str] = frozenset()  # the dotted keys given with --set
    notes: tuple[str, ...] = ()  # e.g. mission items skipped

    def section(self, name: str) -> _Section:
        """A validating view of a raw section (empty if absent); call ``finish()`` after."""
        return _Section(self.source, self.sections.get(name, {}), name, self.set_keys)


def load(path: str | FsPath, overrides: Sequence[str] = ()) -> Config:
    """Read and validate a scenario file. Raises ConfigError (one line) on any problem.

    ``overrides`` are ``KEY=VALUE`` strings (``controller.K2=[150,150,150]``) applied
    before validation; VALUE is a TOML value, or a bare string.
    """
    src = str(path)
    try:
        text = FsPath(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{src}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{src}: not UTF-8 text") from None
    return loads(text, source=src, overrides=overrides)


def apply_overrides(data: dict, overrides: Sequence[str], source: str) -> frozenset[str]:
    """Set dotted keys in parsed TOML data, in place (see :func:`load`); return the keys."""
    keys = []
    for item in overrides:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"{source}: --set {item!r}: expected KEY=VALUE")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        node = data
        parts = [p.strip().strip('"') for p in key.split(".")]
        for p in parts[:-1]:
            nxt = node.get(p)
            if nxt is None:
                nxt = node[p] = {}
            if not isinstance(nxt, dict):
                raise ConfigError(f"{source}: --set {key}: {p} is not a table")
            node = nxt
        node[parts[-1]] = value
        keys.append(".".join(parts))
    return frozenset(keys)


def loads(text: str, source: str = "<config>", overrides: Sequence[str] = ()) -> Config:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    set_keys = apply_overrides(data, overrides, source)
    top = _Section(source, data, "", set_keys)
    model = _vessel(top.table("vessel"))
    current_ned, current_model = _current(top.table("current"))
    psec = top.table("path")
    speed = _speed(top.table("speed"))
    path_notes: list[str] = []
    if psec.data.get("type") == "waypoints":  # a mission file (issue 13): sim/wire/mission.py
        from .wire.mission import config_path
        path, speed, path_notes = config_path(psec, data.get("origin"), source,
                                              getattr(speed, "v0_m_s", 0.5))
    else:
        path = _path(psec)
    csec = top.table("controller")
    unknown = model.unknown_names
    gains = _gains(csec, unknown)
    vc_max = csec.number("vc_hat_max_m_s", 5.0, positive=True)
    init = top.table("initial")
    est = init.table("estimates")
    phi_tab = est.table("phi_hat", {})
    phi_hat0 = tuple(phi_tab.number(n) for n in unknown)
    btab = csec.table("phi_hat_bounds", {})
    bounds = []
    for n, p0, c in zip(unknown, phi_hat0, model.phi_u, strict=True):
        # default: the sign of the nominal coefficient (dissipative damping stays
        # dissipative: [−100 |φ̂(0)|, 0] for a negative one), and ±100 |φ̂(0)| on the other
        # side, wide enough never to act in the paper's example
        wide = 100.0 * abs(p0) if p0 != 0.0 else math.inf
        dlo, dhi = (-wide, 0.0) if c < 0.0 else (0.0, wide) if c > 0.0 else (-wide, wide)
        if dlo == dhi:  # φ̂(0) = 0 and a signed coefficient
            dlo, dhi = (-math.inf, 0.0) if c < 0.0 else (0.0, math.inf)
        lo, hi = btab.numbers(n, 2) if n in btab.data else (dlo, dhi)
        if not lo < hi:
            raise btab.fail(n, f"must be [low, high] with low < high, got {[lo, hi]}")
        bounds.append((lo, hi))
    extra = sorted(set(btab.data) - set(unknown))
    if extra:
        raise btab.fail(extra[0], "not an uncertain damping term of [vessel]")
    vd_sup = speed_bound(speed)
    gd_max = csec.number("gamma_dot_max_m_s", max(1.0, 3.0 * vd_sup), positive=True)
    if not gd_max > vd_sup:
        raise csec.fail("gamma_dot_max_m_s", f"must exceed the largest speed assignment "
                                             f"|v_d| = {vd_sup:g} m/s, got {gd_max:g}")
    try:
        ctrl = AdaptivePathFollower(model, path, speed, gains, vc_max, tuple(bounds),
                                    gamma_dot_max=gd_max)
    except ValueError as exc:
        raise csec.fail(None, str(exc)) from None

    xp0 = (init.number("x_m"), init.number("y_m"), math.radians(init.number("psi_deg")),
           init.number("u_m_s", 0.0), init.number("v_m_s", 0.0),
           math.radians(init.number("r_deg_s", 0.0)))
    vc_hat0 = (est.number("vc_hat_north_m_s"), est.number("vc_hat_east_m_s"))
    phi_tab.finish()
    est.finish()
    init.finish()

    g0 = csec.get("gamma0_m", 0.0)
    if g0 == "nearest":
        gamma0 = nearest_gamma(path, xp0[0], xp0[1], *_gamma_range(path))
    elif isinstance(g0, (int, float)) and not isinstance(g0, bool) and math.isfinite(g0):
        gamma0 = float(g0)
    else:
        raise csec.fail("gamma0_m", f"must be a number or \"nearest\", got {g0!r}")
    rate = csec.number("rate_hz", 20.0, positive=True)
    under = _under_gains(csec.table("underactuated", {}), unknown) \
        if "underactuated" in csec.data else None
    csec.used.add("underactuated")
    ctype = csec.string("type", DEFAULT_CONTROLLER, controller_names())
    why = controller_refusal(ctype, model)
    if why:
        raise csec.fail("type", why)
    csec.finish()

    sim = top.table("simulation", {})
    try:
        scenario = Scenario(
            model=model, current_ned=current_ned, initial_plant_state=xp0, controller=ctrl,
            initial_controller_state=ctrl.initial_state(vc_hat0, phi_hat0, gamma0),
            control_rate_hz=rate,
            plant_rate_hz=sim.number("plant_rate_hz", 100.0, positive=True),
            duration_s=sim.number("duration_s", 600.0, positive=True),
            sample_period_s=sim.number("sample_period_s", 1.0, positive=True),
            current_model=current_model, controller_type=ctype, under_gains=under,
        )
        scenario.plant_steps_per_control  # noqa: B018  (validates the rate ratio)
    except ValueError as exc:
        raise sim.fail(None, str(exc)) from None
    sim.finish()

    origin = None
    if "origin" in data:
        osec = top.table("origin")
        origin = (osec.number("lat_deg"), osec.number("lon_deg"))
        if abs(origin[0]) > 89.0 or abs(origin[1]) > 180.0:
            raise osec.fail(None, f"latitude must be within ±89 and longitude ±180 deg, got "
                                  f"{origin}")
        osec.finish()
    rsec = top.table("rc_override", {})
    try:
        rc = RcMapping(
            surge_channel=rsec.integer("surge_channel", 3),
            sway_channel=rsec.integer("sway_channel", 4),
            yaw_channel=rsec.integer("yaw_channel", 1),
            trim_us=rsec.integer("trim_us", 1500), range_us=rsec.integer("range_us", 500),
            surge_steps=rsec.integer("surge_steps", 0), sway_steps=rsec.integer("sway_steps", 0),
            yaw_steps=rsec.integer("yaw_steps", 0))
    except ValueError as exc:
        raise rsec.fail(None, str(exc)) from None
    rsec.finish()

    # Sections read by other layers (bridge daemon, plant endpoint) are kept raw and
    # validated by their readers; anything else is a typo.
    others = {}
    for name in ("bridge", "plant", "observer", "autopilot", "gcs", "thrusters"):
        if name in data:
            others[name] = top.table(name).data
    top.finish()
    return Config(source=source, scenario=scenario, origin=origin, rc=rc, sections=others,
                  set_keys=set_keys, notes=tuple(path_notes))



def _vessel(sec: _Section) -> VesselModel:
    if "mass_matrix_si" in sec.data:
        rows = sec.get("mass_matrix_si")
        if (not isinstance(rows, list) or len(rows) != 3
                or not all(isinstance(r, list) and len(r) == 3 for r in rows)
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                           for r in rows for x in r)):
            raise sec.fail("mass_matrix_si", "must be a 3x3 list of numbers")
        M = tuple(tuple(float(x) for x in r) for r in rows)
    else:
        M = ((sec.number("m_u_kg", positive=True), 0.0, 0.0),
             (0.0, sec.number("m_v_kg", positive=True), 0.0),
             (0.0, 0.0, sec.number("I_r_kg_m2", positive=True)))
    coriolis = sec.string("coriolis", "paper", tuple(c.value for c in CoriolisModel))
    tau_max = (sec.number("tau_max_surge_N", positive=True),
               sec.number("tau_max_sway_N", positive=True),
               sec.number("tau_max_yaw_N_m", positive=True))
    act = sec.get("actuated", list(AXES))
    if (not isinstance(act, list) or not act or not all(isinstance(a, str) for a in act)
            or any(a not in AXES for a in act) or len(set(act)) != len(act)):
        raise sec.fail("actuated", f"must be a list of distinct axes out of "
                                   f"{', '.join(AXES)}, got {act!r}")
    raw_terms = sec.get("damping")
    if not isinstance(raw_terms, list) or not raw_terms:
        raise sec.fail("damping", "must be a non-empty array of tables [[vessel.damping]]")
    terms = []
    for i, raw in enumerate(raw_terms):
        if not isinstance(raw, dict):
            raise sec.fail(f"damping[{i}]", "must be a table")
        t = _Section(sec.source, raw, f"{sec.prefix}.damping[{i}]", sec.set_keys)
        name = t.string("name")
        try:
            parse_term_name(name)
        except ValueError as exc:
            raise t.fail("name", str(exc)) from None
        terms.append(DampingTerm(name, t.number("coefficient"), t.boolean("known")))
        t.finish()
    sec.finish()
    try:
        return VesselModel(M, tuple(terms), CoriolisModel(coriolis), tau_max, tuple(act))
    except ValueError as exc:
        raise sec.fail(None, str(exc)) from None


CURRENT_TYPES = ("constant", "drift", "tidal")


def _current(sec: _Section):
    """[current]: v_c(0) = (north_m_s, east_m_s) and, for type "drift" or "tidal", a
    time-varying model (sim.current). Returns (v_c(0), model or None)."""
    from sim.current import DriftingCurrent, TidalCurrent

    kind = sec.string("type", "constant", CURRENT_TYPES)
    vc0 = (sec.number("north_m_s"), sec.number("east_m_s"))
    model = None
    try:
        if kind == "drift":
            model = DriftingCurrent(
                vc0[0], vc0[1],
                speed_rate_m_s2=sec.number("speed_rate_m_s_per_min", 0.0) / 60.0,
                rotation_rate_rad_s=math.radians(sec.number("rotation_rate_deg_per_min",
                                                            0.0)) / 60.0,
                gm_speed_std_m_s=sec.number("gauss_markov_speed_std_m_s", 0.0,
                                            non_negative=True),
                gm_direction_std_rad=math.radians(sec.number(
                    "gauss_markov_direction_std_deg", 0.0, non_negative=True)),
                gm_time_constant_s=sec.number("gauss_markov_time_constant_s", 300.0,
                                              positive=True),
                seed=sec.integer("seed", 1, minimum=0),
                duration_s=sec.number("gauss_markov_span_s", 7200.0, positive=True))
        elif kind == "tidal":
            model = TidalCurrent(
                vc0[0], vc0[1], period_s=sec.number("rotation_period_s", positive=True),
                speed_amplitude_m_s=sec.number("speed_amplitude_m_s", 0.0,
                                               non_negative=True))
    except ValueError as exc:
        raise sec.fail(None, str(exc)) from None
    sec.finish()
    return vc0, model


def _path(sec: _Section):
    kind = sec.string("type", choices=PATH_TYPES)
    off = math.radians(sec.number("heading_offset_deg", 0.0))
    cn, ce = sec.number("center_north_m", 0.0), sec.number("center_east_m", 0.0)
    if kind == "lemniscate_bernoulli":
        p = LemniscateBernoulli(sec.number("a_m", positive=True), cn, ce, off)
    elif kind == "lemniscate_gerono":
        p = LemniscateGerono(sec.number("a_m", positive=True), cn, ce, off)
    elif kind == "circle":
        p = Circle(sec.number("radius_m", positive=True), cn, ce,
                   sec.boolean("clockwise", True), off)
    else:
        p = StraightLine(sec.number("start_north_m", 0.0), sec.number("start_east_m", 0.0),
                         math.radians(sec.number("course_deg")), off)
    sec.finish()
    return p


def _gamma_range(path) -> tuple[float, float]:
    """One lap of a closed path (or ±1 km of a line), to search for the nearest point."""
    lap = period(path)
    if lap is None and hasattr(path, "waypoint_gamma"):  # an open waypoint path
        return (0.0, path.length)
    return (0.0, lap) if lap is not None else (-1000.0, 1000.0)


def speed_bound(speed) -> float:
    """sup over γ of |v_d(γ)| [m/s]."""
    if isinstance(speed, SinusoidalSpeed):
        return abs(speed.v0_m_s) + abs(speed.amplitude_m_s)
    return abs(speed.v0_m_s)


def _speed(sec: _Section):
    kind = sec.string("type", choices=SPEED_TYPES)
    if kind == "constant":
        s = ConstantSpeed(sec.number("v0_m_s"))
    else:
        s = SinusoidalSpeed(sec.number("v0_m_s"), sec.number("amplitude_m_s"),
                            sec.number("k_rad_per_m"))
    sec.finish()
    return s


def _under_gains(sec: _Section, unknown: tuple[str, ...]):
    """[controller.underactuated]: the gains of the underactuated law (controller/
    underactuated.py, docs/underactuated.md); every key optional. ``Gamma`` per uncertain
    term, all or none (none: the law's default_gamma)."""
    from controller.underactuated import UnderGains

    d = UnderGains()
    kw = {n: sec.number(n, getattr(d, n), positive=True)
          for n in ("k_p", "lookahead_m", "omega_heading_rad_s", "omega_surge_rad_s", "k_u",
                    "lam", "k_r", "u_min_m_s")}
    kw["k_s"] = sec.number("k_s", d.k_s, non_negative=True)
    kw["sigma"] = sec.numbers("sigma", 2, list(d.sigma), non_negative=True)
    gamma = ()
    if "Gamma" in sec.data:
        gtab = sec.table("Gamma")
        gamma = tuple(gtab.number(n, non_negative=True) for n in unknown)
        gtab.finish()
    sec.finish()
    try:
        return UnderGains(**kw, Gamma=gamma)
    except ValueError as exc:
        raise sec.fail(None, str(exc)) from None


def _gains(sec: _Section, unknown: tuple[str, ...]) -> Gains:
    K1 = sec.numbers("K1", 3, positive=True)
    K2 = sec.numbers("K2", 3, positive=True)
    lam = sec.number("lambda", positive=True)
    beta = sec.number("beta", positive=True)
    Sigma1 = sec.numbers("Sigma1", 2, non_negative=True)
    gtab = sec.table("Gamma", {})
    Gamma = tuple(gtab.number(n, non_negative=True) for n in unknown)
    extra = sorted(set(gtab.data) - set(unknown))
    if extra:
        raise gtab.fail(extra[0], "not an uncertain damping term of [vessel] "
                                  f"(uncertain: {', '.join(unknown) or 'none'})")
    return Gains(K1, K2, lam, beta, Sigma1, Gamma)
