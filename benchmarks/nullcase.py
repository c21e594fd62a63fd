"""The withheld-effect benchmark's null case, as `benchmarks/diagnose.py` made it before
issue 11 (kept here so that `benchmarks.ram_bias`, `benchmarks.recorder` and their
measurements in README_diagnose.md stay reproducible bit for bit): the rig of
`configs/bs129.yaml`, 7 runs (nominal 3-18 Hz, each up to 0.15 Hz off), 1.5 mm, a ram command
with 2nd and 3rd harmonics, 4.5 s recorded at 250 Hz after a 2 s lead-in simulated at
1 kHz, and the benchmark's fit configuration (4 runs fitted, 2 windows of 0.5 s each)."""

from __future__ import annotations

from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import yaml

import pantojax as pj
from pantojax import Signal, as_float64

ROOT = Path(__file__).resolve().parent.parent
HEIGHT = 2.0
FREQS = (3.0, 5.5, 8.0, 10.5, 13.0, 15.5, 18.0)  # nominal, Hz
TEST_HZ = (5.5, 10.5, 15.5)  # held out: the diagnosis judges refits on these
AMPLITUDE_M = 0.0015
DURATION_S = 4.5  # recorded
LEAD_S = 2.0  # simulated before the recording starts (command faded in over 0.5 s)
RATE_HZ = 250.0
SIM_RATE_HZ = 1000.0
NOISE_M = {"ram_m": 1.0e-5, "head_rel_m": 1.5e-5, "frame_m": 2.0e-5}


class Command(Signal):
    """A fundamental with 2nd and 3rd harmonics, faded in over `ramp_s` (a distorted ram)."""

    amplitude: jnp.ndarray = eqx.field(converter=as_float64)
    frequency: jnp.ndarray = eqx.field(converter=as_float64)
    h2: jnp.ndarray = eqx.field(converter=as_float64)
    p2: jnp.ndarray = eqx.field(converter=as_float64)
    h3: jnp.ndarray = eqx.field(converter=as_float64)
    p3: jnp.ndarray = eqx.field(converter=as_float64)
    p1: jnp.ndarray = eqx.field(converter=as_float64)
    ramp_s: jnp.ndarray = eqx.field(converter=as_float64, default=0.5)

    def __call__(self, t):
        w = 2 * jnp.pi * self.frequency
        a1, a2 = w * t + self.p1, 2 * (w * t + self.p1) + self.p2
        a3 = 3 * (w * t + self.p1) + self.p3
        s = jnp.sin(a1) + self.h2 * jnp.sin(a2) + self.h3 * jnp.sin(a3)
        sd = w * (jnp.cos(a1) + 2 * self.h2 * jnp.cos(a2) + 3 * self.h3 * jnp.cos(a3))
        u = jnp.clip(t / self.ramp_s, 0.0, 1.0)
        e = jnp.where(t < self.ramp_s, 0.5 * (1 - jnp.cos(jnp.pi * u)), 1.0)
        ed = jnp.where(t < self.ramp_s, 0.5 * jnp.pi / self.ramp_s * jnp.sin(jnp.pi * u), 0.0)
        return self.amplitude * e * s, self.amplitude * (ed * s + e * sd)


def simulate(rng):
    """The null case's noise-free channels (dict name -> (7, n) at SIM_RATE_HZ), the record's
    sample indices into them, the record's times and the actual frequencies."""
    model = pj.load_config(ROOT / "configs" / "bs129.yaml").model
    n = len(FREQS)
    f = np.asarray(FREQS) + rng.uniform(-0.15, 0.15, n)
    h2 = rng.uniform(0.02, 0.08, n)
    cols = [np.full(n, AMPLITUDE_M), f, h2, rng.uniform(-np.pi, np.pi, n), 0.6 * h2,
            rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi, np.pi, n)]

    def build(*c):
        return pj.make_field(model, pj.RamLoad(Command(*c)), HEIGHT, ())

    fields = eqx.filter_vmap(build)(*[jnp.asarray(c) for c in cols])
    ts = np.arange(int(round((LEAD_S + DURATION_S) * SIM_RATE_HZ)) + 1) / SIM_RATE_HZ
    sim = pj.simulate_batch(fields, ts=ts, options=pj.SolverOptions(max_steps=2_000_000),
                            names=[f"{x:g} Hz" for x in FREQS])
    step = int(round(SIM_RATE_HZ / RATE_HZ))
    idx = int(round(LEAD_S * SIM_RATE_HZ)) + step * np.arange(int(DURATION_S * RATE_HZ) + 1)
    t = np.round(np.arange(idx.size) / RATE_HZ, 6)
    return {k: np.asarray(sim.channels[k]) for k in NOISE_M}, idx, t, f


def write(folder, name, rec, t, f, provenance):
    runs = [dict(id=f"r{i}", frequency_hz=fn, actual_frequency_hz=round(float(f[i]), 4),
                 amplitude_m=AMPLITUDE_M, t_s=t, channels={c: rec[c][i] for c in rec})
            for i, fn in enumerate(FREQS)]
    return pj.write_dataset(folder, name, runs, description="null case (nothing withheld)",
                            synthetic=True, provenance=provenance, operating_height_m=HEIGHT)


def make_null(folder: Path, seed: int, noise_m=None) -> Path:
    """The null case with white sensor noise (`noise_m`: channel -> sd, default NOISE_M)."""
    noise_m = dict(NOISE_M, **(noise_m or {}))
    rng = np.random.default_rng(seed)
    ch, idx, t, f = simulate(rng)
    rows = [{k: ch[k][i, idx] + rng.normal(0, noise_m[k], idx.size) for k in NOISE_M}
            for i in range(len(FREQS))]
    rec = {k: np.stack([r[k] for r in rows]) for k in NOISE_M}
    return write(folder, "bench-null", rec, t, f, "benchmarks/nullcase.py")


def config_for(data: Path, folder: Path) -> Path:
    """The benchmark's diagnosis config for a dataset, written into `folder`."""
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
