"""`python -m pantojax study {grid,chapter2,sensitivity,scale}`: vmapped studies.

grid         a grid over parameters x frequency x amplitude, metrics per point
chapter2     the thesis's Chapter 2 studies (Figs. 2.10-2.23) with claims checked
sensitivity  elasticities of response metrics over a frequency sweep (jax.jacfwd)
scale        many random parameter sets x a sweep in one chunked call, timed
"""

import argparse
import math
import os
import sys

import numpy as np

from ._config import _SCHEMA, load_config
from ._errors import InputError
from ._geometry import height_range
from ._loads import RAM_STROKE_M
from ._output import check_output_dir
from .cli import Parser, add_common, check_new_file, emit_json

HELP = "vmapped sensitivity studies (Chapter 2 reproductions, gradient sensitivities)"

_GRID_METRICS = (
    ("loss_of_contact_fraction", "lost", "{:7.3f}"),
    ("contact_force_peak_N", "Fc_pk_N", "{:8.1f}"),
    ("contact_force_std_N", "Fc_sd_N", "{:8.1f}"),
    ("separation_max_m", "sep_m", "{:7.4f}"),
    ("frame_peak_m", "frame_m", "{:7.4f}"),
    ("suspension_force_peak_N", "Fh_pk_N", "{:8.1f}"),
)


# --------------------------------------------------------------------------------------
# Parsing and checking options (bad input -> InputError naming the option and the value)


def _numbers(text: str, where: str) -> list[float]:
    try:
        vals = [float(x) for x in str(text).split(",") if x.strip() != ""]
    except ValueError:
        raise InputError(
            f"{text!r} is not a comma-separated list of numbers", where=where
        ) from None
    if not vals:
        raise InputError(f"{text!r} holds no numbers", where=where)
    for v in vals:
        if not math.isfinite(v):
            raise InputError(f"{text!r}: {v!r} is not finite", where=where)
    return vals


def _positive(vals, where, *, allow_zero=False):
    for v in np.atleast_1d(vals):
        if not (v >= 0 if allow_zero else v > 0):
            need = ">= 0" if allow_zero else "> 0"
            raise InputError(f"{v:g} must be {need}", where=where)
    return vals


def _param(text: str, where: str = "--param") -> tuple[str, list[float]]:
    from .studies import check_keys

    if "=" not in text:
        raise InputError(f"{text!r} must be KEY=V1,V2,... (e.g. head.B_hc=0,10,20)", where=where)
    key, vals = text.split("=", 1)
    key = key.strip()
    try:
        check_keys([key], where=where)
    except InputError as e:
        raise InputError(str(e).split(": ", 1)[1] + f" (in {text!r})", where=where) from None
    values = _numbers(vals, f"{where} {key}")
    sec, name = key.split(".")
    check = _SCHEMA.get(sec, {}).get(name, (None, None, "any"))[2]
    if key in ("wire.stiffness", "operating.height") or check == "positive":
        _positive(values, f"{where} {key}")
    elif key == "wire.damping" or check == "non-negative":
        _positive(values, f"{where} {key}", allow_zero=True)
    return key, values


def _out_dir(path: str | None, overwrite: bool) -> str | None:
    if path is not None:
        check_output_dir(path, what="--out", overwrite=overwrite)
    return path


def _amplitudes(args, vals, where="--amplitude", *, allow_zero=False):
    """Excitation amplitudes, m: >= 0 (or > 0), within the rig's ram stroke when the rig's
    ram drives, and within the frame's reach (0.5 m) for a moving wire or spring support."""
    _positive(vals, where, allow_zero=allow_zero)
    rig = getattr(args, "contact", "rig") == "rig"
    limit, what = (RAM_STROKE_M, "the rig's ram stroke") if rig else (0.5, "the frame's reach")
    for v in np.atleast_1d(vals):
        if v > limit:
            raise InputError(
                f"{v:g} m is beyond {what} (amplitudes up to {limit:g} m)", where=where
            )
    return vals


def _make_out(path: str | None) -> None:
    if path is not None:
        os.makedirs(path, exist_ok=True)


def _height(args, cfg) -> float:
    h = cfg.height_m if args.height is None else float(args.height)
    lo, hi = height_range(cfg.model.frame)
    if not (math.isfinite(h) and lo < h < hi):
        raise InputError(
            f"height {h:g} m is outside the reachable range {lo:.3f} < y_c < "
            f"{hi:.3f} m of {cfg.path}",
            where="--height",
        )
    return h


def _check_times(args) -> None:
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise InputError(f"{args.duration:g} must be > 0 s", where="--duration")
    if not (math.isfinite(args.settle) and 0 <= args.settle < args.duration):
        raise InputError(
            f"{args.settle:g} must lie in [0, --duration = {args.duration:g}) s", where="--settle"
        )
    if not (math.isfinite(args.sample_rate) and args.sample_rate > 0):
        raise InputError(f"{args.sample_rate:g} must be > 0 Hz", where="--sample-rate")
    if args.duration * args.sample_rate > 2_000_000:
        raise InputError(
            f"{args.duration:g} s at {args.sample_rate:g} Hz is more than 2e6 samples a run",
            where="--sample-rate",
        )


def _check_contact(args) -> None:
    if getattr(args, "stiffness", None) is not None:
        _positive([args.stiffness], "--stiffness")
    if getattr(args, "damping", None) is not None:
        _positive([args.damping], "--damping", allow_zero=True)


def _chunk(args) -> int:
    if args.chunk_size < 1:
        raise InputError(f"{args.chunk_size} must be a whole number >= 1", where="--chunk-size")
    return args.chunk_size


def _hold(args, cfg):
    if args.fixed_preten:
        return None
    return cfg.uplift_target_N


def _say(args):
    quiet = args.json

    def say(*msg):
        if not quiet:
            print(*msg, file=sys.stderr, flush=True)

    return say


def _options(args):
    from ._simulate import SolverOptions

    for name in ("rtol", "atol"):
        v = getattr(args, name)
        if not (math.isfinite(v) and 0 < v < 1):
            raise InputError(f"{v:g} must lie in (0, 1)", where=f"--{name}")
    if args.max_steps < 1:
        raise InputError(f"{args.max_steps} must be >= 1", where="--max-steps")
    return SolverOptions(rtol=args.rtol, atol=args.atol, max_steps=args.max_steps)


# --------------------------------------------------------------------------------------
# Parser


def _common(
    p,
    *,
    duration,
    settle,
    sample_rate,
    contacts=("wire", "spring", "rig"),
    contact="wire",
    out_help="write results (CSV, JSON, figures) into this folder",
):
    from .studies import WIRE_DAMPING, WIRE_STIFFNESS

    add_common(p)
    p.add_argument("--out", metavar="DIR", help=out_help)
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="let --out / --plot write into an existing folder or over a file",
    )
    p.add_argument("--height", type=float, help="operating height, m (default: the config's)")
    p.add_argument(
        "--duration",
        type=float,
        default=duration,
        help="seconds simulated from rest (default: %(default)s)",
    )
    p.add_argument(
        "--settle",
        type=float,
        default=settle,
        help="metrics use t >= settle, s (default: %(default)s)",
    )
    p.add_argument(
        "--sample-rate",
        type=float,
        default=sample_rate,
        help="samples per second the metrics see (default: %(default)s)",
    )
    p.add_argument(
        "--contact",
        choices=contacts,
        default=contact,
        help="wire: one-sided moving wire; spring: two-sided spring; rig: the "
        "test rig's ram (default: %(default)s)",
    )
    p.add_argument(
        "--stiffness",
        type=float,
        default=WIRE_STIFFNESS,
        help="wire / spring contact stiffness, N/m (default: %(default)g)",
    )
    p.add_argument(
        "--damping",
        type=float,
        default=WIRE_DAMPING,
        help="wire / spring contact damping, N s/m (default: %(default)g)",
    )
    p.add_argument(
        "--fixed-preten",
        action="store_true",
        help="keep PRETEN as it is when a parameter changes (default: re-solve "
        "it for the config's calibrate_uplift, if the config has one)",
    )


def _batch_opt(p):
    p.add_argument(
        "--batch",
        choices=("vmap", "map"),
        default="vmap",
        help="inside a chunk: vmap (lockstep, for accelerators) or map (one point after "
        "another, often faster on a CPU) (default: %(default)s)",
    )


def _solver_opts(p):
    p.add_argument("--rtol", type=float, default=1e-6, help="solver rtol (default: %(default)g)")
    p.add_argument("--atol", type=float, default=1e-9, help="solver atol (default: %(default)g)")
    p.add_argument(
        "--max-steps", type=int, default=400_000, help="solver steps per run (default: %(default)s)"
    )


def build(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="study", metavar="STUDY", parser_class=Parser)
    p.set_defaults(_parser=p)

    g = sub.add_parser(
        "grid",
        help="parameters x frequency x amplitude, metrics per point",
        description="A grid over parameter leaves (config keys) x frequency x "
        "amplitude, solved in fixed-size vmapped chunks; one row "
        "of metrics per point.",
    )
    _common(g, duration=5.0, settle=1.0, sample_rate=500.0)
    g.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="a parameter and its values, e.g. head.B_hc=0,10,20 (repeatable; "
        "keys: config section.key, or wire.stiffness, wire.damping, "
        "operating.height)",
    )
    g.add_argument("--freq", default="1,3,5", help="frequencies, Hz (default: %(default)s)")
    g.add_argument("--amplitude", default="0.01", help="amplitudes, m (default: %(default)s)")
    g.add_argument(
        "--suspension",
        choices=("stops", "linear"),
        default="stops",
        help="the stop law (3.1) or the linear K_h spring at the same preload",
    )
    g.add_argument(
        "--chunk-size",
        type=int,
        default=32,
        help="points per compiled vmapped solve (default: %(default)s)",
    )
    _batch_opt(g)
    _solver_opts(g)

    c = sub.add_parser(
        "chapter2",
        help="the thesis's Chapter 2 studies (Figs. 2.10-2.23)",
        description="Nonlinear against linear model (Figs. 2.10-2.15), stops "
        "against a linear suspension (2.16-2.17), Coulomb friction "
        "(2.18-2.21), all baseline nonlinearities (2.22-2.23); "
        "tables, figures and the thesis's claims checked.",
    )
    add_common(c)
    c.add_argument(
        "--out",
        metavar="DIR",
        help="write figures, tables (CSV) and chapter2.json into this folder",
    )
    c.add_argument(
        "--overwrite",
        action="store_true",
        help="let --out write into an existing, non-empty folder",
    )
    from .studies import Chapter2Settings

    d = Chapter2Settings()
    c.add_argument(
        "--stiffness",
        type=float,
        default=d.stiffness,
        help="wire contact stiffness, N/m (default: %(default)g)",
    )
    c.add_argument(
        "--damping",
        type=float,
        default=d.damping,
        help="wire contact damping, N s/m (default: %(default)g)",
    )
    c.add_argument(
        "--duration",
        type=float,
        default=d.duration,
        help="seconds simulated (default: %(default)s)",
    )
    c.add_argument(
        "--window",
        type=float,
        default=d.window,
        help="seconds of head trajectory the linear-model comparison uses (default: %(default)s)",
    )

    s = sub.add_parser(
        "sensitivity",
        help="elasticities over a frequency sweep (jacfwd)",
        description="Elasticities d ln(metric) / d ln(parameter) of the RMS "
        "contact-force variation, a smoothed loss-of-contact "
        "fraction, the smoothed peak frame amplitude and peak "
        "head-suspension force, for every physical parameter, by "
        "forward-mode autodiff through the solve.",
    )
    _common(
        s,
        duration=4.0,
        settle=2.0,
        sample_rate=500.0,
        contacts=("spring", "rig", "wire"),
        contact="spring",
    )
    s.add_argument(
        "--freq", default="1,2,3,4,5,6,7,8,9,10", help="frequencies, Hz (default: %(default)s)"
    )
    s.add_argument(
        "--amplitude", type=float, default=0.01, help="amplitude, m (default: %(default)s)"
    )
    s.add_argument(
        "--params",
        help="comma-separated config keys (default: every physical "
        "parameter of frame, head and rig)",
    )
    s.add_argument(
        "--force-width",
        type=float,
        default=5.0,
        help="width of the smoothed loss-of-contact step, N (default: %(default)s)",
    )
    s.add_argument(
        "--top", type=int, default=8, help="parameters shown per metric (default: %(default)s)"
    )
    s.add_argument(
        "--chunk-size",
        type=int,
        default=10,
        help="frequencies per compiled call (default: %(default)s)",
    )
    _solver_opts(s)

    k = sub.add_parser(
        "scale",
        help="N random parameter sets x 17 frequencies, timed",
        description="N random parameter sets (K_h, B_h, B_hc, BRKWY, m_h, "
        "B_b, B_bc log-uniform within +-20 %%) x 17 frequencies "
        "(1-9 Hz) in one chunked, vmapped call; prints the time "
        "and the process's peak memory.",
    )
    _common(k, duration=3.0, settle=1.0, sample_rate=500.0)
    k.add_argument("--n", type=int, default=50, help="parameter sets (default: %(default)s)")
    k.add_argument("--freq", help="frequencies, Hz (default: 1 to 9 in 0.5 Hz steps)")
    k.add_argument(
        "--amplitude", type=float, default=0.005, help="amplitude, m (default: %(default)s)"
    )
    k.add_argument(
        "--spread",
        type=float,
        default=0.2,
        help="relative spread of the parameters (default: %(default)s)",
    )
    k.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    k.add_argument(
        "--chunk-size",
        type=int,
        default=64,
        help="points per compiled vmapped solve (default: %(default)s)",
    )
    _batch_opt(k)
    _solver_opts(k)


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


# --------------------------------------------------------------------------------------
# The studies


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
    from .studies import plot_grid, run_study

    cfg = load_config(args.config)
    params = dict(_param(t) for t in args.param)
    if len(params) != len(args.param):
        raise InputError("a key is given twice", where="--param")
    freqs = _positive(_numbers(args.freq, "--freq"), "--freq")
    amps = _amplitudes(args, _numbers(args.amplitude, "--amplitude"), allow_zero=True)
    _check_times(args)
    _check_contact(args)
    chunk = _chunk(args)
    height = _height(args, cfg)
    opts = _options(args)
    out = _out_dir(args.out, args.overwrite)
    check_new_file(args.plot, overwrite=args.overwrite)
    n = int(np.prod([len(v) for v in params.values()] or [1])) * len(freqs) * len(amps)
    say = _say(args)
    say(f"grid: {n} points in chunks of {chunk}")
    from .studies import grid_points

    res = run_study(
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
        hold_uplift=_hold(args, cfg),
        chunk_size=chunk,
        options=opts,
        batch=args.batch,
        progress=lambda d, t: say(f"  chunk {d}/{t}"),
    )
    res.settings["config"] = cfg.path
    written = []
    if out is not None:
        _make_out(out)
        res.write_csv(os.path.join(out, "grid.csv"))
        res.write_json(os.path.join(out, "grid.json"))
        plot_grid(res, os.path.join(out, "grid.png"))
        written += [os.path.join(out, f) for f in ("grid.csv", "grid.json", "grid.png")]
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
    from .studies import Chapter2Settings, chapter2, plot_chapter2

    cfg = load_config(args.config)
    _positive([args.stiffness], "--stiffness")
    _positive([args.damping], "--damping", allow_zero=True)
    if not (math.isfinite(args.duration) and args.duration > 1.0):
        raise InputError(f"{args.duration:g} must be > 1 s", where="--duration")
    if not (math.isfinite(args.window) and 0 < args.window <= args.duration):
        raise InputError(f"{args.window:g} must lie in (0, --duration] s", where="--window")
    out = _out_dir(args.out, args.overwrite)
    if args.plot:
        raise InputError("chapter2 writes its figures into --out DIR", where="--plot")
    settings = Chapter2Settings(
        height=cfg.height_m,
        stiffness=args.stiffness,
        damping=args.damping,
        duration=args.duration,
        window=args.window,
    )
    say = _say(args)
    res = chapter2(cfg.model, settings, progress=lambda m: say(f"chapter2: {m}"))
    res.settings["config"] = cfg.path
    written = []
    if out is not None:
        import json

        _make_out(out)
        with open(os.path.join(out, "chapter2.json"), "w") as fh:
            json.dump(res.to_json(), fh, indent=1, allow_nan=False)
            fh.write("\n")
        written.append("chapter2.json")
        for name, rows in res.tables.items():
            _write_rows(os.path.join(out, f"{name}.csv"), rows)
            written.append(f"{name}.csv")
        written += plot_chapter2(res, out)
        written = [os.path.join(out, w) for w in written]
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


def _write_rows(path, rows) -> None:
    names: list[str] = []
    for r in rows:
        names += [k for k in r if k not in names]
    with open(path, "w") as fh:
        fh.write(",".join(names) + "\n")
        for r in rows:
            fh.write(",".join("" if r.get(k) is None else str(r.get(k)) for k in names) + "\n")


def _run_sensitivity(args) -> int:
    from ._simulate import SolverOptions
    from .studies import check_keys, physical_keys, plot_sensitivity, sensitivities

    cfg = load_config(args.config)
    freqs = _positive(_numbers(args.freq, "--freq"), "--freq")
    _amplitudes(args, [args.amplitude])
    _positive([args.force_width], "--force-width")
    _check_times(args)
    _check_contact(args)
    chunk = _chunk(args)
    height = _height(args, cfg)
    base = _options(args)
    opts = SolverOptions(
        rtol=base.rtol, atol=base.atol, max_steps=base.max_steps, adjoint="forward"
    )
    keys = physical_keys()
    if args.params:
        keys = [k.strip() for k in args.params.split(",") if k.strip()]
        check_keys(keys, where="--params")
        bad = [k for k in keys if k not in physical_keys()]
        if bad:
            raise InputError(
                f"{bad[0]!r} is not a physical parameter of the frame, head or rig",
                where="--params",
            )
    out = _out_dir(args.out, args.overwrite)
    check_new_file(args.plot, overwrite=args.overwrite)
    say = _say(args)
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
            hold_uplift=_hold(args, cfg),
            chunk_size=chunk,
            options=opts,
        )
    except RuntimeError as e:
        print(f"error: {e}: raise --max-steps or loosen --rtol", file=sys.stderr)
        return 1
    res.settings["config"] = cfg.path
    doc = res.to_json()
    written = []
    if out is not None:
        import json

        _make_out(out)
        with open(os.path.join(out, "sensitivity.json"), "w") as fh:
            json.dump(doc, fh, indent=1, allow_nan=False)
            fh.write("\n")
        _write_rows(os.path.join(out, "sensitivity.csv"), res.rows())
        rank_rows = [
            {"metric": m, "rank": i + 1, **r}
            for m in res.metrics
            for i, r in enumerate(res.ranking(m))
        ]
        _write_rows(os.path.join(out, "ranking.csv"), rank_rows)
        plot_sensitivity(res, os.path.join(out, "sensitivity.png"))
        written = [
            os.path.join(out, f)
            for f in ("sensitivity.json", "sensitivity.csv", "ranking.csv", "sensitivity.png")
        ]
    if args.plot:
        plot_sensitivity(res, args.plot)
        written.append(args.plot)
    if args.json:
        emit_json({**doc, "written": written})
        return 0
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
    print(f"({res.settings['elapsed_s']:.0f} s)")
    for w in written:
        print(f"wrote {w}")
    return 0


def _fmt(x, sign=True):
    return "-" if x is None else (f"{x:+.3f}" if sign else f"{x:.3f}")


def _run_scale(args) -> int:
    from .studies import SCALE_FREQUENCIES, scale_study

    cfg = load_config(args.config)
    if args.n < 1:
        raise InputError(f"{args.n} must be a whole number >= 1", where="--n")
    freqs = (
        SCALE_FREQUENCIES
        if args.freq is None
        else _positive(_numbers(args.freq, "--freq"), "--freq")
    )
    _amplitudes(args, [args.amplitude])
    if not (math.isfinite(args.spread) and 0 <= args.spread < 1):
        raise InputError(f"{args.spread:g} must lie in [0, 1)", where="--spread")
    _check_times(args)
    _check_contact(args)
    chunk = _chunk(args)
    height = _height(args, cfg)
    opts = _options(args)
    out = _out_dir(args.out, args.overwrite)
    check_new_file(args.plot, overwrite=args.overwrite)
    say = _say(args)
    say(f"scale: {args.n} parameter sets x {len(freqs)} frequencies in chunks of {chunk}")
    res, resources = scale_study(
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
        hold_uplift=_hold(args, cfg),
        contact=args.contact,
        stiffness=args.stiffness,
        damping=args.damping,
        options=opts,
        batch=args.batch,
        progress=lambda d, t: say(f"  chunk {d}/{t}") if d % 10 == 0 or d == t else None,
    )
    res.settings["config"] = cfg.path
    written = []
    if out is not None:
        import json

        _make_out(out)
        res.write_csv(os.path.join(out, "scale.csv"))
        with open(os.path.join(out, "resources.json"), "w") as fh:
            json.dump(resources, fh, indent=1, allow_nan=False)
            fh.write("\n")
        written = [os.path.join(out, f) for f in ("scale.csv", "resources.json")]
    if args.plot:
        from .studies import plot_grid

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
