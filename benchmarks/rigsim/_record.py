"""The recorder: sensor lags, noise and recorder artefacts on the simulated channels, and the
`pantojax-traces/1` dataset writer (plain yaml and text; pantojax is not imported).

The simulator's channels arrive at the internal output rate (2 kHz). Per channel, in order:

1. sensor lag (response sensors only): a first-order lag 1 / (1 + tau s) as a discrete
   filter, exact for an input linear between the 2 kHz samples;
2. mains pickup A sin(2 pi f t + phi) and a slow drift (a ramp plus a 0.05-0.2 Hz swing);
3. with an anti-alias filter: analog white noise at 2 kHz (its density that of the stated
   sigma at the recording rate), then a 4th-order Butterworth low-pass (bilinear transform,
   from rest); sampled every 8th output. Without one: sampled, then white noise of sigma;
4. A/D quantisation: round to the converter's step, 2 x full scale / 2^bits.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import yaml
from scipy import signal

FULL_SCALE_M = 0.005  # +- range of every channel's converter


def lag(x, tau, rate):
    """First-order lag of time constant tau (s) along the last axis, from rest: exact for
    an input linear between samples (pole exp(-dt / tau), ramp-invariant zeros)."""
    if tau <= 0:
        return x
    a = math.exp(-1.0 / (tau * rate))
    r = tau * rate
    return signal.lfilter([1 - r * (1 - a), r * (1 - a) - a], [1, -a], x, axis=-1)


def channel(x, *, rate, step, sigma, rng, rec, t, name=None):
    """One channel (lanes, samples at `rate`) through the recorder `rec` -> (lanes, n/step).

    rec: dict with optional aa_hz, bits, pickup_m, pickup_hz, drift_m, and zero_m (channel
    name -> the sensor's constant offset from the rig's rest, m) (None: ideal)."""
    rec = rec or {}
    x = np.array(x, dtype=float) + (rec.get("zero_m") or {}).get(name, 0.0)
    if rec.get("pickup_m"):
        ph = rng.uniform(-np.pi, np.pi, (x.shape[0], 1))
        x = x + rec["pickup_m"] * np.sin(2 * np.pi * rec["pickup_hz"] * t + ph)
    if rec.get("drift_m"):
        t0, span = t[..., :1], t[..., -1:] - t[..., :1]
        fd = rng.uniform(0.05, 0.2, (x.shape[0], 1))
        sgn = rng.choice([-1.0, 1.0], (x.shape[0], 1))
        x = x + rec["drift_m"] * (sgn * (t - t0) / span + 0.5 * np.sin(2 * np.pi * fd * t))
    if rec.get("aa_hz"):
        x = x + rng.normal(0.0, sigma * math.sqrt(step), x.shape)
        b, a = signal.butter(4, rec["aa_hz"], fs=rate)
        y = signal.lfilter(b, a, x, axis=-1)[:, ::step]
    else:
        y = x[:, ::step]
        y = y + rng.normal(0.0, sigma, y.shape)
    if rec.get("bits"):
        q = 2 * FULL_SCALE_M / 2 ** int(rec["bits"])
        y = np.round(y / q) * q
    return y


def write_dataset(folder: Path, *, name, description, provenance, height, runs, truth):
    """A `pantojax-traces/1` folder: manifest.yaml, one CSV per run, truth.yaml (read by no
    fitting code). `runs`: dicts id, frequency_hz, actual_frequency_hz, amplitude_m, t_s,
    ram_m, head_rel_m, frame_m. Refuses a non-empty folder."""
    folder = Path(folder)
    for r in runs:
        for c in ("t_s", "ram_m", "head_rel_m", "frame_m"):
            if not np.all(np.isfinite(r[c])):
                raise ValueError(f"case {name}, run {r['id']}: non-finite {c}")
    if folder.exists() and any(folder.iterdir()):
        raise FileExistsError(f"{folder}: not empty; not overwriting it")
    folder.mkdir(parents=True, exist_ok=True)
    entries = []
    for r in runs:
        fn = f"{r['id']}.csv"
        cols = ("t_s", "ram_m", "head_rel_m", "frame_m")
        data = np.column_stack([r[c] for c in cols])
        head = f"# {name}: run {r['id']} (SYNTHETIC, {provenance})\n" + ",".join(cols)
        np.savetxt(folder / fn, data, fmt="%.9g", delimiter=",", header=head, comments="")
        entries.append(
            dict(
                id=r["id"],
                file=fn,
                frequency_hz=float(r["frequency_hz"]),
                amplitude_m=float(r["amplitude_m"]),
                actual_frequency_hz=round(float(r["actual_frequency_hz"]), 4),
            )
        )
    manifest = dict(
        format="pantojax-traces/1",
        name=name,
        description=description,
        synthetic=True,
        provenance=provenance,
        operating_height_m=float(height),
        runs=entries,
    )
    (folder / "manifest.yaml").write_text(yaml.safe_dump(manifest, sort_keys=False))
    (folder / "truth.yaml").write_text(yaml.safe_dump(truth, sort_keys=False))
    return folder
