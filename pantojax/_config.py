"""YAML configs -> checked, frozen parameter Modules (parsed once, at the edge).

A config maps section -> key -> {value, unit[, note][, initial_guess]}. Every mistake a
user can make (unknown or misspelt key, missing key, wrong type, wrong unit, non-physical
value, a height the linkage cannot reach) raises one `InputError` naming the file and the
key. Sections other tools own (`fit`, `diagnose`, `study`) are passed through raw for them
to check.
"""

import dataclasses
import difflib
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ._errors import InputError
from ._geometry import height_range
from ._params import Frame, Head, Pantograph, Rig, Smoothing
from ._static import calibrate_preten, uplift
from ._yaml import parse_yaml, read_text_utf8

# (section, key) -> (module, field, canonical unit, check)
_POS, _NONNEG, _ANGLE, _ANY = "positive", "non-negative", "angle", "any"
_SCHEMA: dict[str, dict[str, tuple[str, str, str]]] = {
    "frame": {
        "l1": ("l1", "m", _POS),
        "l2": ("l2", "m", _POS),
        "r1": ("r1", "m", _NONNEG),
        "r2": ("r2", "m", _NONNEG),
        "rb": ("rb", "m", _POS),
        "offst": ("offst", "m", _NONNEG),
        "theta0": ("theta0", "rad", _ANGLE),
        "m1": ("m1", "kg", _POS),
        "m2": ("m2", "kg", _POS),
        "mc": ("mc", "kg", _NONNEG),
        "mk": ("mk", "kg", _NONNEG),
        "I1": ("I1", "kgm^2", _NONNEG),
        "I2": ("I2", "kgm^2", _NONNEG),
        "K_b": ("Kb", "N/m", _POS),
        "B_b": ("Bb", "Nms/rad", _NONNEG),
        "B_bc": ("Bbc", "Nm", _NONNEG),
        "PRETEN": ("preten", "N", _ANY),
    },
    "head": {
        "m_h": ("mh", "kg", _POS),
        "K_h": ("Kh", "N/m", _POS),
        "B_h": ("Bh", "Ns/m", _NONNEG),
        "B_hc": ("Bhc", "N", _NONNEG),
        "BRKWY": ("brkwy", "N", _POS),
        "K_hstf": ("Khstf", "N/m", _POS),
        "w": ("w", "m", _POS),
        "B_imp": ("B_imp", "Ns/m", _NONNEG),
    },
    "rig": {
        "K_f": ("Kf", "N/m", _POS),
        "c_f": ("cf", "Ns/m", _NONNEG),
        "m_red": ("m_red", "kg", _POS),
    },
    "smoothing": {
        "head_velocity": ("head_velocity", "m/s", _POS),
        "frame_rate": ("frame_rate", "rad/s", _POS),
        "contact": ("contact", "m", _POS),
    },
    "environment": {"g": ("g", "m/s^2", _POS)},
    "operating": {"height": ("height", "m", _POS), "calibrate_uplift": ("", "N", _POS)},
}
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
_MAX_BY_KEY = {"head.w": 0.1, "smoothing.contact": 0.1}
_PASSTHROUGH = ("fit", "diagnose", "study")
_ENTRY_KEYS = ("value", "unit", "note", "initial_guess")
_MODULES = {"frame": Frame, "head": Head, "rig": Rig, "smoothing": Smoothing}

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
    lower = {a.lower(): a for a in allowed}
    close = difflib.get_close_matches(key, list(allowed), n=1, cutoff=0.6)
    if not close and key.lower() in lower:
        close = [lower[key.lower()]]
    if not close:
        close = [lower[c] for c in difflib.get_close_matches(key.lower(), list(lower), n=1)]
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"{hint} (expected one of: {', '.join(allowed)})"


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
    lo = {_POS: "(0", _NONNEG: "[0"}.get(check, f"[{-hi:g}")
    raise InputError(
        f"{dotted}.value = {x:g} {unit} lies outside the physical range {lo}, {hi:g}] {unit}",
        where=source,
    )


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
    allowed_sections = [*_SCHEMA, *_PASSTHROUGH]
    for sec in doc:
        if sec not in allowed_sections:
            raise InputError(
                f"unknown section {sec!r}{_did_you_mean(str(sec), allowed_sections)}",
                where=source,
            )
    values: dict[str, dict[str, float]] = {}
    guesses = set()
    for sec, keys in _SCHEMA.items():
        body = doc.get(sec)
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
        values[sec] = {}
        for key, (_, unit, check) in keys.items():
            dotted = f"{sec}.{key}"
            if key not in body:
                if (sec, key) in _OPTIONAL:
                    continue
                raise InputError(f"missing key {dotted}", where=source)
            entry = body[key]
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
                raise InputError(
                    f"{dotted}.unit is {entry['unit']!r}, expected {unit!r}", where=source
                )
            ig = entry.get("initial_guess", False)
            if not isinstance(ig, bool):
                raise InputError(
                    f"{dotted}.initial_guess must be true or false, got {ig!r}", where=source
                )
            if ig:
                guesses.add(dotted)
            if check == _POS and not x > 0:
                raise InputError(f"{dotted}.value must be > 0, got {x!r}", where=source)
            if check == _NONNEG and not x >= 0:
                raise InputError(f"{dotted}.value must be >= 0, got {x!r}", where=source)
            if check == _ANGLE and not -math.pi <= x <= math.pi:
                raise InputError(
                    f"{dotted}.value must be an angle in [-pi, pi] rad, got {x!r}", where=source
                )
            _check_range(dotted, x, unit, check, source)
            values[sec][key] = x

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

    mods = {}
    for sec, cls in _MODULES.items():
        mods[sec] = cls(**{_SCHEMA[sec][k][0]: v for k, v in values[sec].items()})
    model = Pantograph(
        frame=mods["frame"],
        head=mods["head"],
        rig=mods["rig"],
        smoothing=mods["smoothing"],
        g=values["environment"]["g"],
    )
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


def config_value_names() -> dict[str, dict[str, str]]:
    """Section -> key -> unit, for docs and for tools that map keys to model leaves."""
    return {sec: {k: v[1] for k, v in keys.items()} for sec, keys in _SCHEMA.items()}


def model_leaf(model: Pantograph, dotted: str):
    """The model's array for a config key such as 'head.K_h' (or 'environment.g')."""
    sec, key = dotted.split(".")
    if sec == "environment":
        return model.g
    return getattr(getattr(model, sec), _SCHEMA[sec][key][0])


def leaf_getter(dotted: str):
    """A function model -> leaf for `eqx.tree_at`, for a config key such as 'rig.K_f'."""
    sec, key = dotted.split(".")
    if sec not in _MODULES or key not in _SCHEMA[sec]:
        raise KeyError(dotted)
    field = _SCHEMA[sec][key][0]
    return lambda m: getattr(getattr(m, sec), field)


