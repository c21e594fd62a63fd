"""Withheld-effect benchmark of `python -m fit diagnose`.

    python -m benchmarks.diagnose [--quick] [--jobs N] [--json FILE]

Each case is a small dataset made by this file's own data-making code (not the shipped
dataset): the rig model of `configs/bs129.yaml` driven by a distorted ram command slightly off
each nominal frequency, started from rest with a lead-in, plus ONE withheld effect, with white
sensor noise on every channel (the ram's included). The diagnosis then fits the baseline
model, which has never seen the effect, and says what it finds. Three kinds of case:

- catalogued effects, several magnitudes each (planted with the catalogue's own physics, or
  with an exact version of it: the sensor lags are true first-order filters here, the time
  base is a global clock-rate error);
- null cases: no effect at all, different noise and phases;
- effects outside the catalogue, implemented here only: quadratic air drag on the head, a
  hardening (amplitude-dependent) frame stiffness, a backlash (dead zone) in the ram's
  attachment to the head.

Detectability: D = RMS over the held-out runs of (traces with the effect - traces without it,
noise-free, same ram and start) / sensor noise RMS. The target is top-1 >= 90 % for D >= 3.

Prints top-1 accuracy by effect and magnitude, the false-alarm rate on null cases and the
verdicts on the out-of-catalogue cases; results are in benchmarks/README_diagnose.md.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import yaml

import pantojax as pj
from pantojax._loads import Signal
from pantojax._params import _f

ROOT = Path(__file__).resolve().parent.parent
HEIGHT = 2.0
FREQS = (3.0, 5.5, 8.0, 10.5, 13.0, 15.5, 18.0)  # nominal, Hz
TEST_HZ = (5.5, 10.5, 15.5)  # held out: the diagnosis judges refits on these
AMPLITUDE_M = 0.0015
DURATION_S = 4.5  # recorded
LEAD_S = 2.0  # simulated before the recording starts (command faded in over 0.5 s)
RATE_HZ = 250.0
SIM_RATE_HZ = 1000.0  # internal, before decimation (sensor lags are filtered here)
NOISE_M = {"ram_m": 1.0e-5, "head_rel_m": 1.5e-5, "frame_m": 2.0e-5}
DETECTABLE = 3.0


# --------------------------------------------------------------------------------------------
# The ram command and the effects outside the catalogue (this file only)


class Command(Signal):
    """A fundamental with 2nd and 3rd harmonics, faded in over `ramp_s` (a distorted ram)."""

    amplitude: jnp.ndarray = eqx.field(converter=_f)
    frequency: jnp.ndarray = eqx.field(converter=_f)
    h2: jnp.ndarray = eqx.field(converter=_f)
    p2: jnp.ndarray = eqx.field(converter=_f)
    h3: jnp.ndarray = eqx.field(converter=_f)
    p3: jnp.ndarray = eqx.field(converter=_f)
    p1: jnp.ndarray = eqx.field(converter=_f)
    ramp_s: jnp.ndarray = eqx.field(converter=_f, default=0.5)

    def __call__(self, t):
        w = 2 * jnp.pi * self.frequency
        a1, a2, a3 = w * t + self.p1, 2 * (w * t + self.p1) + self.p2, 3 * (w * t + self.p1)
        a3 = a3 + self.p3
        s = jnp.sin(a1) + self.h2 * jnp.sin(a2) + self.h3 * jnp.sin(a3)
        sd = w * (jnp.cos(a1) + 2 * self.h2 * jnp.cos(a2) + 3 * self.h3 * jnp.cos(a3))
        u = jnp.clip(t / self.ramp_s, 0.0, 1.0)
        e = jnp.where(t < self.ramp_s, 0.5 * (1 - jnp.cos(jnp.pi * u)), 1.0)
        ed = jnp.where(t < self.ramp_s, 0.5 * jnp.pi / self.ramp_s * jnp.sin(jnp.pi * u), 0.0)
        return self.amplitude * e * s, self.amplitude * (ed * s + e * sd)


class AirDrag(pj.Effect):
    """Quadratic aerodynamic drag on the head: -c |v| v on the absolute head velocity."""

    c: jnp.ndarray = eqx.field(converter=_f)  # N s^2/m^2

    def terms(self, model, kin, a, F_h, F_c):
        z = jnp.zeros(())
        v = kin.y_h_dot
        return pj.EffectTerms(z, -self.c * jnp.abs(v) * v, z, z, z, jnp.zeros((0,)))


class FrameHardening(pj.Effect):
    """A hardening frame: an extra restoring force -k3 dy^3 at the control bar, dy its
    displacement from rest (an amplitude-dependent frame stiffness)."""

    k3: jnp.ndarray = eqx.field(converter=_f)  # N/m^3
    height: jnp.ndarray = eqx.field(converter=_f)  # m

    def terms(self, model, kin, a, F_h, F_c):
        z = jnp.zeros(())
        dy = kin.y_c - self.height
        return pj.EffectTerms(-self.k3 * dy**3 * kin.delta3, z, z, z, z, jnp.zeros((0,)))


class RamBacklash(pj.Effect):
    """A backlash of +-b in the ram's attachment to the head: the head-flex spring K_f carries
    no force over a dead zone of its deflection d (smoothed: d - b tanh(d / b))."""

    b: jnp.ndarray = eqx.field(converter=_f)  # m, half width of the dead zone
    y_h0: jnp.ndarray = eqx.field(converter=_f)  # m, head height at rest

    def terms(self, model, kin, a, F_h, F_c):
        z = jnp.zeros(())
        d = (kin.y_h - self.y_h0) - kin.ram
        return pj.EffectTerms(
            z, model.rig.Kf * self.b * jnp.tanh(d / self.b), z, z, z, jnp.zeros((0,))
        )


class ClockSkew(pj.Effect):
    """A global clock-rate error of the ram recorder: the head sees the recorded ram at
    (1 + eps) t (the recording starts at t = LEAD_S of the simulation)."""

    eps: jnp.ndarray = eqx.field(converter=_f)

    def input_shift_from(self, model, a, t, load):
        tr = t - LEAD_S
        r1, rd1 = load.input(t + self.eps * tr)
        r0, rd0 = load.input(t)
        return r1 - r0, (1 + self.eps) * rd1 - rd0


# --------------------------------------------------------------------------------------------
# Cases


def _catalogue_effect(kind, value, model):
    """(model, effects, post) for a catalogued effect of magnitude `value`; `post` filters
    the recorded channels (the sensor lags)."""
    from fit import _effects as E

    if kind == "link_mode":
        return model, (E.LinkMode(value, 12.7, 0.04),), None
    if kind == "head_mode":
        return model, (E.HeadMode(value, 21.0, 0.04),), None
    if kind == "stop_element":
        return eqx.tree_at(lambda m: m.head.w, model, value), (), None
    if kind == "impact_damping":
        return eqx.tree_at(lambda m: m.head.B_imp, model, value), (), None
    if kind == "head_friction":
        return eqx.tree_at(lambda m: m.head.Bhc, model, value), (), None
    if kind == "frame_friction":
        return eqx.tree_at(lambda m: m.frame.Bbc, model, value), (), None
    if kind == "ram_delay":
        return model, (E.RamDelay(value + E.DELAY_OFFSET_S),), None
    if kind == "time_base":
        return model, (ClockSkew(value),), None
    if kind == "sensor_lag_frame":
        return model, (), ("frame_m", value)
    if kind == "sensor_lag_head":
        return model, (), ("head_rel_m", value)
    if kind == "air_drag":
        return model, (AirDrag(value),), None
    if kind == "frame_hardening":
        return model, (FrameHardening(value, HEIGHT),), None
    if kind == "ram_backlash":
        eq = pj.equilibrium(model, HEIGHT, pj.RamLoad(pj.Sine(0.0, 1.0)))
        return model, (RamBacklash(value, eq.y_h),), None
    if kind == "null":
        return model, (), None
    raise KeyError(kind)


# magnitudes: small, medium, large (units: kg, kg, m, N s/m, N, N m, s, 1, s, s)
MAGNITUDES = {
    "link_mode": (0.3, 1.0, 3.0),
    "head_mode": (0.1, 0.3, 1.0),
    "stop_element": (0.6e-3, 0.3e-3, 0.1e-3),
    "impact_damping": (100.0, 400.0, 1500.0),
    "head_friction": (14.0, 20.0, 35.0),
    "frame_friction": (2.0, 4.0, 10.0),
    "ram_delay": (0.3e-3, 1.0e-3, 3.0e-3),
    "time_base": (1e-4, 3e-4, 1e-3),
    "sensor_lag_frame": (0.3e-3, 1.0e-3, 3.0e-3),
    "sensor_lag_head": (0.3e-3, 1.0e-3, 3.0e-3),
}
OUTSIDE = {
    "air_drag": (300.0, 1500.0),  # N s^2/m^2
    "frame_hardening": (3e7, 1.5e8),  # N/m^3
    "ram_backlash": (5e-5, 2e-4),  # m
}


def cases(quick: bool, seed_offset: int = 0):
    """The benchmark's cases; `seed_offset` shifts every seed (a fresh draw of noise, phases,
    frequency offsets), for checking the thresholds on cases they were not chosen on."""
    out = _cases(quick)
    for c in out:
        c["seed"] += seed_offset
    return out


def _cases(quick: bool):
    out = []
    if quick:
        for kind, i in (
            ("link_mode", 2),
            ("stop_element", 2),
            ("impact_damping", 2),
            ("ram_delay", 1),
            ("sensor_lag_frame", 2),
        ):
            out.append(dict(kind=kind, value=MAGNITUDES[kind][i], level=i, seed=11 + i))
        out += [dict(kind="null", value=0.0, level=0, seed=s) for s in (101, 102)]
        out += [
            dict(kind="air_drag", value=OUTSIDE["air_drag"][1], level=1, seed=201),
            dict(kind="frame_hardening", value=OUTSIDE["frame_hardening"][1], level=1, seed=202),
        ]
        return out
    for kind, mags in MAGNITUDES.items():
        for i, v in enumerate(mags):
            out.append(dict(kind=kind, value=v, level=i, seed=11 + 7 * i + len(out)))
    out += [dict(kind="null", value=0.0, level=0, seed=s) for s in range(101, 107)]
    for kind, mags in OUTSIDE.items():
        for i, v in enumerate(mags):
            out.append(dict(kind=kind, value=v, level=i, seed=201 + len(out)))
    return out


# --------------------------------------------------------------------------------------------
# Data making (this file's own code)


def _lag(x, tau, rate):
    """Exact first-order lag (zero-order-hold discretisation) along the last axis."""
    if tau <= 0:
        return x
    a = np.exp(-1.0 / (tau * rate))
    y = np.empty_like(x)
    y[..., 0] = x[..., 0]
    for i in range(1, x.shape[-1]):
        y[..., i] = a * y[..., i - 1] + (1 - a) * x[..., i]
    return y


def make_dataset(case, folder: Path):
    """Write the case's dataset; return its detectability D."""
    rng = np.random.default_rng(case["seed"])
    model = pj.load_config(ROOT / "configs" / "bs129.yaml").model
    m_eff, effects, post = _catalogue_effect(case["kind"], case["value"], model)
    n = len(FREQS)
    f = np.asarray(FREQS) + rng.uniform(-0.15, 0.15, n)
    h2 = rng.uniform(0.02, 0.08, n)
    cols = [
        np.full(n, AMPLITUDE_M),
        f,
        h2,
        rng.uniform(-np.pi, np.pi, n),
        0.6 * h2,
        rng.uniform(-np.pi, np.pi, n),
        rng.uniform(-np.pi, np.pi, n),
    ]

    def fields(mm, effs):
        def build(*c):
            return pj.make_field(mm, pj.RamLoad(Command(*c)), HEIGHT, effs)

        return eqx.filter_vmap(build)(*[jnp.asarray(c) for c in cols])

    ts = np.arange(int(round((LEAD_S + DURATION_S) * SIM_RATE_HZ)) + 1) / SIM_RATE_HZ
    opts = pj.SolverOptions(max_steps=2_000_000)
    names = [f"{x:g} Hz" for x in FREQS]
    sim = pj.simulate_batch(fields(m_eff, effects), ts=ts, options=opts, names=names)
    ch = {k: np.asarray(sim.channels[k]) for k in NOISE_M}
    if post is not None:
        ch[post[0]] = _lag(ch[post[0]], post[1], SIM_RATE_HZ)
    clean = None
    if case["kind"] != "null":
        s0 = pj.simulate_batch(fields(model, ()), ts=ts, options=opts, names=names)
        clean = {k: np.asarray(s0.channels[k]) for k in NOISE_M}
    step = int(round(SIM_RATE_HZ / RATE_HZ))
    idx = int(round(LEAD_S * SIM_RATE_HZ)) + step * np.arange(int(DURATION_S * RATE_HZ) + 1)
    t = np.round(np.arange(idx.size) / RATE_HZ, 6)
    runs = []
    for i, fn in enumerate(FREQS):
        rec = {k: ch[k][i, idx] + rng.normal(0, NOISE_M[k], idx.size) for k in NOISE_M}
        runs.append(
            dict(
                id=f"r{i}",
                frequency_hz=fn,
                actual_frequency_hz=round(float(f[i]), 4),
                amplitude_m=AMPLITUDE_M,
                t_s=t,
                channels=rec,
            )
        )
    pj.write_dataset(
        folder,
        f"bench-{case['kind']}",
        runs,
        description="withheld-effect benchmark case",
        synthetic=True,
        provenance="benchmarks/diagnose.py",
        operating_height_m=HEIGHT,
    )
    if clean is None:
        return 0.0
    test = [i for i, fn in enumerate(FREQS) if fn in TEST_HZ]
    skip = int(1.0 * RATE_HZ)
    num = den = 0.0
    for k in ("frame_m", "head_rel_m"):
        d = (ch[k] - clean[k])[test][:, idx[skip:]]
        num += float(np.mean(d**2)) / NOISE_M[k] ** 2
        den += 1.0
    return float(np.sqrt(num / den))


def config_for(data: Path, folder: Path) -> Path:
    doc = yaml.safe_load((ROOT / "configs" / "bs129.yaml").read_text())
    doc["fit"]["dataset"] = str(data)
    doc["fit"]["split"] = {"heldout_hz": list(TEST_HZ), "fit_max_hz": 100.0}
    doc["fit"]["windows"] = {"length_s": 0.5, "per_run": 2, "skip_s": 1.0}
    doc["fit"]["optimiser"] = {"max_iterations": 12, "tolerance": 1e-6}
    doc["fit"]["bands_hz"] = [6.0, 13.5]
    doc["diagnose"] = {"test_hz": list(TEST_HZ), "refit_iterations": 10}
    p = folder / "bench.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def run_case(case) -> dict:
    from fit import _diagnose as D
    from fit._spec import parse_fit_spec

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        detect = make_dataset(case, tmp / "data")
        t_data = time.perf_counter() - t0
        cfg = pj.load_config(config_for(tmp / "data", tmp))
        spec = parse_fit_spec(cfg)
        ds = pj.load_dataset(spec.dataset)
        doc = D.diagnose(cfg, spec, ds, opts=D.parse_options(cfg), log=lambda m: None)
    by_score = sorted(doc["ranking"], key=lambda e: -e["score"])
    return dict(
        case,
        detectability=detect,
        verdict=doc["verdict"],
        chosen=doc["chosen"],
        top1=doc["ranking"][0]["effect"],
        top1_score=by_score[0]["effect"],
        scores={e["effect"]: round(e["score"], 1) for e in doc["ranking"]},
        refitted={
            e["effect"]: {
                "explained_fraction": round(e["explained_fraction"], 3),
                "penalised_improvement": round(e["penalised_improvement"], 1),
                "fitted": e["fitted"],
            }
            for e in doc["ranking"]
            if e["refitted"]
        },
        heldout_gap_before=doc["heldout_gap_before"],
        heldout_gap_after=doc["heldout_gap_after"],
        seconds_data=t_data,
        seconds=time.perf_counter() - t0,
    )


# --------------------------------------------------------------------------------------------
# Summary


def summarise(results) -> str:
    L = []
    inside = [r for r in results if r["kind"] in MAGNITUDES]
    L.append("catalogued effects (correct = top-1 of the final ranking is the planted effect;")
    L.append("explained = verdict 'explained' with chosen = [planted]):")
    L.append(f"{'effect':<18} {'mag.':>9} {'D':>7}  {'top-1':<18} {'verdict':<18} {'ok':>3}")
    for r in inside:
        ok = r["top1"] == r["kind"]
        L.append(
            f"{r['kind']:<18} {r['value']:>9.3g} {r['detectability']:>7.1f}  {r['top1']:<18}"
            f" {r['verdict']:<18} {'yes' if ok else 'no':>3}"
        )
    det = [r for r in inside if r["detectability"] >= DETECTABLE]
    und = [r for r in inside if r["detectability"] < DETECTABLE]
    for name, group in ((f"D >= {DETECTABLE:g}", det), (f"D < {DETECTABLE:g}", und)):
        if group:
            top1 = np.mean([r["top1"] == r["kind"] for r in group])
            expl = np.mean([r["verdict"] == "explained" and r["chosen"] == [r["kind"]]
                            for r in group])
            L.append(f"  {name}: {len(group)} cases, top-1 {100 * top1:.0f} %,"
                     f" explained correctly {100 * expl:.0f} %")
    nulls = [r for r in results if r["kind"] == "null"]
    if nulls:
        fa = [r for r in nulls if r["verdict"] != "no_significant_gap"]
        L.append(f"null cases: {len(nulls)}, false alarms {len(fa)}"
                 f" ({', '.join(r['verdict'] for r in fa) or 'none'})")
    outs = [r for r in results if r["kind"] in OUTSIDE]
    if outs:
        L.append("outside the catalogue (want 'unexplained', not a forced candidate):")
        for r in outs:
            L.append(
                f"  {r['kind']:<16} {r['value']:>9.3g} D={r['detectability']:.1f}:"
                f" {r['verdict']} (top-1 {r['top1']}, chosen {r['chosen'] or '-'})"
            )
    return "\n".join(L)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.diagnose",
                                description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true",
                   help="9 cases (about 3 minutes on 2 cores; all 42: about 7)")
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                   help="worker processes (default: %(default)s)")
    p.add_argument("--json", metavar="FILE", help="write every case's result to FILE (new file)")
    p.add_argument("--seed-offset", type=int, default=0, metavar="N",
                   help="shift every case's seed by N (default 0: the draw the thresholds of"
                   " docs/diagnose.md were set on; any other N is an independent check)")
    args = p.parse_args(argv)
    if args.json and Path(args.json).exists():
        p.error(f"--json {args.json}: file exists; not overwriting it")
    todo = cases(args.quick, args.seed_offset)
    t0 = time.perf_counter()
    print(f"{len(todo)} cases on {args.jobs} worker(s), seed offset {args.seed_offset} ...",
          flush=True)
    results = []
    ctx = mp.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=args.jobs, mp_context=ctx) as ex:
        futs = {ex.submit(run_case, c): c for c in todo}
        for fut in cf.as_completed(futs):
            r = fut.result()
            results.append(r)
            print(
                f"  [{time.perf_counter() - t0:5.0f} s] {r['kind']} {r['value']:g}:"
                f" D={r['detectability']:.1f} -> {r['verdict']} {r['chosen']}"
                f" (top-1 {r['top1']}, {r['seconds']:.0f} s)",
                flush=True,
            )
    key = [(c["kind"], c["value"], c["seed"]) for c in todo]
    results.sort(key=lambda r: key.index((r["kind"], r["value"], r["seed"])))
    print()
    print(summarise(results))
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
