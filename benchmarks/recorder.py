"""Artefact-only datasets: nothing withheld, everything a real recorder adds.

    python -m benchmarks.recorder [--cases NAME ...] [--seed N] [--jobs 2] [--json FILE]

Each case is the withheld-effect benchmark's null case (`benchmarks/nullcase.py`: the rig of
`configs/bs129.yaml`, 7 runs of 4.5 s at 250 Hz, distorted ram off nominal frequency) recorded
through this file's own recorder instead of white noise: sensor noise added before an
anti-alias filter (Butterworth, causal, so a phase lag common to all channels), decimation,
optional 50 or 60 Hz pickup and slow drift, then an A/D converter's quantisation. No
physical effect is withheld, so `python -m fit diagnose` must find no physical effect
(`chosen` empty; the verdict `no_significant_gap`), whatever the artefacts. Prints each
case's verdict, what the score test flagged, the residual variance ratio, the run-channels
failing the noise tests and the artefacts reported in `where`. Results are in
benchmarks/README_diagnose.md.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import multiprocessing as mp
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import pantojax as pj
from benchmarks import nullcase as nc

RANGE_M = {"ram_m": 0.05, "head_rel_m": 0.05, "frame_m": 0.10}  # A/D full scale

# name -> recorder settings: anti-alias cutoff as a fraction of the recording rate (None: no
# filter), A/D bits, mains (Hz, m, channels), drift (m over the run, channels)
CASES = {
    "aaf0.2-12bit": dict(aaf=0.2, bits=12),
    "aaf0.33-10bit": dict(aaf=0.33, bits=10),
    "aaf0.25-14bit-mains50": dict(aaf=0.25, bits=14,
                                  mains=(50.0, 2e-5, ("frame_m", "head_rel_m", "ram_m"))),
    "aaf0.25-12bit-mains60": dict(aaf=0.25, bits=12, mains=(60.0, 3e-5, ("frame_m",))),
    "aaf0.3-12bit-drift": dict(aaf=0.3, bits=12, drift=(8e-5, ("frame_m", "head_rel_m"))),
    "all": dict(aaf=0.2, bits=12, mains=(50.0, 2.5e-5, ("frame_m", "head_rel_m")),
                drift=(6e-5, ("frame_m",))),
}


def butter_lowpass(fc, rate, order=4):
    """Butterworth low-pass coefficients (b, a) by the bilinear transform (no scipy)."""
    wc = 2 * rate * np.tan(np.pi * fc / rate)  # pre-warped
    k = np.arange(order)
    poles = wc * np.exp(1j * np.pi * (2 * k + order + 1) / (2 * order))
    zd = (2 * rate + poles) / (2 * rate - poles)
    a = np.real(np.poly(zd))
    b = np.real(np.poly(-np.ones(order)))
    b = b * (np.sum(a) / np.sum(b))  # unit gain at DC
    return b, a


def lfilter(b, a, x):
    """Direct-form causal IIR filter along the last axis, started at rest from x[0]."""
    y = np.zeros_like(x)
    n = len(a)
    x0 = x[..., :1]
    xs = x - x0  # start at rest from the first value
    for i in range(x.shape[-1]):
        acc = sum(b[j] * xs[..., i - j] for j in range(n) if i - j >= 0)
        acc = acc - sum(a[j] * y[..., i - j] for j in range(1, n) if i - j >= 0)
        y[..., i] = acc / a[0]
    return y + x0


def make_recorded(case: dict, folder: Path, seed: int) -> Path:
    """Write one artefact-only dataset (the settings of a `CASES` entry) to `folder`."""
    rng = np.random.default_rng(seed)
    ch, idx, t, _f = nc.simulate(rng)
    n = len(nc.FREQS)
    rec = {}
    for c, sd in nc.NOISE_M.items():
        x = ch[c]
        noise = rng.normal(size=x.shape)
        if case.get("aaf"):
            b, a = butter_lowpass(case["aaf"] * nc.RATE_HZ, nc.SIM_RATE_HZ)
            x = lfilter(b, a, x)
            noise = lfilter(b, a, noise)
        noise = noise[:, idx]
        rec[c] = x[:, idx] + noise * (sd / noise.std())  # sd as recorded
    if case.get("mains"):
        fm, amp, chans = case["mains"]
        fm = fm + rng.uniform(-0.05, 0.05)
        for c in chans:
            ph = rng.uniform(-np.pi, np.pi, (n, 1))
            rec[c] = rec[c] + amp * np.sin(2 * np.pi * fm * t[None, :] + ph)
    if case.get("drift"):
        amp, chans = case["drift"]
        s = t / t[-1]
        for c in chans:
            slope = rng.uniform(0.5, 1.0, (n, 1)) * rng.choice([-1, 1], (n, 1))
            bow = rng.uniform(-0.5, 0.5, (n, 1))
            rec[c] = rec[c] + amp * (slope * s[None, :] + bow * (s[None, :] - 0.5) ** 2)
    for c, full in RANGE_M.items():
        lsb = full / 2 ** case.get("bits", 16)
        rec[c] = np.round(rec[c] / lsb) * lsb
    return nc.write(folder, "recorder-artefacts", rec, t, _f, "benchmarks/recorder.py")


def run_case(job) -> dict:
    from fit._spec import parse_fit_spec
    from fit.diagnose.diagnosis import diagnose
    from fit.diagnose.options import parse_options

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = make_recorded(CASES[job["case"]], tmp / "data", job["seed"])
        cfg = pj.load_config(nc.config_for(data, tmp))
        spec = parse_fit_spec(cfg)
        doc = diagnose(cfg, spec, pj.load_dataset(spec.dataset), opts=parse_options(cfg),
                         log=lambda m: None)
    return dict(
        job,
        verdict=doc["verdict"],
        chosen=doc["chosen"],
        significant=[e["effect"] for e in doc["ranking"] if e["significant"]],
        residual_variance_ratio=doc["scores"]["residual_variance_ratio"],
        model_error_run_channels=doc["noise"]["run_channels_with_model_error"],
        run_channels=doc["noise"]["run_channels"],
        heldout_gap_before=doc["heldout_gap_before"],
        artefacts=[e for e in doc["where"] if e.get("kind") == "artefact"],
        seconds=time.perf_counter() - t0,
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.recorder",
                                description=__doc__.splitlines()[0])
    p.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    p.add_argument("--seed", type=int, nargs="+", default=[1])
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--json", metavar="FILE", help="write every case's result to FILE (new file)")
    args = p.parse_args(argv)
    if args.json and Path(args.json).exists():
        p.error(f"--json {args.json}: file exists; not overwriting it")
    jobs = [dict(case=c, seed=s) for c in args.cases for s in args.seed]
    out = []
    with cf.ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("spawn")) as ex:
        for r in ex.map(run_case, jobs):
            out.append(r)
            arts = ", ".join(f"{a['what']} {a['channel']}" + (
                f" {a['frequency_hz']:g} Hz" if a.get("frequency_hz") else "")
                for a in r["artefacts"]) or "-"
            gap = r["heldout_gap_before"]
            gap = "-" if gap is None else f"{gap:.4f}"
            print(f"{r['case']:<24} seed {r['seed']}: {r['verdict']:<19} chosen"
                  f" {r['chosen'] or '-'}; significant {r['significant'] or '-'}; variance ratio"
                  f" {r['residual_variance_ratio']:.2f}; noise tests failed"
                  f" {r['model_error_run_channels']}/{r['run_channels']}; held-out gap"
                  f" {gap};"
                  f" artefacts: {arts} ({r['seconds']:.0f} s)", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
