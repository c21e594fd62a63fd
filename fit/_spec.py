"""The `fit:` section of a config, checked once into a frozen FitSpec.

Which parameters to fit (config keys, with bounds), which dataset, how runs are split into
fitted and held-out, and how windows are cut for multiple shooting.
"""

import dataclasses
import math
from pathlib import Path
from typing import Any

from pantojax import Config, InputError, config_value_names, did_you_mean, model_leaf

from ._ram import MODES as RAM_MODES

ARTEFACT_MODES = ("auto", "none")

DEFAULT_PARAMETERS = {
    "head.K_h": (1000.0, 100000.0),
    "head.B_h": (5.0, 5000.0),
    "head.BRKWY": (20.0, 2000.0),
    "rig.K_f": (2000.0, 2.0e6),
    "rig.m_red": (0.2, 50.0),
}

_KEYS = {
    "dataset": "path of the dataset folder (pantojax-traces/1)",
    "parameters": "mapping config key -> {bounds: [lo, hi]} (or a list of keys)",
    "split": "{heldout_hz: [...], fit_max_hz: f, fit_min_hz: f}",
    "windows": "{length_s, per_run, skip_s, rate_hz}",
    "channels": "list of fitted channels",
    "bands_hz": "band edges for the held-out gap",
    "optimiser": "{max_iterations, tolerance}",
    "output": "results folder parent",
    "ram_smoothing": "auto | periodic | local | none: how the recorded ram is smoothed before it"
    " drives the model (fit/_ram.py)",
    "start_offsets": "true | false: fit each window's start-position offsets as nuisance",
    "artefacts": "auto | none: find the recorder's artefacts (mains pickup, drift, its"
    " filter) in the records and take them out before the fit (fit/_artefacts.py)",
}
_SPLIT_KEYS = ("heldout_hz", "fit_max_hz", "fit_min_hz")
_WINDOW_KEYS = ("length_s", "per_run", "skip_s", "rate_hz")
_OPT_KEYS = ("max_iterations", "tolerance")
_CHANNELS = ("frame_m", "head_rel_m", "base_m")


@dataclasses.dataclass(frozen=True)
class FitSpec:
    """What to fit and how.

    Attributes:
        dataset: dataset folder.
        parameters: config keys fitted, in order.
        bounds: key -> (lo, hi), both > 0 (fitted in bounded log space).
        start: key -> starting value (the config's value).
        heldout_hz: nominal frequencies held out of the fit.
        fit_min_hz, fit_max_hz: runs outside [min, max] are held out too.
        window_s, windows_per_run, skip_s: multiple-shooting windows.
        rate_hz: residual sample rate (None: the dataset's own).
        channels: fitted channels.
        bands_hz: band edges of the gap report.
        max_iterations, tolerance: optimiser stopping rules.
        output: parent folder of results folders.
        ram_smoothing: how each run's recorded ram is smoothed before it drives the model
            ("auto": periodic or local, whichever has the lower estimated risk; fit/_ram.py).
        start_offsets: fit offsets of each window's two measured start positions as
            nuisance (they carry the sensors' noise).
        artefacts: "auto": mains pickup, slow drift and the recorder's filter are found in
            the records and taken out before the fit (fit/_artefacts.py); "none": the
            records are fitted as they are.
    """

    dataset: Path
    parameters: tuple[str, ...]
    bounds: dict
    start: dict
    units: dict
    heldout_hz: tuple[float, ...] = (3.0, 7.0, 11.0)
    fit_min_hz: float = 0.0
    fit_max_hz: float = 13.5
    window_s: float = 0.5
    windows_per_run: int = 6
    skip_s: float = 1.0
    rate_hz: float | None = None
    channels: tuple[str, ...] = ("frame_m", "head_rel_m")
    bands_hz: tuple[float, ...] = (5.5, 13.5)
    max_iterations: int = 40
    tolerance: float = 1e-6
    output: Path = Path("results")
    ram_smoothing: str = "auto"
    start_offsets: bool = True
    artefacts: str = "auto"

    def role(self, frequency_hz: float) -> str:
        f = frequency_hz
        held = any(abs(f - h) < 1e-6 for h in self.heldout_hz)
        inside = self.fit_min_hz <= f <= self.fit_max_hz
        return "fit" if inside and not held else "heldout"

    def band(self, frequency_hz: float) -> str:
        edges = [0.0, *self.bands_hz, math.inf]
        for lo, hi in zip(edges[:-1], edges[1:]):
            if lo <= frequency_hz < hi:
                hi_s = "inf" if math.isinf(hi) else f"{hi:g}"
                return f"{lo:g}-{hi_s} Hz"
        return "?"


def _num(where, key, v, *, positive=True, integer=False):
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise InputError(f"{key} must be a number, got {v!r}", where=where)
    if integer and (not isinstance(v, int) or v < 1):
        raise InputError(f"{key} must be a whole number >= 1, got {v!r}", where=where)
    if not math.isfinite(v) or (positive and not v > 0):
        raise InputError(f"{key} must be a finite number > 0, got {v!r}", where=where)
    return v


def _mapping(where, key, v, allowed):
    if not isinstance(v, dict):
        raise InputError(f"{key} must be a mapping, got {v!r}", where=where)
    for k in v:
        if k not in allowed:
            raise InputError(
                f"unknown key {key}.{k}{did_you_mean(str(k), allowed)} (expected one of:"
                f" {', '.join(allowed)})",
                where=where,
            )
    return v


def _resolve_dataset(raw: str, config_path: str) -> Path:
    p = Path(raw)
    candidates = [p]
    if not p.is_absolute():
        cfg_dir = Path(config_path).resolve().parent
        candidates += [cfg_dir / p, cfg_dir.parent / p]
    for c in candidates:
        if (c / "manifest.yaml").is_file() or (c.is_file() and c.name == "manifest.yaml"):
            return c
    raise InputError(
        f"fit.dataset: no dataset (manifest.yaml) at {raw!r} (looked relative to the current"
        " folder and to the config)",
        where=config_path,
    )


def _dataset(cfg: Config, raw: dict, override: str | None) -> Path:
    if override is not None and not override.strip():
        raise InputError("is empty: give a dataset folder", where="--data")
    ds = override or raw.get("dataset")
    if ds is None:
        raise InputError("missing key fit.dataset (or pass --data DIR)", where=cfg.path)
    if not isinstance(ds, str):
        raise InputError(f"fit.dataset must be a path, got {ds!r}", where=cfg.path)
    return _resolve_dataset(ds, cfg.path) if override is None else Path(ds)


def _bounds(where: str, key: str, body, value: float) -> tuple[float, float]:
    body = _mapping(where, f"fit.parameters.{key}", body or {}, ["bounds"])
    if "bounds" not in body and key not in DEFAULT_PARAMETERS and not value > 0:
        raise InputError(
            f"fit.parameters.{key}: its starting value (from the config) is {value:g}, and a"
            " fitted value lives in log space between positive bounds: give the config a"
            f" positive starting value, or give bounds ({{{key}: {{bounds: [lo, hi]}}}})"
            " around one",
            where=where,
        )
    lo, hi = DEFAULT_PARAMETERS.get(key, (value / 10.0, value * 10.0))
    if "bounds" in body:
        b = body["bounds"]
        if not (isinstance(b, list) and len(b) == 2):
            raise InputError(
                f"fit.parameters.{key}.bounds must be [lo, hi], got {b!r}", where=where
            )
        lo = _num(where, f"fit.parameters.{key}.bounds[0]", b[0])
        hi = _num(where, f"fit.parameters.{key}.bounds[1]", b[1])
    if not lo < hi:
        raise InputError(f"fit.parameters.{key}.bounds: lo {lo} must be < hi {hi}", where=where)
    if not lo < value < hi:
        raise InputError(
            f"fit.parameters.{key}: starting value {value} (from the config) lies outside"
            f" its bounds [{lo}, {hi}]",
            where=where,
        )
    return float(lo), float(hi)


def _parameters(cfg: Config, raw: dict, units: dict) -> tuple[dict, dict, dict]:
    """The fitted keys in order, each with its bounds and its start (the config's value)."""
    where = cfg.path
    params = raw.get("parameters", list(DEFAULT_PARAMETERS))
    if isinstance(params, list):
        bad = [k for k in params if not isinstance(k, str)]
        if bad:
            raise InputError(
                f"fit.parameters: each entry of the list must be a parameter key such as"
                f" head.K_h, got {bad[0]!r} (give bounds in the mapping form: {{head.K_h:"
                " {bounds: [lo, hi]}})",
                where=where,
            )
        twice = sorted({k for k in params if params.count(k) > 1})
        if twice:
            raise InputError(f"fit.parameters names {twice[0]} twice (each is fitted once)",
                             where=where)
        params = {k: {} for k in params}
    if not isinstance(params, dict) or not params:
        raise InputError("fit.parameters must be a non-empty list or mapping", where=where)
    bounds, start = {}, {}
    fittable = [k for k in units if not k.startswith(("smoothing.", "operating.", "environment."))]
    for key, body in params.items():
        if key not in fittable:
            raise InputError(
                f"fit.parameters: unknown parameter {key!r}{did_you_mean(str(key), fittable)}",
                where=where,
            )
        start[key] = float(model_leaf(cfg.model, key))
        bounds[key] = _bounds(where, key, body, start[key])
    if "head.K_h" in bounds and "head.K_hstf" not in bounds:
        # the stop law needs the suspension softer than its stops (the config's values are
        # checked so); a fit free to cross them ran K_h to 5 x K_hstf without a word. The
        # bound is lowered to K_hstf (a fit that reaches it is reported at its bound)
        k_stf = float(model_leaf(cfg.model, "head.K_hstf"))
        lo, hi = bounds["head.K_h"]
        bounds["head.K_h"] = (lo, min(hi, k_stf))
    return params, bounds, start


def _split_and_windows(where: str, raw: dict) -> dict:
    kw: dict[str, Any] = {}
    split = _mapping(where, "fit.split", raw.get("split", {}) or {}, list(_SPLIT_KEYS))
    if "heldout_hz" in split:
        h = split["heldout_hz"]
        if not isinstance(h, list):
            raise InputError(f"fit.split.heldout_hz must be a list, got {h!r}", where=where)
        kw["heldout_hz"] = tuple(_num(where, "fit.split.heldout_hz[]", x) for x in h)
    for k in ("fit_max_hz", "fit_min_hz"):
        if k in split:
            kw[k] = float(_num(where, f"fit.split.{k}", split[k], positive=k == "fit_max_hz"))
            if kw[k] < 0:
                raise InputError(f"fit.split.{k} must be >= 0 Hz, got {kw[k]!r}", where=where)
    win = _mapping(where, "fit.windows", raw.get("windows", {}) or {}, list(_WINDOW_KEYS))
    if "length_s" in win:
        kw["window_s"] = float(_num(where, "fit.windows.length_s", win["length_s"]))
    if "per_run" in win:
        kw["windows_per_run"] = _num(where, "fit.windows.per_run", win["per_run"], integer=True)
    if "skip_s" in win:
        kw["skip_s"] = float(_num(where, "fit.windows.skip_s", win["skip_s"], positive=False))
        if kw["skip_s"] < 0:
            raise InputError(
                f"fit.windows.skip_s must be >= 0 s, got {kw['skip_s']!r}", where=where
            )
    if "rate_hz" in win:
        kw["rate_hz"] = float(_num(where, "fit.windows.rate_hz", win["rate_hz"]))
    return kw


def _channels_and_bands(where: str, raw: dict) -> dict:
    kw: dict[str, Any] = {}
    if "channels" in raw:
        ch = raw["channels"]
        if not isinstance(ch, list) or not ch or any(c not in _CHANNELS for c in ch):
            raise InputError(
                f"fit.channels must be a list drawn from {list(_CHANNELS)}, got {ch!r}", where=where
            )
        if len(set(ch)) != len(ch):
            raise InputError(
                f"fit.channels names a channel twice, got {ch!r} (each is weighted once)",
                where=where,
            )
        kw["channels"] = tuple(ch)
    if "bands_hz" in raw:
        b = raw["bands_hz"]
        if not isinstance(b, list):
            raise InputError(f"fit.bands_hz must be an increasing list, got {b!r}", where=where)
        b = [float(_num(where, f"fit.bands_hz[{i}]", x)) for i, x in enumerate(b)]
        if any(hi <= lo for lo, hi in zip(b, b[1:])):
            raise InputError(f"fit.bands_hz must be an increasing list, got {b!r}", where=where)
        kw["bands_hz"] = tuple(b)
    return kw


def _optimiser(where: str, raw: dict) -> dict:
    kw: dict[str, Any] = {}
    opt = _mapping(where, "fit.optimiser", raw.get("optimiser", {}) or {}, list(_OPT_KEYS))
    if "max_iterations" in opt:
        kw["max_iterations"] = _num(
            where, "fit.optimiser.max_iterations", opt["max_iterations"], integer=True
        )
    if "tolerance" in opt:
        kw["tolerance"] = float(_num(where, "fit.optimiser.tolerance", opt["tolerance"]))
        if not kw["tolerance"] < 1:
            raise InputError(
                f"fit.optimiser.tolerance is a relative cost decrease: expected a value in"
                f" (0, 1), got {kw['tolerance']!r}",
                where=where,
            )
    return kw


def _switches(where: str, raw: dict) -> dict:
    kw: dict[str, Any] = {}
    if "output" in raw:
        if not isinstance(raw["output"], str):
            raise InputError(f"fit.output must be a path, got {raw['output']!r}", where=where)
        kw["output"] = Path(raw["output"])
    if "ram_smoothing" in raw:
        v = raw["ram_smoothing"]
        if v not in RAM_MODES:
            hint = (" (YAML reads an unquoted yes/no/on/off as true/false; write none to turn"
                    " the smoothing off)" if isinstance(v, bool) else "")
            raise InputError(
                f"fit.ram_smoothing must be one of {', '.join(RAM_MODES)}, got {v!r}{hint}",
                where=where,
            )
        kw["ram_smoothing"] = v
    if "start_offsets" in raw:
        v = raw["start_offsets"]
        if not isinstance(v, bool):
            raise InputError(f"fit.start_offsets must be true or false, got {v!r}", where=where)
        kw["start_offsets"] = v
    if "artefacts" in raw:
        v = raw["artefacts"]
        if v not in ARTEFACT_MODES:
            raise InputError(
                f"fit.artefacts must be one of {', '.join(ARTEFACT_MODES)}, got {v!r}",
                where=where,
            )
        kw["artefacts"] = v
    return kw


def parse_fit_spec(cfg: Config, *, dataset_override: str | None = None) -> FitSpec:
    """Check the config's `fit:` section (absent: defaults) into a FitSpec."""
    where = cfg.path
    raw: Any = cfg.sections.get("fit") or {}
    _mapping(where, "fit", raw, list(_KEYS))
    units = {
        sec + "." + k: u for sec, keys in config_value_names().items() for k, u in keys.items()
    }
    dataset = _dataset(cfg, raw, dataset_override)
    params, bounds, start = _parameters(cfg, raw, units)
    return FitSpec(
        dataset=dataset,
        parameters=tuple(params),
        bounds=bounds,
        start=start,
        units={k: units[k] for k in params},
        **_split_and_windows(where, raw),
        **_channels_and_bands(where, raw),
        **_optimiser(where, raw),
        **_switches(where, raw),
    )
