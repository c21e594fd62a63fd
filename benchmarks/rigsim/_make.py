"""From cases to datasets: each case's runs as lanes, its noise-free twins for the
detectability, one vectorised integration for a whole batch of cases, then the recorder.

A case is a dict: `name`, `effects` [(kind, value), ...], `seed`, and optionally `height`
(m, default the config's), `ram_noise_m`, `recorder` (artefacts, see `_record.channel`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import _frame, _lanes, _record, _rig

FREQS = (3.0, 5.5, 8.0, 10.5, 13.0, 15.5, 18.0)  # nominal, Hz
TEST_HZ = (5.5, 10.5, 15.5)  # the diagnosis judges refits on these; D is measured on them
AMPLITUDE_M = 0.0015
DURATION_S = 4.5  # recorded
LEAD_S = 2.0  # simulated from rest before the recording (command faded in over 0.5 s)
RATE_HZ = 250.0
SIM_RATE_HZ = 8000.0  # the integrator's fixed step
OUT_RATE_HZ = 2000.0  # where lags and the recorder's filter act, before sampling
NOISE_M = {"ram_m": 1.0e-5, "head_rel_m": 1.5e-5, "frame_m": 2.0e-5}
D_SKIP_S = 1.0  # the start of each recording left out of D
BAR_MASS_KG = 4.0  # the flexing part of the control bar (of m_c = 7.075 kg)
SENSOR_EFFECTS = ("sensor_lag_frame", "sensor_lag_head", "sensor_lag_both")


def apply(lane: dict, kind: str, value, cfg: dict) -> None:
    """Plant one physical effect in a lane (sensor lags are the recorder's, not here)."""
    if kind == "link_mode":
        lane.update(m_l=value, f_l=12.7, zeta_l=0.03)
    elif kind == "head_mode":
        lane.update(m_s=value, f_s=21.0, zeta_s=0.03)
    elif kind == "bar_flex":
        lane.update(flex=True, m_b=BAR_MASS_KG, f_b=value, zeta_b=0.03)
    elif kind == "stop_element":  # a true stop as stiff as the config's K_hstf, sharper
        lane.update(true_stop=True, k_stop=cfg["head"]["K_hstf"], w_stop=value, hc_alpha=0.3)
    elif kind == "stop_stiff":  # (stiffness N/m, width m)
        lane.update(true_stop=True, k_stop=value[0], w_stop=value[1], hc_alpha=0.3)
    elif kind == "impact_damping":
        lane.update(B_imp=value)
    elif kind == "head_friction":
        lane.update(Bhc=value)
    elif kind == "frame_friction":
        lane.update(Bbc=value)
    elif kind == "ram_delay":
        lane.update(delay=value)
    elif kind == "time_base":
        lane.update(eps=value, t_rec=LEAD_S)
    elif kind == "air_drag":
        lane.update(c_drag=value)
    elif kind == "frame_hardening":
        lane.update(k3=value)
    elif kind == "ram_backlash":
        lane.update(backlash=value)
    elif kind not in SENSOR_EFFECTS:
        raise KeyError(f"unknown effect {kind!r}")


def lags(effects) -> dict:
    out = {"frame_m": 0.0, "head_rel_m": 0.0}
    for kind, v in effects:
        if kind in ("sensor_lag_frame", "sensor_lag_both"):
            out["frame_m"] = v
        if kind in ("sensor_lag_head", "sensor_lag_both"):
            out["head_rel_m"] = v
    return out


def rams(seed: int):
    """The case's ram commands (one per run: off-nominal frequency, harmonics, phases) and
    its random generator for the noise."""
    rng = np.random.default_rng(seed)
    n = len(FREQS)
    f = np.asarray(FREQS) + rng.uniform(-0.15, 0.15, n)
    h2 = rng.uniform(0.02, 0.08, n)
    cmds = [
        dict(amp=AMPLITUDE_M, freq=f[i], h2=h2[i], p2=p2, h3=0.6 * h2[i], p3=p3, p1=p1)
        for i, (p2, p3, p1) in enumerate(rng.uniform(-np.pi, np.pi, (n, 3)))
    ]
    return cmds, rng


def variants(case):
    """(label, effects, runs) to simulate: the case itself on every run; for D, the rig
    without effects and (for several effects) each effect alone, on the test runs."""
    eff = list(case["effects"])
    test = [i for i, f in enumerate(FREQS) if f in TEST_HZ]
    out = [("full", eff, list(range(len(FREQS))))]
    if eff:
        out.append(("clean", [], test))
    if len(eff) > 1:
        out += [(f"alone:{k}", [(k, v)], test) for k, v in eff]
    return out


def simulate(cases, cfg):
    """Integrate every variant of every case in one batch; returns {(case index, label):
    (runs, {channel: noise-free array (runs, samples at OUT_RATE_HZ)})} and the time axis."""
    fr = _lanes.frame_for(cfg)
    heights = sorted({float(c.get("height", cfg["operating"]["height"])) for c in cases})
    tab = _frame.tables(fr, heights)
    lanes, keys = [], []
    for ci, c in enumerate(cases):
        cmds, _ = rams(c["seed"])
        for label, eff, runs in variants(c):
            for i in runs:
                ln = _lanes.base(cfg)
                ln.update(cmds[i], H=float(c.get("height", cfg["operating"]["height"])))
                for kind, v in eff:
                    apply(ln, kind, v, cfg)
                lanes.append(ln)
                keys.append((ci, label, i))
    L = _lanes.stack(lanes, tab)
    every = int(round(SIM_RATE_HZ / OUT_RATE_HZ))
    t, fm, hm = _rig.integrate(
        L, tab, duration=LEAD_S + DURATION_S, rate_hz=SIM_RATE_HZ, save_every=every
    )
    out = {}
    for row, (ci, label, i) in enumerate(keys):
        runs, ch = out.setdefault((ci, label), ([], {"frame_m": [], "head_rel_m": []}))
        runs.append(i)
        ch["frame_m"].append(fm[row])
        ch["head_rel_m"].append(hm[row])
    for k, (runs, ch) in out.items():
        out[k] = (runs, {n: np.array(v) for n, v in ch.items()})
    return out, t


def _lagged(ch, effects):
    taus = lags(effects)
    return {n: _record.lag(x, taus[n], OUT_RATE_HZ) for n, x in ch.items()}


def detectability(sims, ci, case):
    """D of the case's effects together, and of each alone: RMS over the test runs of the
    noise-free change of frame_m and head_rel_m (after the first D_SKIP_S of the
    recording), over the sensor noise, as in benchmarks/diagnose.py."""
    if not case["effects"]:
        return 0.0, {}
    test = sims[(ci, "clean")][0]
    skip = int(round((LEAD_S + D_SKIP_S) * OUT_RATE_HZ))
    step = int(round(OUT_RATE_HZ / RATE_HZ))
    clean = sims[(ci, "clean")][1]

    def D(label, effects):
        runs, ch = sims[(ci, label)]
        ch = _lagged(ch, effects)
        rows = [runs.index(i) for i in test]
        num = 0.0
        for n in ("frame_m", "head_rel_m"):
            d = (ch[n][rows] - clean[n])[:, skip::step]
            num += float(np.mean(d**2)) / NOISE_M[n] ** 2
        return float(np.sqrt(num / 2))

    each = {}
    if len(case["effects"]) > 1:
        each = {k: D(f"alone:{k}", [(k, v)]) for k, v in case["effects"]}
    return D("full", case["effects"]), each


def recorded(sims, t, ci, case, cfg):
    """The case's runs as the recorder writes them (noise, lags, artefacts)."""
    cmds, rng = rams(case["seed"])
    runs, ch = sims[(ci, "full")]
    ch = _lagged(ch, case["effects"])
    n_rec = int(round(DURATION_S * RATE_HZ)) + 1
    start = int(round(LEAD_S * OUT_RATE_HZ))
    step = int(round(OUT_RATE_HZ / RATE_HZ))
    # the recorder sees the command itself (the ram's LVDT): on the internal grid
    lane = {k: np.array([cmds[i][k] for i in runs]) for k in cmds[0]}
    lane["ramp"] = np.full(len(runs), 0.5)
    ram = _rig.command({k: v[:, None] for k, v in lane.items()}, t[None, :])[0]
    sig = dict(NOISE_M, ram_m=case.get("ram_noise_m", NOISE_M["ram_m"]))
    rec = case.get("recorder")
    out = {}
    for name, x in (("ram_m", ram), ("head_rel_m", ch["head_rel_m"]), ("frame_m", ch["frame_m"])):
        y = _record.channel(
            x, rate=OUT_RATE_HZ, step=step, sigma=sig[name], rng=rng, rec=rec, t=t[None, :],
            name=name,
        )
        out[name] = y[:, start // step : start // step + n_rec]
    ts = np.round(np.arange(n_rec) / RATE_HZ, 6)
    return [
        dict(
            id=f"r{i}",
            frequency_hz=FREQS[i],
            actual_frequency_hz=cmds[i]["freq"],
            amplitude_m=AMPLITUDE_M,
            t_s=ts,
            **{n: out[n][j] for n in out},
        )
        for j, i in enumerate(runs)
    ]


def diagnosis_config(data, path, *, source=None):
    """Write the config the benchmark diagnoses a case with (`python -m fit diagnose
    --config PATH`): configs/bs129.yaml with the case's dataset, the benchmark's split
    (fit on 3, 8, 13, 18 Hz; refits judged on TEST_HZ), short windows, and the rig's
    friction-free truth for the two Coulomb frictions (see `_lanes.FRICTION_FREE`)."""
    import yaml

    doc = yaml.safe_load(Path(source or _frame.CONFIG).read_text())
    doc["head"]["B_hc"]["value"] = 0.0
    doc["frame"]["B_bc"]["value"] = 0.0
    doc["fit"]["dataset"] = str(Path(data).resolve())
    doc["fit"]["split"] = {"heldout_hz": list(TEST_HZ), "fit_max_hz": 100.0}
    doc["fit"]["windows"] = {"length_s": 0.5, "per_run": 2, "skip_s": 1.0}
    doc["fit"]["optimiser"] = {"max_iterations": 12, "tolerance": 1e-6}
    doc["fit"]["bands_hz"] = [6.0, 13.5]
    doc["diagnose"] = {"test_hz": list(TEST_HZ), "refit_iterations": 10}
    Path(path).write_text(yaml.safe_dump(doc, sort_keys=False))
    return Path(path)


def write_cases(cases, root, cfg=None, folders=None):
    """Simulate `cases` in one batch and write each as a dataset folder root/<name> (or
    the matching entry of `folders`);
    returns one dict per case: folder, detectability, detectability_each, seconds."""
    import time

    cfg = _frame.read_config() if cfg is None else cfg
    t0 = time.perf_counter()
    sims, t = simulate(cases, cfg)
    per = (time.perf_counter() - t0) / max(len(cases), 1)
    out = []
    for ci, c in enumerate(cases):
        D, each = detectability(sims, ci, c)
        runs = recorded(sims, t, ci, c, cfg)
        folder = Path(root) / c["name"] if folders is None else Path(folders[ci])
        truth = dict(
            case={k: v for k, v in c.items() if k != "effects"},
            effects=[[k, list(v) if isinstance(v, tuple) else v] for k, v in c["effects"]],
            rig={k: float(v) for k, v in _lanes.base(cfg).items() if isinstance(v, float)},
            detectability=D,
            detectability_each=each,
        )
        _record.write_dataset(
            folder,
            name=f"rigsim-{c['name']}",
            description=f"withheld-effect benchmark case {c['name']} ({c['group']})",
            provenance=(
                "benchmarks/rigsim (independent numpy rig simulator, not pantojax),"
                f" case {c['name']}, seed {c['seed']}; rebuild: python -m benchmarks.rigsim"
                f" --write-case {c['name']} --seed-offset {c['seed'] - c.get('seed0', c['seed'])}"
                + c.get("variant", "")
            ),
            height=float(c.get("height", cfg["operating"]["height"])),
            runs=runs,
            truth=truth,
        )
        diagnosis_config(folder, folder / "diagnose.yaml")
        out.append(dict(folder=folder, detectability=D, detectability_each=each, seconds=per))
    return out
