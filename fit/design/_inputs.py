"""Everything `python -m fit design` checks before it simulates anything: the options, the
fitted.json, the output folder, and where the noise model comes from."""

import difflib
import math
from pathlib import Path

import numpy as np

from pantojax import InputError

from .._ram import noise_sigma
from .._windows import run_ram
from ..diagnose.baseline import finite_number, fitted_values, read_fitted_json
from ..diagnose.effects import NAMES
from ._candidates import RIG_F_MAX_HZ, RIG_F_MIN_HZ, Grid, check_rig
from ._information import Point

# Sensor noise when neither a fitted.json nor a dataset gives one, m rms: the head LVDT and
# the frame DCDT of the thesis rig as the shipped synthetic sweep models them
# (datasets/bs129-sweep/README.md); the thesis gives no figure.
DEFAULT_SIGMA_M = {"frame_m": 2.0e-5, "head_rel_m": 1.5e-5, "base_m": 1.0e-5, "ram_m": 1.0e-5}


def check_options(args, spec) -> Grid:
    """Budget, grid and effects, or InputError naming the option."""
    if not (math.isfinite(args.budget_s) and args.budget_s > 0):
        raise InputError(
            f"must be a number of seconds > 0, got {args.budget_s:g}", where="--budget-s"
        )
    for d in args.durations_s:
        if not (math.isfinite(d) and d > spec.skip_s + spec.window_s):
            raise InputError(
                f"run duration {d:g} s is too short for the fit's windows: expected > skip_s +"
                f" length_s = {spec.skip_s + spec.window_s:g} s (fit.windows)",
                where="--durations-s",
            )
    if min(args.durations_s) > args.budget_s:
        raise InputError(
            f"impossible budget: {args.budget_s:g} s is shorter than the shortest run"
            f" ({min(args.durations_s):g} s, --durations-s)",
            where="--budget-s",
        )
    freqs = args.frequencies or [float(f) for f in range(int(RIG_F_MIN_HZ), int(RIG_F_MAX_HZ) + 1)]
    check_rig(Grid(tuple(freqs), tuple(args.amplitudes), tuple(args.durations_s)))
    fit_freqs = sorted({f for f in freqs if args.include_heldout or spec.role(f) == "fit"})
    if not fit_freqs:
        raise InputError(
            f"none of the frequencies {sorted(set(freqs))} Hz is one the configured fit would"
            " fit (fit.split); pass --include-heldout to plan them anyway",
            where="--frequencies",
        )
    grid = Grid(
        frequencies_hz=tuple(sorted(set(freqs))),
        amplitudes_m=tuple(sorted(set(args.amplitudes))),
        durations_s=tuple(sorted(set(args.durations_s))),
        chirps=((fit_freqs[0], fit_freqs[-1]),) if len(fit_freqs) > 1 else (),
    )
    effect_names(args.effects)
    return grid


def effect_names(raw: str | None) -> list[str]:
    """Comma-separated catalogue names, or InputError with a did-you-mean."""
    if not raw:
        return []
    names = [n.strip() for n in raw.split(",") if n.strip()]
    for n in names:
        if n not in NAMES:
            close = difflib.get_close_matches(n, NAMES, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise InputError(
                f"unknown effect {n!r}{hint} (expected names from: {', '.join(NAMES)})",
                where="--effects",
            )
    return names


def check_out(out: str | None) -> None:
    """--out must be new (or an empty folder): nothing a user wrote is overwritten."""
    if out is None:
        return
    p = Path(out)
    if p.exists() and (not p.is_dir() or any(p.iterdir())):
        raise InputError(
            f"{out} exists and is not an empty folder; choose another --out", where="--out"
        )
    if not p.parent.resolve().is_dir():
        raise InputError(f"the folder {str(p.parent)!r} above {out} does not exist", where="--out")


def read_fitted(path: str, spec) -> tuple[dict, dict]:
    """Fitted values (config key -> value) and the noise the fit's residuals give (channel
    -> m): the fit's residual variance per weighted sample over its channel scale."""
    vals = fitted_values(path, spec)
    doc = read_fitted_json(path)
    opt, win = doc.get("optimiser"), doc.get("windows")
    var = opt.get("residual_variance") if isinstance(opt, dict) else None
    win = win if isinstance(win, dict) else {}
    scale, chans = win.get("channel_scale_1_m"), win.get("channels")
    if not finite_number(var) or not var > 0:
        raise InputError(
            f"optimiser.residual_variance must be a number > 0, got {var!r} (expected a"
            " fitted.json written by python -m fit)",
            where=path,
        )
    if (
        not isinstance(scale, list)
        or not isinstance(chans, list)
        or len(scale) != len(chans)
        or any(not isinstance(c, str) for c in chans)
        or any(not finite_number(s) or not s > 0 for s in scale)
    ):
        raise InputError(
            f"windows.channel_scale_1_m must list one number > 0 per channel of"
            f" windows.channels, got {scale!r} for {chans!r}",
            where=path,
        )
    sigma = {c: math.sqrt(var) / s for c, s in zip(chans, scale)}
    missing = [c for c in spec.channels if c not in sigma]
    if missing:
        raise InputError(
            f"windows.channels {chans} lacks {missing} that the config fits", where=path
        )
    return vals, sigma


def data_noise(ds, channels) -> dict:
    """Sensor noise per channel from a dataset's own records: the median over runs of a
    difference-based estimate (fit._ram.noise_sigma), m."""
    out = {}
    for c in channels:
        s = [noise_sigma(r.channel(c)[np.isfinite(r.channel(c))]) for r in ds.runs]
        s = [x for x in s if math.isfinite(x) and x > 0]
        out[c] = float(np.median(s)) if s else DEFAULT_SIGMA_M[c]
    return out


def ram_noise(ds, spec) -> tuple[float, str]:
    """The ram sensor's noise, m, and where it came from: the fit's own estimate
    (`fit._windows.run_ram`: what its smoothing assumes) on each run of the data in hand,
    median over runs; the default where the dataset has none."""
    s = []
    for r in ds.runs if ds is not None else ():
        x = r.channel("ram_m")
        if np.isfinite(x).sum() > 16:
            s.append(
                run_ram(r, "auto" if spec.ram_smoothing == "none" else spec.ram_smoothing).sigma_m
            )
    s = [x for x in s if math.isfinite(x) and x > 0]
    if not s:
        return DEFAULT_SIGMA_M["ram_m"], "default (fit.design._inputs.DEFAULT_SIGMA_M)"
    return float(np.median(s)), "the fit's ram-noise estimate on the records in hand, median"


def design_point(args, spec, ds) -> Point:
    """Where the information is taken and how it is weighted, with its sources."""
    if args.fitted:
        vals, sigma = read_fitted(args.fitted, spec)
        src = {
            "values": f"fitted ({args.fitted})",
            "noise": f"the fit's residuals ({args.fitted}: optimiser.residual_variance over"
            " windows.channel_scale_1_m), as its Gauss-Newton standard errors assume",
        }
    else:
        vals = dict(spec.start)
        if args.data and ds is not None:
            sigma = data_noise(ds, spec.channels)
            src = {"noise": f"difference-based estimate on the records of {args.data}"}
        else:
            sigma = {c: DEFAULT_SIGMA_M[c] for c in spec.channels}
            src = {"noise": "defaults (fit.design._inputs.DEFAULT_SIGMA_M, docs/design.md)"}
        src["values"] = "configured (the fit's starting values)"
    if args.fitted or args.data:
        sigma["ram_m"], src["ram_noise"] = ram_noise(ds, spec)
    else:
        sigma["ram_m"] = DEFAULT_SIGMA_M["ram_m"]
        src["ram_noise"] = "default (fit.design._inputs.DEFAULT_SIGMA_M)"
    return Point(values=vals, sigma_m=sigma, source=src)
