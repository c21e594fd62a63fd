"""Build the synthetic BS129 frequency sweep (`datasets/bs129-sweep/`) from a seed.

    python scripts/make_bs129_sweep.py [--out datasets/bs129-sweep] [--seed 1983] [--overwrite]
    python scripts/make_bs129_sweep.py --mini [--out datasets/bs129-mini] ...

A SYNTHETIC reconstruction of the thesis's laboratory sweep (Secs. 3.2-3.4): the bench model
of `scripts/bench_model.py` (pantojax's rig model plus a loaded servo ram, a two-element head
structure, a true stop element and an upper-link bending mode) is driven by a distorted ram
command slightly off each nominal frequency, started from static rest with a lead-in so the
recorded 20 s start mid-motion, then seen through an anti-alias filter, sensor noise and
12-bit A/D converters. Nothing here is measured.

Writes `manifest.yaml` and one CSV per run (format pantojax-traces/1), `truth.yaml` (every
bench value, for tests and benchmarks only: no fitting code may read it) and `README.md`
(what the runs show, frequency by frequency, against what the thesis reports).

Deterministic: the same seed gives byte-identical files (numpy PCG64 draws, float64 JAX on
CPU, fixed number formats), on the same platform and library versions.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")  # bit-for-bit needs the same backend every time

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402

# This checkout's pantojax (and the bench model beside this script), not another installed copy.
sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parent.parent)]

from bench_model import Bench, RamCommand, bench_field, inner_spring  # noqa: E402

import pantojax as pj  # noqa: E402
from pantojax import config_value_names, model_leaf  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SEED = 1983
HEIGHT_M = 2.0

# ---------------------------------------------------------------------------------------
# Truth: the five identification targets (under their config keys) ...
TARGETS = {
    "head.K_h": 10250.0,  # N/m  (thesis 9580)
    "head.B_h": 272.0,  # N s/m (thesis 300, a design estimate)
    "head.BRKWY": 280.0,  # N   (thesis 260)
    "rig.K_f": 76000.0,  # N/m, ram to head, static (not given in the thesis)
    "rig.m_red": 5.0,  # kg    (not given in the thesis)
}
# ... and the bench's effects (scripts/bench_model.py documents each).
BENCH = dict(
    f_servo=55.0,  # Hz, ram closed-loop bandwidth
    zeta_servo=0.7,
    K_servo=3.0e6,  # N/m, ram stiffness against the head's reaction
    m_s=2.0,  # kg, head-centre mass between the ram and K_f
    K_s=5.0e5,  # N/m, ram to head-centre stiffness
    c_s=40.0,  # N s/m
    stop_width=2.0e-5,  # m, rounding of the stop corner
    m_l=3.8,  # kg, upper-link modal mass at the control bar
    f_l=14.3,  # Hz, link mode on a fixed control bar
    zeta_l=0.05,
)
# Ram command distortion: harmonic level (re fundamental) by nominal frequency.
H_LEVEL_DB = {"below_5": -55.0, "at_5": -40.0, "6_and_above": -20.0}
H3_OVER_H2 = 0.6  # third harmonic relative to the second
H_SPREAD_DB = 2.0  # run-to-run spread (uniform +/-)
F_OFFSET_HZ = (0.05, 0.2)  # |actual - nominal|, uniform, random sign
RAMP_S = 1.0  # command fade-in, s
LEAD_S = 5.0  # lead-in before the recording starts, s
SIM_RATE_HZ = 2000.0  # internal sampling before the anti-alias filter
# Sensors (Sec. 3.2): noise (rms, m), A/D (12-bit over the stated range, m).
SENSORS = {
    "ram_m": dict(name="ram LVDT (in the hydraulic unit)", range_m=0.05, noise_m=1.0e-5),
    "head_rel_m": dict(name="Shavetz LVDT, 5 cm stroke", range_m=0.05, noise_m=1.5e-5),
    "frame_m": dict(name="Collins DCDT, 10 cm range", range_m=0.10, noise_m=2.0e-5),
}
ADC_BITS = 12
WRITE_RESOLUTION_M = 1e-6  # values are written rounded to 1 um (the A/D step is 12-24 um)
AAF_FRACTION = 0.4  # anti-alias filter cut-off as a fraction of the sample rate

SWEEP = dict(
    name="bs129-sweep",
    freqs=[1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 16, 18, 20],
    duration_s=20.0,
    rate_hz=500.0,
)
MINI = dict(name="bs129-mini", freqs=[2, 6, 10, 16], duration_s=4.0, rate_hz=250.0)


def amplitude_m(f_nominal: float) -> float:
    """Ram amplitude per run: 0.3-1 cm peak to peak (Sec. 3.2), larger at low frequency."""
    return {1: 0.005, 2: 0.004, 3: 0.0025, 5: 0.0013}.get(int(f_nominal), 0.0015)


def harmonic_db(f_nominal: float) -> float:
    if f_nominal < 5:
        return H_LEVEL_DB["below_5"]
    if f_nominal < 6:
        return H_LEVEL_DB["at_5"]
    return H_LEVEL_DB["6_and_above"]


# ---------------------------------------------------------------------------------------


def truth_model() -> tuple[pj.Pantograph, dict]:
    """The lumped pantograph with the truth values, and its config document."""
    cfg_path = ROOT / "configs" / "bs129.yaml"
    doc = yaml.safe_load(cfg_path.read_text())
    for key, value in TARGETS.items():
        sec, name = key.split(".")
        doc[sec][name] = {"value": value, "unit": doc[sec][name]["unit"]}
    cfg = pj.parse_config(doc, "bs129.yaml (truth values)")
    return cfg.model, doc


def draw_runs(rng: np.random.Generator, spec: dict) -> list[dict]:
    """Per-run random draws, in a fixed order: frequency offset, harmonic levels and phases."""
    runs = []
    for f in spec["freqs"]:
        off = rng.uniform(*F_OFFSET_HZ) * (1.0 if rng.uniform() < 0.5 else -1.0)
        level = harmonic_db(f) + rng.uniform(-H_SPREAD_DB, H_SPREAD_DB)
        h2 = 10.0 ** (level / 20.0)
        runs.append(
            dict(
                id=f"f{int(f):02d}",
                frequency_hz=float(f),
                actual_frequency_hz=round(float(f) + off, 3),
                amplitude_m=amplitude_m(f),
                h2=round(h2, 6),
                phi2=round(float(rng.uniform(-np.pi, np.pi)), 4),
                h3=round(h2 * H3_OVER_H2, 6),
                phi3=round(float(rng.uniform(-np.pi, np.pi)), 4),
            )
        )
    return runs


def simulate(model: pj.Pantograph, bench: Bench, runs: list[dict], duration_s: float):
    """All runs in one vmapped solve, saved at SIM_RATE_HZ from rest to the end."""

    def build(A, f, h2, p2, h3, p3):
        return bench_field(model, bench, RamCommand(A, f, h2, p2, h3, p3, RAMP_S), HEIGHT_M)

    cols = [
        jnp.asarray([r[k] for r in runs], dtype=jnp.float64)
        for k in ("amplitude_m", "actual_frequency_hz", "h2", "phi2", "h3", "phi3")
    ]
    fields = eqx.filter_vmap(build)(*cols)
    n = int(round((LEAD_S + duration_s) * SIM_RATE_HZ))
    ts = np.arange(n + 1) / SIM_RATE_HZ
    sim = pj.simulate_batch(
        fields,
        ts=ts,
        options=pj.SolverOptions(max_steps=4_000_000),
        names=[r["id"] for r in runs],
    )
    ch = {k: np.asarray(v) for k, v in sim.channels.items()}
    z_rest = np.asarray(fields.eq.z)
    return ts, ch, z_rest


def butter2(x: np.ndarray, fc: float, fs: float) -> np.ndarray:
    """Second-order Butterworth low-pass (bilinear transform), causal, along the last axis:
    the recorder's anti-alias filter (a delay of about 0.22 / fc at low frequency)."""
    k = np.tan(np.pi * fc / fs)
    q = np.sqrt(2.0)
    norm = 1.0 / (1.0 + q * k + k * k)
    b0 = k * k * norm
    b1, b2 = 2.0 * b0, b0
    a1 = 2.0 * (k * k - 1.0) * norm
    a2 = (1.0 - q * k + k * k) * norm
    y = np.empty_like(x)
    x1 = x2 = np.zeros(x.shape[:-1])
    y1 = y2 = np.zeros(x.shape[:-1])
    for i in range(x.shape[-1]):
        xi = x[..., i]
        yi = b0 * xi + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2
        y[..., i] = yi
        x2, x1, y2, y1 = x1, xi, y1, yi
    return y


def record(ts, ch, spec: dict, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """The recorder: anti-alias filter, decimation, lead-in cut, noise, A/D, rounding."""
    rate = spec["rate_hz"]
    step = int(round(SIM_RATE_HZ / rate))
    start = int(round(LEAD_S * SIM_RATE_HZ))
    n_out = int(round(spec["duration_s"] * rate)) + 1
    idx = start + step * np.arange(n_out)
    out = {}
    for name, sensor in SENSORS.items():
        x = butter2(ch[name], AAF_FRACTION * rate, SIM_RATE_HZ)[:, idx]
        x = x + rng.normal(0.0, sensor["noise_m"], size=x.shape)
        lsb = sensor["range_m"] / 2**ADC_BITS
        half = sensor["range_m"] / 2
        x = np.clip(np.round(x / lsb), -(2 ** (ADC_BITS - 1)), 2 ** (ADC_BITS - 1) - 1) * lsb
        assert np.all(np.abs(x) < half), name
        out[name] = np.round(x / WRITE_RESOLUTION_M) * WRITE_RESOLUTION_M
    t = np.round(np.arange(n_out) / rate, 6)
    return t, out


# ---------------------------------------------------------------------------------------
# What the runs show, against the thesis (Secs. 3.4, 3.5)

THESIS = {
    "low": "frame follows the input; no relative head motion",
    "4-5": "no head break-away yet; frame amplitude grows (head structure in flexure)",
    6: "break-away, system resonance, bouncing on re-contact",
    "7-9": "smaller response; 9 Hz responds at the input frequency",
    10: "large response every second cycle: subharmonic at 5 Hz",
    11: "mainly subharmonic",
    12: "largest response of all frequencies",
    13: "subharmonic distortion",
    14: "frame anti-resonance; motion taken up in head suspension and head flexure",
    "high": "responds every cycle at reduced amplitude",
}


def measure(t, rec, z_abs, spec, runs) -> list[dict]:
    """Per-run response measures from the recorded traces (and break-away from the bench's
    own state: the head LVDT alone cannot tell a stop's elasticity from a separation)."""
    rate = spec["rate_hz"]
    out = []
    for i, r in enumerate(runs):
        f = r["actual_frequency_hz"]
        y = rec["frame_m"][i] - rec["frame_m"][i].mean()
        n = y.size
        power = np.abs(np.fft.rfft(y * np.hanning(n))) ** 2
        fr = np.fft.rfftfreq(n, 1.0 / rate)
        tot = power[fr > 0.25].sum()

        def band(fc, power=power, fr=fr):
            return power[np.abs(fr - fc) < 0.25].sum()

        x = rec["ram_m"][i] - rec["ram_m"][i].mean()
        ram_power = np.abs(np.fft.rfft(x * np.hanning(n))) ** 2

        def ram_band(fc, power=ram_power, fr=fr):
            return power[np.abs(fr - fc) < 0.25].sum()

        fundamental = ram_band(f)
        out.append(
            dict(
                id=r["id"],
                f=r["frequency_hz"],
                ram_harmonics_db=float(
                    10 * np.log10((ram_band(2 * f) + ram_band(3 * f)) / fundamental)
                ),
                ram_half_db=float(10 * np.log10(ram_band(f / 2) / fundamental)),
                ram_pp=float(np.ptp(rec["ram_m"][i])),
                frame_pp=float(np.ptp(rec["frame_m"][i])),
                head_pp=float(np.ptp(rec["head_rel_m"][i])),
                p_f=float(band(f) / tot),
                p_half=float(band(f / 2) / tot),
                breakaway=float(np.mean(z_abs[i] < 0.0)),
            )
        )
    return out


def verdicts(m: list[dict]) -> list[tuple[str, str, bool]]:
    """(thesis observation, this dataset, match) per run, by the criteria stated in README."""
    R = {int(d["f"]): d for d in m}
    top = max(d["frame_pp"] for d in m)
    rows = []
    for d in m:
        f = int(d["f"])
        ratio = d["frame_pp"] / d["ram_pp"]
        ba = d["breakaway"] > 0.0
        sub = d["p_half"]
        if f < 4:
            thesis = THESIS["low"]
            ok = 0.9 < ratio < 1.25 and not ba
        elif f < 6:
            thesis = THESIS["4-5"]
            ok = not ba and ratio > R.get(f - 1, d)["frame_pp"] / R.get(f - 1, d)["ram_pp"]
        elif f == 6:
            thesis = THESIS[6]
            ok = (
                ba
                and sub < 0.1
                and all(d["frame_pp"] > R[g]["frame_pp"] for g in (5, 7, 8, 9) if g in R)
            )
        elif f < 10:
            thesis = THESIS["7-9"]
            ok = d["frame_pp"] < R[6]["frame_pp"] if 6 in R else True
            if f == 9:
                ok = ok and sub < 0.1
        elif f == 10:
            thesis = THESIS[10]
            ok = sub > 0.5
        elif f == 11:
            thesis = THESIS[11]
            ok = sub > 0.5
        elif f == 12:
            thesis = THESIS[12]
            ok = d["frame_pp"] >= top
        elif f == 13:
            thesis = THESIS[13]
            ok = sub > 0.1
        elif f == 14:
            thesis = THESIS[14]
            nxt = [R[g] for g in (13, 16) if g in R]
            ok = sub < 0.1 and all(d["frame_pp"] < e["frame_pp"] for e in nxt) and ratio < 0.5
        else:
            thesis = THESIS["high"]
            ok = sub < 0.1 and ratio < 1.0 and ba
        shown = (
            f"frame {d['frame_pp'] * 1e3:.2f} mm pp ({ratio:.2f} x ram), head "
            f"{d['head_pp'] * 1e3:.2f} mm pp, f/2 share {sub:.2f}, "
            + (f"break-away {100 * d['breakaway']:.0f} % of the time" if ba else "no break-away")
            + f"; ram: harmonics {d['ram_harmonics_db']:.0f} dB, f/2 {d['ram_half_db']:.0f} dB"
        )
        rows.append((thesis, shown, ok))
    return rows


README = """\
# {name}: SYNTHETIC BS129 frequency sweep

**Not measured.** Generated by `scripts/make_bs129_sweep.py{mini_flag} --seed {seed}` from the
bench model in `scripts/bench_model.py`; rebuild it bit for bit with

    python scripts/make_bs129_sweep.py{mini_flag} --seed {seed} --overwrite

It stands in for the thesis's laboratory sweep (Secs. 3.2-3.4: ram rigidly attached to the
head centre, {n_runs} runs of {duration:g} s, {rate:g} Hz, control bar at 2.0 m), whose traces
survive only as missing figures.

## Files
- `manifest.yaml`, `fNN.csv`: format `pantojax-traces/1`; channels `ram_m` (ram LVDT),
  `head_rel_m` (head LVDT: head relative to the control bar), `frame_m` (DCDT at the
  control bar), changes from static rest in metres. `t_s` starts at 0, {lead:g} s after the
  run was started from rest, so every run starts mid-motion.
- `truth.yaml`: every value behind the data. **No fitting code may read it**: it is for
  tests and benchmarks that compare fitted values with the truth.

## How the data were made
The bench model is richer than the lumped model a fit uses (pantojax's rig: frame, head
suspension stop law, reduced head mass m_red on a head-flex spring K_f driven by the ram):

- true identification targets: K_h = {K_h:g} N/m, B_h = {B_h:g} N s/m, BRKWY = {BRKWY:g} N,
  K_f = {K_f:g} N/m, m_red = {m_red:g} kg (thesis: 9580 N/m, 300 N s/m, 260 N; K_f and
  m_red not given). Other values are those of `configs/bs129.yaml` (PRETEN calibrated to
  90 N uplift at 2.0 m).
- servo ram loaded by the head ({f_servo:g} Hz closed loop, stiffness {K_servo:.3g} N/m): the
  ram LVDT trace carries the head's reaction, impacts included;
- head structure as two flexible elements: ram -> {K_s:.3g} N/m -> {m_s:g} kg head centre
  -> {K_2:.0f} N/m -> m_red; the two springs in series give K_f, which is all the fitted
  model has;
- a true stop element in the suspension instead of Eq. (3.1)'s 1 mm exponential transition
  (no relative motion below break-away except the stops' elasticity);
- an upper-link bending mode on the control bar: {m_l:g} kg modal mass at {f_l:g} Hz,
  damping ratio {zeta_l:g}, taken out of the rigid control-bar mass (absent from the lumped
  model; it is what makes the frame anti-resonant near 14 Hz);
- ram command distorted by 2nd and 3rd harmonics: about {h_low:g} dB below 5 Hz, {h5:g} dB
  at 5 Hz, {h6:g} dB at 6 Hz and above (3rd = {h3:g} x 2nd), random phases;
- runs {f_lo:g}-{f_hi:g} Hz off the nominal frequencies (see `actual_frequency_hz`);
- recorder: 2nd-order Butterworth anti-alias filter at {aaf:g} Hz on every channel, white
  noise ({noise}), 12-bit A/D over each sensor's range ({ranges}), written to 1 um.

## What the runs show, against the thesis (Secs. 3.4, 3.5)
Measures: peak-to-peak amplitudes of the recorded traces; the share of the frame signal's
power within 0.25 Hz of f/2 (subharmonic) from a Hann-windowed spectrum; break-away = the
share of time the bench's head is off its stops (z < 0, from the simulation itself); ram:
the power of the ram LVDT trace at 2f and 3f together, and at f/2, relative to its
fundamental (the command's own distortion plus what the head's reaction adds). Sensor
noise alone gives about 0.1 mm peak to peak.
Criteria for "match": < 4 Hz frame/ram ratio 0.9-1.25 and no break-away; 4-5 Hz no break-away
and a ratio growing with frequency; 6 Hz break-away, f/2 share < 0.1 and a frame amplitude
above 5 and 7-9 Hz; 7-9 Hz frame below 6 Hz (9 Hz: f/2 share < 0.1); 10 and 11 Hz f/2
share > 0.5; 12 Hz the largest frame amplitude of all runs; 13 Hz f/2 share > 0.1; 14 Hz
f/2 share < 0.1, frame/ram < 0.5 and frame below 13 and 16 Hz; > 14 Hz f/2 share < 0.1,
frame/ram < 1, head breaking away.

| run | thesis | this dataset | match |
| --- | --- | --- | --- |
{table}

{summary}
"""


def departures(meas: list[dict], runs: list[dict]) -> str:
    """Where the full sweep departs from the thesis, in words, with the measured numbers."""
    R = {int(d["f"]): d for d in meas}
    amp = {int(r["frequency_hz"]): r["amplitude_m"] for r in runs}
    peak = max(meas, key=lambda d: d["frame_pp"])
    out = ["## Where it departs from the thesis"]
    if peak is not R.get(12):
        out.append(
            f"- 12 Hz is not the largest response: the subharmonic response is largest where it "
            f"sets in ({peak['id']}, frame {peak['frame_pp'] * 1e3:.1f} mm pp) and falls off "
            f"with frequency (12 Hz: {R[12]['frame_pp'] * 1e3:.1f} mm pp), a softening "
            "response like the 6 Hz resonance. In about 60 tuning runs, moving K_f (70-140 "
            "kN/m), m_red (3.5-8 kg), K_h, B_h and BRKWY (within 15 % of the thesis), the ram"
            " amplitude (1-1.8 mm) and the link mode (13.5-16.5 Hz, 3-5 kg) shifted the peak "
            "together with the break-away onset, but never put it at 12 Hz while 5 Hz stayed "
            "below break-away and 10 Hz subharmonic."
        )
    if 13 in R:
        out.append(
            f"- 13 Hz is a fully developed subharmonic (f/2 share {R[13]['p_half']:.2f}; the "
            f"ram trace carries f/2 at {R[13]['ram_half_db']:.0f} dB), where the thesis "
            "speaks only of subharmonic distortion (of the input, Sec. 3.4)."
        )
    if 5 in R and amp[5] != amp.get(6):
        out.append(
            f"- The 5 Hz run is driven at {amp[5] * 1e3:g} mm, the runs from 6 Hz up at "
            f"{amp[6] * 1e3:g} mm: at {amp[6] * 1e3:g} mm this bench breaks away already at "
            "5 Hz. Amplitudes per run are in the manifest: 0.26-1 cm peak to peak here, where the "
            "thesis gives 0.3-1 cm."
        )
    if 1 in R and 3 in R:
        r1 = R[1]["frame_pp"] / R[1]["ram_pp"]
        r3 = R[3]["frame_pp"] / R[3]["ram_pp"]
        low = [R[f]["head_pp"] for f in (1, 2, 3, 4, 5) if f in R]
        out.append(
            f"- The frame/ram ratio already rises below 4 Hz ({r1:.2f} at 1 Hz, {r3:.2f} at "
            "3 Hz): the head-structure flexure the thesis sees from 4 Hz starts gently below "
            f"it. Below break-away the head LVDT still shows {min(low) * 1e3:.2f}-"
            f"{max(low) * 1e3:.2f} mm pp: the stops' elasticity plus noise, no separation."
        )
    if 16 in R:
        out.append(
            "- A coupled frame/link mode just above the link mode's frequency makes 16 Hz the "
            f"strongest of the runs above 14 Hz (frame/ram "
            f"{R[16]['frame_pp'] / R[16]['ram_pp']:.2f})."
        )
    return "\n".join(out)


def write_readme(root: Path, spec, seed, mini, runs, meas) -> str:
    rows = verdicts(meas)
    lines = []
    for r, (thesis, shown, ok) in zip(runs, rows):
        lines.append(
            f"| {r['id']} ({r['actual_frequency_hz']:g} Hz, {r['amplitude_m'] * 1e3:g} mm) | "
            f"{thesis} | {shown} | "
            f"{'yes' if ok else '**no**'} |"
        )
    n_ok = sum(ok for _, _, ok in rows)
    misses = [r["id"] for r, (_, _, ok) in zip(runs, rows) if not ok]
    summary = f"{n_ok} of {len(rows)} runs match the thesis's description by these criteria."
    if misses:
        summary += " Not matched: " + ", ".join(misses) + "."
    if not mini:
        summary += "\n\n" + departures(meas, runs)
    else:
        summary += (
            " This is the small set for fast end-to-end tests; its runs are too short for"
            " the subharmonic measures to mean much."
        )
    b = BENCH
    text = README.format(
        name=spec["name"],
        mini_flag=" --mini" if mini else "",
        seed=seed,
        n_runs=len(runs),
        duration=spec["duration_s"],
        rate=spec["rate_hz"],
        lead=LEAD_S,
        K_h=TARGETS["head.K_h"],
        B_h=TARGETS["head.B_h"],
        BRKWY=TARGETS["head.BRKWY"],
        K_f=TARGETS["rig.K_f"],
        m_red=TARGETS["rig.m_red"],
        f_servo=b["f_servo"],
        K_servo=b["K_servo"],
        K_s=b["K_s"],
        m_s=b["m_s"],
        K_2=float(inner_spring(TARGETS["rig.K_f"], b["K_s"])),
        m_l=b["m_l"],
        f_l=b["f_l"],
        zeta_l=b["zeta_l"],
        h_low=H_LEVEL_DB["below_5"],
        h5=H_LEVEL_DB["at_5"],
        h6=H_LEVEL_DB["6_and_above"],
        h3=H3_OVER_H2,
        f_lo=F_OFFSET_HZ[0],
        f_hi=F_OFFSET_HZ[1],
        aaf=AAF_FRACTION * spec["rate_hz"],
        noise=", ".join(f"{k} {v['noise_m'] * 1e3:g} mm rms" for k, v in SENSORS.items()),
        ranges=", ".join(f"{k} {v['range_m'] * 1e2:g} cm" for k, v in SENSORS.items()),
        table="\n".join(lines),
        summary=summary,
    )
    (root / "README.md").write_text(text, encoding="utf-8")
    return summary


def write_truth(root: Path, spec, seed, model, runs):
    units = config_value_names()
    config = {}
    for sec, keys in units.items():
        config[sec] = {}
        for key, unit in keys.items():
            if sec == "operating":
                continue
            config[sec][key] = {"value": float(model_leaf(model, f"{sec}.{key}")), "unit": unit}
    config["operating"] = {"height": {"value": HEIGHT_M, "unit": "m"}}
    truth = {
        "format": "pantojax-truth/1",
        "dataset": spec["name"],
        "warning": "truth behind a synthetic dataset: for tests and benchmarks only; no "
        "fitting code may read this file",
        "generator": "scripts/make_bs129_sweep.py" + (" --mini" if spec is MINI else ""),
        "seed": seed,
        "fit_targets": {
            k: {"value": v, "unit": units[k.split(".")[0]][k.split(".")[1]]}
            for k, v in TARGETS.items()
        },
        "config": config,
        "bench": {
            "rig_drive": {
                "f_servo_hz": BENCH["f_servo"],
                "zeta_servo": BENCH["zeta_servo"],
                "K_servo_N_per_m": BENCH["K_servo"],
                "m_s_kg": BENCH["m_s"],
                "K_s_N_per_m": BENCH["K_s"],
                "c_s_N_s_per_m": BENCH["c_s"],
                "K_2_inner_spring_N_per_m": float(inner_spring(TARGETS["rig.K_f"], BENCH["K_s"])),
                "note": "K_s and K_2 in series give rig.K_f; m_s sits between them",
            },
            "stop_element": {"width_m": BENCH["stop_width"]},
            "link_mode": {
                "m_l_kg": BENCH["m_l"],
                "f_l_hz": BENCH["f_l"],
                "zeta_l": BENCH["zeta_l"],
                "note": "m_l is taken out of frame.mc (the rigid control-bar mass)",
            },
        },
        "ram_command": {
            "harmonic_level_db": dict(H_LEVEL_DB),
            "h3_over_h2": H3_OVER_H2,
            "spread_db": H_SPREAD_DB,
            "fade_in_s": RAMP_S,
        },
        "recording": {
            "lead_in_s": LEAD_S,
            "simulation_rate_hz": SIM_RATE_HZ,
            "sample_rate_hz": spec["rate_hz"],
            "duration_s": spec["duration_s"],
            "anti_alias": {"type": "butterworth-2", "cutoff_hz": AAF_FRACTION * spec["rate_hz"]},
            "adc_bits": ADC_BITS,
            "written_resolution_m": WRITE_RESOLUTION_M,
            "sensors": {k: dict(v) for k, v in SENSORS.items()},
        },
        "runs": runs,
    }
    text = yaml.safe_dump(truth, sort_keys=False, width=100)
    (root / "truth.yaml").write_text(text, encoding="utf-8")


def build(out: Path, seed: int, overwrite: bool, mini: bool) -> str:
    spec = MINI if mini else SWEEP
    rng = np.random.Generator(np.random.PCG64(seed))
    runs = draw_runs(rng, spec)
    model, _ = truth_model()
    bench = Bench(**BENCH)
    ts, ch, z_rest = simulate(model, bench, runs, spec["duration_s"])
    t, rec = record(ts, ch, spec, rng)
    step = int(round(SIM_RATE_HZ / spec["rate_hz"]))
    start = int(round(LEAD_S * SIM_RATE_HZ))
    z_abs = (ch["head_rel_m"] + z_rest[:, None])[:, start::step][:, : t.size]
    provenance = (
        f"generated by scripts/make_bs129_sweep.py{' --mini' if mini else ''} --seed {seed} "
        "from the pantojax bench model (scripts/bench_model.py: lumped BS129 rig model plus "
        "loaded servo ram, two-element head structure, true stop element, upper-link bending "
        "mode), with ram harmonic distortion, off-nominal frequencies, anti-alias filter, "
        "sensor noise and 12-bit quantisation; not measured"
    )
    description = (
        "SYNTHETIC reconstruction of the thesis's laboratory frequency sweep of the August "
        f"Stemman BS129 (Secs. 3.2-3.4): ram rigidly attached to the head centre, "
        f"{len(runs)} runs of {spec['duration_s']:g} s at {spec['rate_hz']:g} Hz. See "
        "README.md; truth values in truth.yaml (not for fitting code)."
    )
    data_runs = [
        dict(
            id=r["id"],
            frequency_hz=r["frequency_hz"],
            amplitude_m=r["amplitude_m"],
            actual_frequency_hz=r["actual_frequency_hz"],
            t_s=t,
            channels={k: rec[k][i] for k in SENSORS},
        )
        for i, r in enumerate(runs)
    ]
    pj.write_dataset(
        out,
        spec["name"],
        data_runs,
        description=description,
        synthetic=True,
        provenance=provenance,
        operating_height_m=HEIGHT_M,
        overwrite=overwrite,
    )
    write_truth(out, spec, seed, model, runs)
    meas = measure(t, rec, z_abs, spec, runs)
    return write_readme(out, spec, seed, mini, runs, meas)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description="Build the synthetic BS129 sweep dataset (bit-for-bit from a seed)."
    )
    p.add_argument(
        "--out",
        default=None,
        help="dataset folder (default datasets/bs129-sweep, or datasets/bs129-mini with --mini)",
    )
    p.add_argument("--seed", type=int, default=SEED, help=f"random seed (default {SEED})")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    p.add_argument(
        "--mini", action="store_true", help="the small 4-run set for fast end-to-end tests"
    )
    args = p.parse_args(argv)
    out = Path(args.out) if args.out else ROOT / "datasets" / (MINI if args.mini else SWEEP)["name"]
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not args.overwrite:
        print(
            f"error: {out}: exists and is not an empty folder; pass --overwrite to replace "
            "its dataset (manifest.yaml, CSVs, truth.yaml, README.md)",
            file=sys.stderr,
        )
        return 2
    t0 = time.perf_counter()
    try:
        summary = build(out, args.seed, args.overwrite, args.mini)
    except pj.InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    size = sum(f.stat().st_size for f in out.iterdir() if f.is_file())
    first = summary.splitlines()[0]
    print(f"wrote {out} ({size / 1e6:.2f} MB) in {time.perf_counter() - t0:.0f} s. {first}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
