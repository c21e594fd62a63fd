"""`python -m pantojax study {grid,chapter2,sensitivity,scale}`: vmapped studies.

grid         a grid over parameters x frequency x amplitude, metrics per point
chapter2     the thesis's Chapter 2 studies (Figs. 2.10-2.23) with claims checked
sensitivity  elasticities of response metrics over a frequency sweep (jax.jacfwd)
scale        many random parameter sets x a sweep in one chunked call, timed
"""

import argparse
import math
import sys

import numpy as np

from .._config import load_config
from .._errors import InputError
from ._options import numbers, positive
from ._parser import check_new_file, emit_json
from ._study_checks import (
    amplitudes,
    check_contact,
    check_relations,
    check_times,
    chunk_size,
    cluster_of,
    height_of,
    held_uplift,
    out_dir,
    param,
    run_options,
    sayer,
    sensitivity_keys,
    solver_options,
)
from ._study_parser import build as build

HELP = "vmapped sensitivity studies (Chapter 2 reproductions, gradient sensitivities)"

_GRID_METRICS = (
    ("loss_of_contact_fraction", "lost", "{:7.3f}"),
    ("contact_force_peak_N", "Fc_pk_N", "{:8.1f}"),
    ("contact_force_std_N", "Fc_sd_N", "{:8.1f}"),
    ("separation_max_m", "sep_m", "{:7.4f}"),
    ("frame_peak_m", "frame_m", "{:7.4f}"),
    ("suspension_force_peak_N", "Fh_pk_N", "{:8.1f}"),
)

# The most parameter sets one scale study draws.
MAX_SETS = 1_000_000


def run(args: argparse.Namespace) -> int:
    if args.study is None:
        args._parser.print_help(sys.stderr)
        raise InputError(
            "choose a study: grid, chapter2, sensitivity or scale", where="python -m pantojax study"
        )
    return {
        "grid": _run_grid,
        "chapter2": _run_chapter2,
        "sensitivity": _run_sensitivity,
        "scale": _run_scale,
    }[args.study](args)


def _finish_failures(res, say) -> int:
    bad = np.flatnonzero(~res.columns["ok"].astype(bool))
    if bad.size == 0:
        return 0
    i = bad[0]
    print(
        f"error: {bad.size} of {len(res)} points did not finish (their metrics are "
        f"empty); the first at {res.columns['frequency_hz'][i]:g} Hz, "
        f"{res.columns['amplitude_m'][i]:g} m: raise --max-steps or loosen --rtol",
        file=sys.stderr,
    )
    return 1


def _solved(args, say, solve):
    """`solve(executor)` in this process, or on the --cluster; a chunk that failed there ends
    in one `error:` line naming it, and None."""
    from ..studies import ChunkError

    with cluster_of(args) as ex:
        if ex is not None:
            say(f"cluster: {ex.describe()}")
        try:
            return solve(ex)
        except ChunkError as e:
            print(f"error: {e}", file=sys.stderr)
            return None


def _print_grid(res) -> None:
    keys = list(res.param_keys)
    head = (
        [f"{k:>14}" for k in keys]
        + [f"{'freq_hz':>8}", f"{'amp_m':>7}"]
        + [f"{lab:>8}" for _, lab, _ in _GRID_METRICS]
    )
    print(" ".join(head))
    for row in res.rows():
        cells = [f"{row[k]:14.6g}" for k in keys]
        cells += [f"{row['frequency_hz']:8.3g}", f"{row['amplitude_m']:7.4f}"]
        for m, _, fmt in _GRID_METRICS:
            v = row[m]
            cells.append(f"{'-':>8}" if v is None else fmt.format(v).rjust(8))
        print(" ".join(cells))


def _run_grid(args) -> int:
    from ..studies import grid_points, plot_grid, run_study, write_grid

    cfg = load_config(args.config)
    params = dict(param(t) for t in args.param)
    if len(params) != len(args.param):
        raise InputError("a key is given twice", where="--param")
    check_relations(cfg.model, params)
    freqs = positive(numbers(args.freq, "--freq"), "--freq")
    amps = amplitudes(args, numbers(args.amplitude, "--amplitude"), allow_zero=True)
    chunk, height, opts, out = run_options(args, cfg)
    n = int(np.prod([len(v) for v in params.values()] or [1])) * len(freqs) * len(amps)
    say = sayer(args)
    say(f"grid: {n} points in chunks of {chunk}")
    res = _solved(
        args,
        say,
        lambda ex: run_study(
            cfg.model,
            height=height,
            param_sets=grid_points(params),
            frequencies=freqs,
            amplitudes=amps,
            duration=args.duration,
            settle=args.settle,
            sample_rate=args.sample_rate,
            contact=args.contact,
            stiffness=args.stiffness,
            damping=args.damping,
            suspension=args.suspension,
            hold_uplift=held_uplift(args, cfg),
            chunk_size=chunk,
            options=opts,
            batch=args.batch,
            progress=lambda d, t: say(f"  chunk {d}/{t}"),
            executor=ex,
        ),
    )
    if res is None:
        return 1
    res.settings["config"] = cfg.path
    written = write_grid(res, out) if out is not None else []
    if args.plot:
        plot_grid(res, args.plot)
        written.append(args.plot)
    if args.json:
        emit_json({**res.to_json(), "written": written})
    else:
        _print_grid(res)
        print(f"{len(res)} points in {res.settings['elapsed_s']:.1f} s")
        for w in written:
            print(f"wrote {w}")
    return _finish_failures(res, say)


def _run_chapter2(args) -> int:
    from ..studies import Chapter2Settings, chapter2, write_chapter2

    cfg = load_config(args.config)
    positive([args.stiffness], "--stiffness")
    positive([args.damping], "--damping", allow_zero=True)
    if not (math.isfinite(args.duration) and args.duration > 1.0):
        raise InputError(f"{args.duration:g} must be > 1 s", where="--duration")
    if not (math.isfinite(args.window) and 0 < args.window <= args.duration):
        raise InputError(f"{args.window:g} must lie in (0, --duration] s", where="--window")
    out = out_dir(args.out, args.overwrite)
    if args.plot:
        raise InputError("chapter2 writes its figures into --out DIR", where="--plot")
    settings = Chapter2Settings(
        height=cfg.height_m,
        stiffness=args.stiffness,
        damping=args.damping,
        duration=args.duration,
        window=args.window,
    )
    say = sayer(args)
    res = chapter2(cfg.model, settings, progress=lambda m: say(f"chapter2: {m}"))
    res.settings["config"] = cfg.path
    written = write_chapter2(res, out) if out is not None else []
    if args.json:
        emit_json({**res.to_json(), "written": written})
        return 0
    th = res.threshold
    print("Chapter 2 reproduced (python -m pantojax study chapter2)")
    print(f"adequacy: {th['criterion']}")
    print(
        f"  geometry only: first above at {_cm(th['first_inadequate_m']['geometry_only'])}, "
        f"above from {_cm(th['inadequate_from_m']['geometry_only'])}; stops + friction: "
        f"{_cm(th['first_inadequate_m']['full'])}, {_cm(th['inadequate_from_m']['full'])}"
    )
    for c in res.claims:
        mark = "agrees   " if c["agrees"] else "DISAGREES"
        print(f"[{mark}] Fig. {c['figure']}: {c['thesis']}\n             {c['measured']}")
    print(f"({res.settings['elapsed_s']:.0f} s)")
    for w in written:
        print(f"wrote {w}")
    return 0


def _cm(x):
    return "never" if x is None else f"{x * 100:g} cm"


def _run_sensitivity(args) -> int:
    from .._simulate import SolverOptions
    from ..studies import (
        plot_sensitivity,
        sensitivities,
        write_sensitivity,
    )

    cfg = load_config(args.config)
    freqs = positive(numbers(args.freq, "--freq"), "--freq")
    amplitudes(args, [args.amplitude])
    positive([args.force_width], "--force-width")
    if args.top < 1:  # the tables would come out empty
        raise InputError(f"{args.top} must be a whole number >= 1", where="--top")
    check_times(args)
    check_contact(args)
    chunk = chunk_size(args)
    height = height_of(args, cfg)
    base = solver_options(args)
    opts = SolverOptions(
        rtol=base.rtol, atol=base.atol, max_steps=base.max_steps, adjoint="forward"
    )
    keys = sensitivity_keys(args)
    out = out_dir(args.out, args.overwrite)
    check_new_file(args.plot, overwrite=args.overwrite)
    say = sayer(args)
    say(f"sensitivity: {len(keys)} parameters x {len(freqs)} frequencies (jacfwd)")
    try:
        res = sensitivities(
            cfg.model,
            height=height,
            frequencies=freqs,
            amplitude=args.amplitude,
            keys=keys,
            duration=args.duration,
            settle=args.settle,
            sample_rate=args.sample_rate,
            contact=args.contact,
            stiffness=args.stiffness,
            damping=args.damping,
            force_width=args.force_width,
            hold_uplift=held_uplift(args, cfg),
            chunk_size=chunk,
            options=opts,
        )
    except RuntimeError as e:
        print(f"error: {e}: raise --max-steps or loosen --rtol", file=sys.stderr)
        return 1
    res.settings["config"] = cfg.path
    doc = res.to_json()
    written = write_sensitivity(res, out) if out is not None else []
    if args.plot:
        plot_sensitivity(res, args.plot)
        written.append(args.plot)
    if args.json:
        emit_json({**doc, "written": written})
        return 0
    _print_ranking(res, args, freqs)
    print(f"({res.settings['elapsed_s']:.0f} s)")
    for w in written:
        print(f"wrote {w}")
    return 0


def _print_ranking(res, args, freqs) -> None:
    hold = res.settings["hold_uplift_N"]
    print(
        f"Elasticities d ln(metric) / d ln(parameter), {args.contact} contact, "
        f"{args.amplitude:g} m, {freqs[0]:g}-{freqs[-1]:g} Hz"
        + (f", uplift held at {hold:g} N" if hold is not None else ", PRETEN fixed")
    )
    for m in res.metrics:
        print(f"{m}  (RMS over frequency of the elasticity; largest, at Hz)")
        for i, r in enumerate(res.ranking(m)[: args.top]):
            rms, big = r["rms_elasticity"], r["largest_elasticity"]
            print(
                f"  {i + 1:2d}. {r['parameter']:16s} {_fmt(rms, sign=False):>9}  {_fmt(big):>9} at "
                f"{r['at_frequency_hz']:g}"
            )


def _fmt(x, sign=True):
    return "-" if x is None else (f"{x:+.3f}" if sign else f"{x:.3f}")


def _run_scale(args) -> int:
    from ..studies import SCALE_FREQUENCIES, plot_grid, scale_study, write_scale

    cfg = load_config(args.config)
    if not 1 <= args.n <= MAX_SETS:
        raise InputError(
            f"{args.n} must be a whole number >= 1 and at most {MAX_SETS} (every set's results"
            " are kept in memory: run a larger study as several, with other --seed values)",
            where="--n",
        )
    if args.seed < 0:
        raise InputError(f"{args.seed} must be a whole number >= 0", where="--seed")
    freqs = (
        SCALE_FREQUENCIES if args.freq is None else positive(numbers(args.freq, "--freq"), "--freq")
    )
    amplitudes(args, [args.amplitude])
    if not (math.isfinite(args.spread) and 0 <= args.spread < 1):
        raise InputError(f"{args.spread:g} must lie in [0, 1)", where="--spread")
    chunk, height, opts, out = run_options(args, cfg)
    say = sayer(args)
    say(f"scale: {args.n} parameter sets x {len(freqs)} frequencies in chunks of {chunk}")
    solved = _solved(
        args,
        say,
        lambda ex: scale_study(
            cfg.model,
            height=height,
            n=args.n,
            frequencies=freqs,
            amplitude=args.amplitude,
            duration=args.duration,
            settle=args.settle,
            sample_rate=args.sample_rate,
            chunk_size=chunk,
            spread=args.spread,
            seed=args.seed,
            hold_uplift=held_uplift(args, cfg),
            contact=args.contact,
            stiffness=args.stiffness,
            damping=args.damping,
            options=opts,
            batch=args.batch,
            progress=lambda d, t: say(f"  chunk {d}/{t}") if d % 10 == 0 or d == t else None,
            executor=ex,
        ),
    )
    if solved is None:
        return 1
    res, resources = solved
    res.settings["config"] = cfg.path
    written = write_scale(res, resources, out) if out is not None else []
    if args.plot:
        plot_grid(res, args.plot)
        written.append(args.plot)
    summary = {}
    for m in ("loss_of_contact_fraction", "contact_force_peak_N", "frame_peak_m"):
        v = res.columns[m][res.columns["ok"].astype(bool)]
        summary[m] = (
            {"min": float(np.min(v)), "median": float(np.median(v)), "max": float(np.max(v))}
            if v.size
            else None
        )
    if args.json:
        emit_json(
            {
                "resources": resources,
                "summary": summary,
                "settings": res.settings,
                "written": written,
            }
        )
    else:
        r = resources
        print(
            f"{r['points']} points ({r['parameter_sets']} parameter sets x "
            f"{r['frequencies']} frequencies), chunks of {r['chunk_size']}"
        )
        print(
            f"time {r['elapsed_s']:.1f} s wall, {r['cpu_s']:.1f} s CPU (compile about "
            f"{r['compile_s_estimate'] or 0:.0f} s), {r['points_per_s']:.1f} points/s, batch "
            f"{r['batch']}; peak memory {r['peak_rss_mb']:.0f} MB "
            f"(before {r['rss_before_mb']:.0f} MB)"
        )
        for w in written:
            print(f"wrote {w}")
    return _finish_failures(res, say)
