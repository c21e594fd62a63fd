"""The baseline of the diagnosis: the configured fit, or a `fitted.json` read back."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from pantojax import InputError

from .._loss import (
    make_problem,
)
from .._optimise import COND_MAX, FitFailed, LMState
from .._run import (
    run_lm,
    short_name,
    start_nuisance,
)
from .._spec import FitSpec


@dataclasses.dataclass
class Baseline:
    prob: object
    u: np.ndarray
    values: dict  # key -> fitted value
    source: str
    iterations: int
    seconds: float
    # why the baseline may not represent the data: parameters that ended at their bounds,
    # an ill-conditioned or failed fit (the diagnosis goes on from where it got)
    at_bounds: tuple = ()
    ill_conditioned: bool = False
    note: str | None = None
    # the optimiser's end (fit._optimise.LMResult), for tests at the fitted point; None when
    # read from a file or stopped early
    result: object = dataclasses.field(default=None, repr=False, compare=False)


def _problem(model, effects, keys, bounds, prep, options):
    return make_problem(
        model,
        effects,
        list(keys),
        list(bounds),
        height=prep.height,
        channels=prep.spec.channels,
        scale=prep.scale,
        options=options,
    )


def read_fitted_json(path: str):
    """The JSON document at `path` (a `fitted.json`), or InputError saying why it cannot be
    read: missing, unreadable, not text, not JSON."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as e:
        raise InputError(f"cannot read fitted results: {e.strerror}", where=path) from None
    except json.JSONDecodeError as e:
        raise InputError(f"not valid JSON (line {e.lineno}: {e.msg})", where=path) from None
    except UnicodeDecodeError:
        raise InputError("not a text file (not UTF-8): expected a fitted.json",
                         where=path) from None
    except RecursionError:
        raise InputError("JSON nested too deeply: expected a fitted.json", where=path) from None


def finite_number(v) -> bool:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:  # an integer beyond any float
        return False


def fitted_offsets(path: str, spec: FitSpec) -> dict:
    """The sensors' offsets (channel -> m) that the fit in a `fitted.json` kept and took out
    of the records (`artefacts.sensor_offsets`, fit/_offsets.py); {} when it kept none or
    the file predates them."""
    doc = read_fitted_json(path)
    arte = doc.get("artefacts") if isinstance(doc, dict) else None
    so = arte.get("sensor_offsets") if isinstance(arte, dict) else None
    if not isinstance(so, dict) or so.get("kept") is not True:
        return {}
    offs = so.get("offsets_m")
    if not isinstance(offs, dict):
        raise InputError("artefacts.sensor_offsets.offsets_m must be a mapping of channels",
                         where=path)
    out = {}
    for c, v in offs.items():
        if c not in spec.channels:
            continue
        if not finite_number(v):
            raise InputError(f"artefacts.sensor_offsets.offsets_m.{c} must be a finite number,"
                             f" got {v!r:.40}", where=path)
        out[c] = float(v)
    return out


def fitted_values(path: str, spec: FitSpec) -> dict:
    """Fitted parameter values (config key -> value) from a `fitted.json`."""
    doc = read_fitted_json(path)
    params = doc.get("parameters") if isinstance(doc, dict) else None
    if not isinstance(params, dict):
        raise InputError("no 'parameters' mapping (expected a fitted.json)", where=path)
    by_key = {}
    for name, entry in params.items():
        if isinstance(entry, dict) and "value" in entry:
            key = entry.get("key", name)
            by_key[key if isinstance(key, str) else name] = entry["value"]
    out = {}
    for key in spec.parameters:
        v = by_key.get(key, by_key.get(short_name(key)))
        if v is None:
            raise InputError(
                f"parameters has no value for {key} (the config fits {list(spec.parameters)})",
                where=path,
            )
        if not finite_number(v):
            raise InputError(
                f"parameters.{key}.value must be a finite number, got {v!r:.40}", where=path
            )
        lo, hi = spec.bounds[key]
        if not lo <= v <= hi:  # a fit may end at a bound (fitted.json says at_bound)
            raise InputError(
                f"parameters.{key}.value = {v} lies outside the config's bounds [{lo}, {hi}]",
                where=path,
            )
        out[key] = float(v)
    return out


def fitted_elsewhere(path: str, ds) -> str | None:
    """A warning when a `fitted.json` was fitted to another dataset than `ds` (its name, its
    operating height where the file records one, or its runs differ), else None. Not an
    error: a fit of one day's records may serve as the baseline of another's."""
    try:
        doc = read_fitted_json(path)
    except InputError:
        return None  # fitted_values has said what is wrong with it
    was = doc.get("dataset") if isinstance(doc, dict) else None
    if not isinstance(was, dict):
        return None
    differ = []
    if was.get("name") != ds.name:
        differ.append(f"dataset {was.get('name')!r}, not {ds.name!r}")
    h = was.get("operating_height_m")
    if isinstance(h, int | float) and abs(h - ds.operating_height_m) > 1e-9:
        differ.append(f"at {h:g} m, not {ds.operating_height_m:g} m")
    runs = doc.get("runs")
    if isinstance(runs, list):
        had = {(r.get("id"), r.get("frequency_hz")) for r in runs if isinstance(r, dict)
               and isinstance(r.get("id"), str) and finite_number(r.get("frequency_hz"))}
        if had != {(r.id, r.frequency_hz) for r in ds.runs}:
            differ.append("other runs (ids or frequencies)")
    if not differ:
        return None
    return (
        f"warning: {path} was fitted to {'; '.join(differ)}: its values are taken as they"
        " stand, so what they leave unexplained here may be that difference"
    )


def baseline_fit(cfg, prep, W_fit, options, *, fitted=None, log=print,
                 free_offsets=False) -> Baseline:
    """The configured parameters fitted on the configured fit runs (in the diagnosis's
    windows), or read from a `fitted.json`. With `free_offsets` each window is fitted up to
    a constant per channel (`fit._loss.Problem.free_offsets`: a drifting recorder's offsets
    do not bend the parameters); the baseline's problem itself compares channels as they
    are."""
    spec = prep.spec
    keys = spec.parameters
    prob = _problem(cfg.model, (), keys, [spec.bounds[k] for k in keys], prep, options)
    if fitted is not None:
        vals = fitted_values(fitted, spec)
        u = np.asarray(prob.from_params(jnp.asarray([vals[k] for k in keys])))
        return Baseline(prob, u, vals, f"read from {fitted}", 0, 0.0)
    log(f"baseline fit: {', '.join(short_name(k) for k in keys)} on {len(prep.fit_ids)} runs ...")
    start = np.asarray([spec.start[k] for k in keys])
    u0 = np.asarray(prob.from_params(jnp.asarray(start)))
    V0 = start_nuisance(W_fit, spec.start_offsets)
    state = LMState(u=u0, V=V0, lam=1e-2, iteration=0, cost=math.nan, history=[])
    t0 = time.perf_counter()
    note = res = None
    try:
        res = run_lm(dataclasses.replace(prob, free_offsets=free_offsets), start, W_fit, spec,
                     state=state)
        u, iterations, reason = res.state.u, res.n_iterations, res.reason
        cv = res.covariance  # how far the normal matrix of the globals can be inverted
        ill = not cv.ok or bool(cv.not_identified) or not cv.condition <= COND_MAX
        note = cv.reason or None
    except FitFailed as e:
        if state.iteration == 0:
            raise InputError(f"{e}; check the starting values and bounds", where=cfg.path) from None
        # a lumped model that cannot represent the data can fail late in the fit: go on from
        # its last accepted point and say so
        u, iterations, reason, ill = state.u, state.iteration, f"stopped: {e}", True
        note = str(e)
    except np.linalg.LinAlgError as e:
        u, iterations, reason, ill = state.u, state.iteration, f"stopped: {e}", True
        note = f"singular normal matrix ({e})"
    p = np.asarray(prob.to_params(jnp.asarray(u)))
    vals = {k: float(v) for k, v in zip(keys, p)}
    at_bounds = tuple(
        short_name(k)
        for k in keys
        if near_bound(vals[k], *spec.bounds[k], 0.01)
    )
    secs = time.perf_counter() - t0
    log(f"  {reason} after {iterations} iterations ({secs:.0f} s)")
    if at_bounds or ill:
        how = f"at the bounds of {', '.join(at_bounds)}" if at_bounds else "ill-conditioned"
        log(f"  the baseline fit ended {how}; the diagnosis goes on from there")
    return Baseline(prob, u, vals, "fitted", iterations, secs, at_bounds, bool(ill), note,
                    res)


def refit_baseline(base: Baseline, W_fit, spec: FitSpec, log=print,
                   free_offsets=False) -> Baseline:
    """The baseline refitted on (cleaned) windows, started from its fitted values (a baseline
    read from a file, or one whose refit fails, stays as it was); `free_offsets` as in
    `baseline_fit`."""
    if base.source != "fitted":
        return base
    keys = spec.parameters
    start = np.asarray([base.values[k] for k in keys])
    try:
        res = run_lm(dataclasses.replace(base.prob, free_offsets=free_offsets), start, W_fit,
                     spec)
    except (FitFailed, np.linalg.LinAlgError) as e:
        log(f"  refit stopped ({e}); the baseline stays as it was")
        return base
    p = np.asarray(base.prob.to_params(jnp.asarray(res.state.u)))
    log(f"  {res.reason} after {res.n_iterations} iterations ({res.seconds:.0f} s)")
    return dataclasses.replace(
        base,
        u=res.state.u,
        values={k: float(v) for k, v in zip(keys, p)},
        iterations=base.iterations + res.n_iterations,
        seconds=base.seconds + res.seconds,
    )


def fixed_model(prob, u):
    """The (model, effects) base with the fitted leaves of `u` written in."""
    return prob.build(jnp.asarray(u))


def bound_side(x, lo, hi, margin) -> str | None:
    """"lower" or "upper" when x lies within `margin` of the log-range of that bound, else
    None (compared, not tested for equality with its clipped value: exp(log(x)) need not give
    x back)."""
    if float(x) <= _inside(lo, lo, hi, margin):
        return "lower"
    if float(x) >= _inside(hi, lo, hi, margin):
        return "upper"
    return None


def near_bound(x, lo, hi, margin) -> bool:
    """Whether x lies within `margin` of the log-range of either bound (`bound_side`)."""
    return bound_side(x, lo, hi, margin) is not None


def _inside(x, lo, hi, margin):
    """x clipped into [lo, hi] shrunk by `margin` of the log-range at each end (the fit's
    bounded log space saturates at the bounds themselves)."""
    a, b = math.log(lo), math.log(hi)
    x = max(float(x), 1e-300)
    return float(math.exp(min(max(math.log(x), a + margin * (b - a)), b - margin * (b - a))))
