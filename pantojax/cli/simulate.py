"""`python -m pantojax simulate`: one nonlinear run of the test rig (Sec. 3.5), written as a
run CSV of the `pantojax-traces/1` dataset format, with a summary and a figure like
Figs. 3.8-3.22 (ram, relative head motion, frame motion).
"""

import argparse
import math
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from .._errors import InputError
from .._loads import RAM_STROKE_M
from .._output import atomic_target
from ..data import read_ram_trace
from ._parser import add_common, check_new_file, emit_json

HELP = "one nonlinear simulation of the test rig, written as a dataset CSV"

MAX_AMPLITUDE_M = RAM_STROKE_M  # the rig's ram stroke
MAX_SAMPLES = 2_000_000
# Written in this order; the format requires the first four and keeps the rest.
COLUMNS = (
    "ram_m",
    "head_rel_m",
    "frame_m",
    "base_m",
    "accel_m_s2",
    "contact_force_N",
    "suspension_force_N",
)


def build(p: argparse.ArgumentParser) -> None:
    add_common(p)
    p.add_argument("--freq", type=float, help="ram frequency, Hz (default 6)")
    p.add_argument("--amplitude", type=float, help="ram amplitude, m (default 0.005)")
    p.add_argument("--phase", type=float, help="ram phase, rad (default 0)")
    p.add_argument("--duration", type=float, help="simulated time, s (default 20, or the trace)")
    p.add_argument(
        "--sample-rate", type=float,
        help="saved samples per second (default 500; a trace's run is saved at its own times)"
    )
    p.add_argument(
        "--ram-trace",
        metavar="FILE",
        help="drive the ram with a recorded trace instead of a sine: a CSV with columns t_s and"
        " ram_m (a dataset run file will do); ram_m is the change from rest, so the run starts"
        " at rest and its first sample should be near 0. Saved at the trace's own times.",
    )
    p.add_argument("--out", metavar="FILE", help="write the run as a dataset CSV")
    p.add_argument(
        "--overwrite", action="store_true", help="let --out and --plot replace existing files"
    )
    p.add_argument(
        "--max-steps", type=int, default=400_000, help="solver step limit (default 400000)"
    )


def _finite(where: str, x: float, what: str) -> None:
    if not math.isfinite(x):
        raise InputError(f"must be a finite number ({what}), got {x!r}", where=where)


def _check_args(args: argparse.Namespace) -> None:
    """Every command-line value, before anything is computed or written (the sine's
    defaults filled in)."""
    sine = {"--freq": args.freq, "--amplitude": args.amplitude, "--phase": args.phase}
    if args.ram_trace is not None and args.sample_rate is not None:
        raise InputError("a --ram-trace run is saved at the trace's own times; leave"
                         " --sample-rate out (resample the trace to change them)",
                         where="--sample-rate")
    if args.ram_trace is not None and any(v is not None for v in sine.values()):
        given = [k for k, v in sine.items() if v is not None]
        raise InputError(f"{' and '.join(given)} set{'s' if len(given) == 1 else ''} the sine"
                         " ram, and --ram-trace drives the ram with a trace instead; give"
                         " one or the other", where=given[0])
    args.sample_rate = 500.0 if args.sample_rate is None else args.sample_rate
    args.freq = 6.0 if args.freq is None else args.freq
    args.amplitude = 0.005 if args.amplitude is None else args.amplitude
    args.phase = 0.0 if args.phase is None else args.phase
    _finite("--freq", args.freq, "Hz")
    if not args.freq > 0:
        raise InputError(f"the frequency must be > 0 Hz, got {args.freq:g}", where="--freq")
    _finite("--amplitude", args.amplitude, "m")
    if not 0 <= args.amplitude <= MAX_AMPLITUDE_M:
        raise InputError(
            f"the amplitude must be between 0 and {MAX_AMPLITUDE_M:g} m (the ram's stroke;"
            f" use --phase for the sign), got {args.amplitude:g} m",
            where="--amplitude",
        )
    _finite("--phase", args.phase, "rad")
    if args.duration is not None:
        _finite("--duration", args.duration, "s")
        if not args.duration > 0:
            raise InputError(f"must be > 0 s, got {args.duration:g}", where="--duration")
    _finite("--sample-rate", args.sample_rate, "Hz")
    if not args.sample_rate > 0:
        raise InputError(f"must be > 0 Hz, got {args.sample_rate:g}", where="--sample-rate")
    if args.ram_trace is None and not args.sample_rate > 2 * args.freq:
        raise InputError(
            f"{args.sample_rate:g} Hz cannot resolve a {args.freq:g} Hz ram (it must exceed"
            f" twice the frequency)",
            where="--sample-rate",
        )
    duration = 20.0 if args.duration is None else args.duration
    if args.ram_trace is None and duration * args.sample_rate + 1 > MAX_SAMPLES:
        raise InputError(
            f"{duration:g} s at {args.sample_rate:g} Hz is more than {MAX_SAMPLES} samples",
            where="--duration",
        )
    if args.max_steps < 1:
        raise InputError(f"must be >= 1, got {args.max_steps}", where="--max-steps")
    check_new_file(args.out, overwrite=args.overwrite, what="--out")
    check_new_file(args.plot, overwrite=args.overwrite, what="--plot")
    if args.out is not None and args.plot is not None:
        if Path(args.out).resolve() == Path(args.plot).resolve():
            raise InputError("--out and --plot name the same file", where="--plot")


def _simulate(args, cfg):
    import pantojax as pj

    opts = pj.SolverOptions(max_steps=args.max_steps)
    if args.ram_trace is not None:
        t, r = read_ram_trace(args.ram_trace, stroke_m=MAX_AMPLITUDE_M)
        if args.duration is not None:
            keep = t <= t[0] + args.duration + 1e-12
            if keep.sum() < 4:
                raise InputError(
                    f"{args.duration:g} s keeps fewer than 4 samples of {args.ram_trace}",
                    where="--duration",
                )
            if args.duration > (t[-1] - t[0]) + float(np.median(np.diff(t))) * 1.5:
                raise InputError(
                    f"{args.duration:g} s is longer than {args.ram_trace}, which lasts"
                    f" {t[-1] - t[0]:g} s; leave --duration out to run the whole trace",
                    where="--duration",
                )
            t, r = t[keep], r[keep]
        lo, hi = np.percentile(r, [0.5, 99.5])
        if abs(float(np.mean(r))) > 0.25 * float(hi - lo):  # mean beyond half the half-range
            print(
                f"warning: --ram-trace: its ram_m's mean is {1e3 * float(np.mean(r)):.3g} mm,"
                f" off the middle of its {1e3 * float(hi - lo):.3g} mm range of motion: ram_m"
                " is the change from rest and the run starts at rest, so the ram steps to"
                " its first sample at t = 0 and pushes on the head throughout; subtract the"
                " reading at rest",
                file=sys.stderr,
            )
        load, ts = pj.RamLoad(pj.trace(t, r)), t
        ram = f"trace {args.ram_trace}"
    else:
        load = pj.RamLoad(pj.Sine(args.amplitude, args.freq, args.phase))
        duration = 20.0 if args.duration is None else args.duration
        n = int(round(duration * args.sample_rate)) + 1
        ts = np.arange(n) / args.sample_rate
        ram = "sine"
    name = Path(args.out).stem if args.out else f"{args.freq:g} Hz"
    t0 = time.perf_counter()
    sim = pj.simulate(
        cfg.model, load, height=cfg.height_m, ts=ts, options=opts, throw=False, name=name
    )
    channels = {k: np.asarray(v) for k, v in sim.channels.items()}
    wall = time.perf_counter() - t0
    return sim, np.asarray(ts), channels, wall, ram


def _summary(args, cfg, sim, ts, ch, wall, ram) -> dict:
    from .._loads import RamLoad, Sine
    from .._rig import equilibrium
    from .._simulate import message

    eq = equilibrium(cfg.model, cfg.height_m, RamLoad(Sine(0.0, 1.0)))
    z = ch["head_rel_m"] + float(eq.z)
    reached = np.all(np.isfinite(np.stack([ch[c] for c in COLUMNS])), axis=0)
    return {
        "config": args.config,
        "out": args.out,
        "plot": args.plot,
        "ram": ram,
        "frequency_hz": None if args.ram_trace else args.freq,
        "amplitude_m": None if args.ram_trace else args.amplitude,
        "phase_rad": None if args.ram_trace else args.phase,
        "operating_height_m": cfg.height_m,
        "duration_s": float(ts[-1] - ts[0]),
        "n_samples": int(ts.size),
        "status": message(sim),
        "num_steps": int(np.asarray(sim.num_steps)),
        "wall_time_s": wall,
        # (over the samples the solve reached: a failed run leaves the rest unfilled)
        "samples_reached": int(reached.sum()),
        "peak_to_peak": {c: _ptp(ch[c][reached]) for c in COLUMNS},
        "head_broke_away": bool(np.any(z[reached] < 0.0)),
        "break_away_fraction": float(np.mean(z[reached] < 0.0)) if reached.any() else None,
    }


def _ptp(x: np.ndarray) -> float | None:
    return float(np.ptp(x)) if x.size else None


def _command_line(args: argparse.Namespace) -> str:
    """The command that reproduces this run, every value spelled out."""
    argv = ["python", "-m", "pantojax", "simulate", "--config", args.config]
    if args.ram_trace is None:
        argv += ["--freq", f"{args.freq:g}", "--amplitude", f"{args.amplitude:g}"]
        argv += ["--phase", f"{args.phase:g}", "--sample-rate", f"{args.sample_rate:g}"]
        argv += ["--duration", f"{20.0 if args.duration is None else args.duration:g}"]
    else:
        argv += ["--ram-trace", args.ram_trace]
        if args.duration is not None:
            argv += ["--duration", f"{args.duration:g}"]
    if args.max_steps != 400_000:
        argv += ["--max-steps", str(args.max_steps)]
    argv += ["--out", args.out]
    return shlex.join(argv)


def run(args: argparse.Namespace) -> int:
    from .._config import load_config
    from ..data import FORMAT, write_trace_csv

    _check_args(args)
    cfg = load_config(args.config)
    sim, ts, ch, wall, ram = _simulate(args, cfg)
    doc = _summary(args, cfg, sim, ts, ch, wall, ram)
    ok = bool(np.asarray(sim.ok()))
    if ok and args.out:
        what = (
            ram
            if args.ram_trace
            else (f"sine {args.amplitude:g} m at {args.freq:g} Hz, phase {args.phase:g} rad")
        )
        command = _command_line(args)
        write_trace_csv(
            args.out,
            {"t_s": ts, **{c: ch[c] for c in COLUMNS}},
            [
                f"{FORMAT} run {Path(args.out).stem}: synthetic (generated, not measured) data;"
                f" provenance: pantojax nonlinear rig simulation",
                f"config: {args.config} (operating height {cfg.height_m:g} m)",
                f"ram: {what}",
                f"command: {command}",
                "units: SI; displacements are changes from static rest, positive up",
            ],
        )
    if ok and args.plot:
        _plot(args.plot, ts, ch, doc)
    if args.json:
        emit_json(doc)
    else:
        _print(doc)
    if not ok:
        # Not bad input: the solve itself failed (exit 1, nothing written).
        hint = " (raise --max-steps)" if doc["status"] == "max_steps reached" else ""
        print(
            f"error: the simulation stopped: {doc['status']}{hint}; nothing written",
            file=sys.stderr,
        )
        return 1
    return 0


def _print(doc: dict) -> None:
    ram = doc["ram"]
    if ram == "sine":
        ram = f"sine {doc['amplitude_m'] * 1e3:g} mm at {doc['frequency_hz']:g} Hz"
    print(f"Rig simulation, {doc['config']}: {ram}, {doc['duration_s']:g} s")
    print(
        f"status: {doc['status']}; {doc['num_steps']} steps in {doc['wall_time_s']:.2f} s"
        f" (compilation included)"
    )
    print(f"{'channel':>20}  {'peak-to-peak':>14}")
    for c, v in doc["peak_to_peak"].items():
        unit = c.rsplit("_", 1)[-1] if not c.endswith("_m_s2") else "m/s2"
        print(f"{c:>20}  {'-' if v is None else format(v, '14.6g'):>14} {unit}")
    print(f"head broke away: {'yes' if doc['head_broke_away'] else 'no'}")
    for path in (doc["out"], doc["plot"]):
        if path:
            print(f"wrote {path}")


def _plot(path: str, ts, ch, doc) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7.0, 6.4))
    panels = (
        ("ram_m", "ram input (mm)"),
        ("head_rel_m", "relative head (mm)"),
        ("frame_m", "frame (mm)"),
    )
    for ax, (c, label) in zip(axes, panels):
        ax.plot(ts, ch[c] * 1e3, lw=0.8, color="k")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    if doc["ram"] == "sine":
        title = f"{doc['frequency_hz']:g} Hz, {doc['amplitude_m'] * 1e3:g} mm ram (simulated)"
    else:
        title = f"{doc['ram']} (simulated)"
    axes[0].set_title(title)
    fig.tight_layout()
    with atomic_target(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
