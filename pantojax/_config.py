"""YAML configs -> checked, frozen parameter Modules (parsed once, at the edge).

A config maps section -> key -> {value, unit[, note][, initial_guess]}. Every mistake a
user can make (unknown or misspelt key, missing key, wrong type, wrong unit, non-physical
value, a height the linkage cannot reach) raises one `InputError` naming the file and the
key. Sections other tools own (`fit`, `diagnose`, `study`) are passed through raw for them
to check.
"""

import dataclasses
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ._errors import InputError, did_you_mean
from ._geometry import height_range
from ._keys import ANGLE, MODULES, NONNEG, POS, SCHEMA
from ._params import Pantograph
from ._static import calibrate_preten, uplift
from ._yaml import parse_yaml, read_text_utf8

_OPTIONAL = {("operating", "calibrate_uplift")}
# Largest magnitude a value may have, by unit (and by key where the unit is too broad): far
# beyond any pantograph, but short of values that overflow the model (B_h = 1e300 gave B_F 0).
_MAX_BY_UNIT = {
    "m": 10.0,
    "kg": 1000.0,
    "kgm^2": 1000.0,
    "N/m": 1e9,
    "Ns/m": 1e6,
    "Nms/rad": 1e5,
    "Nm": 1e4,
    "N": 1e6,
    "m/s": 10.0,
    "rad/s": 10.0,
    "m/s^2": 100.0,
    "rad": math.pi,
}
_MAX_BY_KEY = {"head.w": 0.1, "smoothing.contact": 0.1, "operating.calibrate_uplift": 2000.0}
_PASSTHROUGH = ("fit", "diagnose", "study")
_ENTRY_KEYS = ("value", "unit", "note", "initial_guess")

_UNIT_ALIASES = {
    "N/(m/s)": "Ns/m",
    "Nm/(rad/s)": "Nms/rad",
    "Nms": "Nms/rad",
    "kgm2": "kgm^2",
    "m/s2": "m/s^2",
}


def _canonical_unit(u: str) -> str:
    u = "".join(str(u).split()).replace("·", "").replace("*", "").replace("^^", "^")
    u = u.replace("kgm**2", "kgm^2").replace("s**2", "s^2")
    return _UNIT_ALIASES.get(u, u)


@dataclasses.dataclass(frozen=True)
class Config:
    """A checked config.

    Attributes:
        path: the file it came from, as the user named it.
        model: the `Pantograph`, with PRETEN calibrated if the config asks for it.
        height_m: static operating control-bar height, m.
        uplift_target_N: the calibration target, or None.
        preten_written_N: PRETEN as written in the file, N.
        initial_guesses: dotted keys marked `initial_guess: true`.
        sections: raw sections owned by other tools (fit, diagnose, study).
    """

    path: str
    model: Pantograph
    height_m: float
    uplift_target_N: float | None
    preten_written_N: float
    initial_guesses: frozenset[str]
    sections: Mapping[str, Any]


def find_config(name: str | os.PathLike) -> Path:
    """Resolve a config name: as given, then in ./configs/, then in the project's configs/."""
    if not str(name).strip():
        raise InputError("the name is empty; give a config file such as bs129.yaml",
                         where="config file")
    p = Path(name)
    candidates = [p]
    if not p.is_absolute() and len(p.parts) == 1:
        candidates += [Path("configs") / p, Path(__file__).resolve().parent.parent / "configs" / p]
    for c in candidates:
        if c.is_file():
            return c
    looked = ", ".join(str(c) for c in candidates[:2])
    raise InputError(f"config file not found (looked for {looked})", where=str(name))


def _did_you_mean(key: str, allowed) -> str:
    return f"{did_you_mean(key, allowed)} (expected one of: {', '.join(allowed)})"


def _number(where: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(
            f"{key} must be a number, got {value!r} ({type(value).__name__})", where=where
        )
    x = float(value)
    if not math.isfinite(x):
        raise InputError(f"{key} must be finite, got {value!r}", where=where)
    return x


def _check_range(dotted: str, x: float, unit: str, check: str, source: str) -> None:
    hi = _MAX_BY_KEY.get(dotted, _MAX_BY_UNIT.get(unit, math.inf))
    if abs(x) <= hi:
        return
    lo = {POS: "(0", NONNEG: "[0"}.get(check, f"[{-hi:g}")
    raise InputError(
        f"{dotted}.value = {x:g} {unit} lies outside the physical range {lo}, {hi:g}] {unit}",
        where=source,
    )


def _check_calibrated(p: float, height: float, target: float, values: dict,
                      source: str) -> None:
    """A PRETEN calibrated to the static uplift must be a tension the base spring can
    carry: a geometry whose spring arm points the wrong way needs a pushing spring
    (theta0 = -3 rad: PRETEN -11 kN) or an absurd one (2.5 rad: 293 kN)."""
    hi = _MAX_BY_KEY.get("frame.PRETEN", _MAX_BY_UNIT.get("N", math.inf))
    if 0 < p <= hi:
        return
    raise InputError(
        f"operating.calibrate_uplift: {target:g} N at {height:g} m needs frame.PRETEN ="
        f" {p:.4g} N, {'a spring that pushes' if p <= 0 else 'beyond a spring'}"
        f" (0 < PRETEN <= {hi:g} N): check frame.theta0 (= {values['frame']['theta0']:g}"
        " rad), frame.rb and the masses",
        where=source,
    )


def check_value(dotted: str, x: float, where: str) -> None:
    """The checks a config key's value passes when read (sign, angle, physical range), for a
    value given elsewhere (a study's --param); InputError at `where`. Keys that are not
    config keys pass."""
    sec, _, key = dotted.partition(".")
    if key not in SCHEMA.get(sec, {}):
        return
    _, unit, check = SCHEMA[sec][key]
    if check == ANGLE and not -math.pi <= x <= math.pi:
        raise InputError(f"{dotted} must be an angle in [-pi, pi] rad, got {x!r}", where=where)
    _check_range(dotted, x, unit, check, where)


def read_yaml(path: Path, what: str = "config") -> Any:
    """Read a UTF-8 YAML file; one-line errors naming the file and line (syntax errors,
    duplicate keys with both lines, non-UTF-8 bytes)."""
    return parse_yaml(read_text_utf8(path, str(path), what), str(path))


def load_config(name: str | os.PathLike) -> Config:
    """Read, check and build a config.

    Arguments:
        name: a path, or a bare file name looked up in ./ and then configs/.

    Returns:
        A `Config`.

    Raises:
        InputError: on any problem, naming the file and key.
    """
    path = find_config(name)
    return parse_config(read_yaml(path), str(path))


def parse_config(doc: Any, source: str = "<config>") -> Config:
    """Check and build a config from an already-parsed YAML document."""
    if not isinstance(doc, dict):
        raise InputError("a config must be a mapping of sections (frame, head, ...)", where=source)
    allowed_sections = [*SCHEMA, *_PASSTHROUGH]
    for sec in doc:
        if sec not in allowed_sections:
            raise InputError(
                f"unknown section {sec!r}{_did_you_mean(str(sec), allowed_sections)}",
                where=source,
            )
    values: dict[str, dict[str, float]] = {}
    guesses: set[str] = set()
    for sec, keys in SCHEMA.items():
        values[sec] = _section(doc.get(sec), sec, keys, source, guesses)
    _check_relations(values, source)
    model = _model(values)
    height = values["operating"]["height"]
    lo, hi = height_range(model.frame)
    if not lo < height < hi:
        raise InputError(
            f"operating.height.value = {height} m is a height the linkage cannot reach"
            f" (reachable: {lo:.3f} < y_c < {hi:.3f} m)",
            where=source,
        )
    target = values["operating"].get("calibrate_uplift")
    preten = values["frame"]["PRETEN"]
    if target is not None:
        model = calibrate_preten(model, height, target)
        _check_calibrated(float(model.frame.preten), height, target, values, source)
    F = float(uplift(model, height))
    if not F > 0:
        raise InputError(
            f"the static uplift at operating.height = {height} m is {F:.1f} N: the frame"
            " cannot hold itself up there (check frame.PRETEN and the masses)",
            where=source,
        )
    sections = {s: doc[s] for s in _PASSTHROUGH if s in doc}
    return Config(
        path=source,
        model=model,
        height_m=height,
        uplift_target_N=target,
        preten_written_N=preten,
        initial_guesses=frozenset(guesses),
        sections=sections,
    )


def _section(body: Any, sec: str, keys: dict, source: str, guesses: set) -> dict[str, float]:
    """One section's values, every key checked; adds its `initial_guess` keys to `guesses`."""
    if body is None:
        raise InputError(f"missing section {sec!r}", where=source)
    if not isinstance(body, dict):
        raise InputError(f"section {sec!r} must be a mapping, got {body!r}", where=source)
    for key in body:
        if key not in keys:
            raise InputError(
                f"unknown key {sec}.{key}{_did_you_mean(str(key), list(keys))}",
                where=source,
            )
    values = {}
    for key, (_, unit, check) in keys.items():
        dotted = f"{sec}.{key}"
        if key not in body:
            if (sec, key) in _OPTIONAL:
                continue
            raise InputError(f"missing key {dotted}", where=source)
        x, guess = _entry(body[key], dotted, unit, check, source)
        if guess:
            guesses.add(dotted)
        values[key] = x
    return values


def _entry(entry: Any, dotted: str, unit: str, check: str, source: str) -> tuple[float, bool]:
    """One key's {value, unit[, note][, initial_guess]}: (the checked value, initial_guess)."""
    if not isinstance(entry, dict):
        raise InputError(
            f"{dotted} must be a mapping {{value: ..., unit: {unit}}}, got {entry!r}",
            where=source,
        )
    for k in entry:
        if k not in _ENTRY_KEYS:
            raise InputError(
                f"unknown field {dotted}.{k}{_did_you_mean(str(k), _ENTRY_KEYS)}",
                where=source,
            )
    if "value" not in entry:
        raise InputError(f"missing {dotted}.value", where=source)
    x = _number(source, f"{dotted}.value", entry["value"])
    if "unit" not in entry:
        raise InputError(f"missing {dotted}.unit (expected {unit!r})", where=source)
    if _canonical_unit(entry["unit"]) != unit:
        raise InputError(f"{dotted}.unit is {entry['unit']!r}, expected {unit!r}", where=source)
    ig = entry.get("initial_guess", False)
    if not isinstance(ig, bool):
        raise InputError(f"{dotted}.initial_guess must be true or false, got {ig!r}", where=source)
    if check == POS and not x > 0:
        raise InputError(f"{dotted}.value must be > 0, got {x!r}", where=source)
    if check == NONNEG and not x >= 0:
        raise InputError(f"{dotted}.value must be >= 0, got {x!r}", where=source)
    if check == ANGLE and not -math.pi <= x <= math.pi:
        raise InputError(
            f"{dotted}.value must be an angle in [-pi, pi] rad, got {x!r}", where=source
        )
    _check_range(dotted, x, unit, check, source)
    return x, ig


def _check_relations(values: dict, source: str) -> None:
    """What one key alone cannot check: centres of mass on their links, the links longer than
    the offset, the stops stiffer than the break-away spring."""
    fr, hd = values["frame"], values["head"]
    for c, link in (("r1", "l1"), ("r2", "l2")):
        if fr[c] > fr[link]:
            raise InputError(
                f"frame.{c}.value = {fr[c]} lies beyond the link (frame.{link} = {fr[link]})",
                where=source,
            )
    if fr["l1"] + fr["l2"] <= fr["offst"]:
        raise InputError("frame.offst.value is longer than the two links together", where=source)
    if hd["K_hstf"] <= hd["K_h"]:
        raise InputError(
            f"head.K_hstf.value = {hd['K_hstf']} must exceed head.K_h.value = {hd['K_h']}"
            " (the stops are stiffer than the break-away spring)",
            where=source,
        )


def _model(values: dict) -> Pantograph:
    """The `Pantograph` of the checked values (PRETEN as written)."""
    mods = {}
    for sec, cls in MODULES.items():
        mods[sec] = cls(**{SCHEMA[sec][k][0]: v for k, v in values[sec].items()})
    model = Pantograph(
        frame=mods["frame"],
        head=mods["head"],
        rig=mods["rig"],
        smoothing=mods["smoothing"],
        g=values["environment"]["g"],
    )
    return model
