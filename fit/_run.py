"""The fit job: config + dataset -> fitted parameters, standard errors, gaps by run and band.

Everything here is plain orchestration over `_windows`, `_loss` and `_optimise`; the diagnosis
reuses `prepare`, `run_lm` and `evaluate` with augmented models.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from pantojax import Config, Dataset, InputError, SolverOptions

from ._loss import make_problem, residuals, window_arrays, window_channels
from ._optimise import LMResult, LMState, fit_nuisance, levenberg_marquardt
from ._spec import FitSpec
from ._windows import WindowSet, cut_windows


def short_name(key: str) -> str:
    return key.split(".")[-1]


@dataclasses.dataclass
class Prepared:
    """A fit problem cut from a dataset: windows of fitted and held-out runs."""

    spec: FitSpec
    dataset: Dataset
    height: float
    fit_ids: tuple
    heldout_ids: tuple
    W_fit: WindowSet
    W_held: WindowSet | None
    scale: np.ndarray


def split_runs(spec: FitSpec, ds: Dataset):
    fit_ids = tuple(r.id for r in ds.runs if spec.role(r.frequency_hz) == "fit")
    held = tuple(r.id for r in ds.runs if spec.role(r.frequency_hz) == "heldout")
    if not fit_ids:
        raise InputError(
            "no run is left to fit after the split (fit.split: heldout_hz, fit_min_hz,"
            f" fit_max_hz); runs are at {sorted({r.frequency_hz for r in ds.runs})} Hz",
            where=str(ds.root or ds.name),
        )
    return fit_ids, held


def prepare(spec: FitSpec, ds: Dataset) -> Prepared:
    fit_ids, held = split_runs(spec, ds)
    kw = dict(
        channels=spec.channels,
        length_s=spec.window_s,
        per_run=spec.windows_per_run,
        skip_s=spec.skip_s,
        rate_hz=spec.rate_hz or float(min(r.sample_rate_hz for r in ds.runs)),
        ram_smoothing=spec.ram_smoothing,
    )
    W_fit = cut_windows(ds, fit_ids, **kw)
    W_held = cut_windows(ds, held, **kw) if held else None
    # Channels are weighted by their typical size over the fitted windows, so a fit is not
    # dominated by whichever channel moves most; noise level is estimated afterwards.
    rms = np.sqrt(
        np.sum(W_fit.target**2 * W_fit.mask, axis=(0, 2)) / np.maximum(W_fit.mask.sum((0, 2)), 1)
    )
    scale = 1.0 / np.maximum(rms, 1e-6)
    return Prepared(spec, ds, float(ds.operating_height_m), fit_ids, held, W_fit, W_held, scale)


def window_solver_options(window_s: float) -> SolverOptions:
    """Solver settings for windows: the default solver, with max_steps sized to the window
    (the sweep needs ~1600 steps per simulated second at 20 Hz; 20000/s leaves a wide margin
    and stops a trial step at absurd parameters quickly)."""
    return SolverOptions(max_steps=int(max(4096, math.ceil(20000 * window_s))))


def build_problem(cfg: Config, prep: Prepared, *, effects=(), extra=(), options=None):
    """The `Problem` for the configured parameters plus `extra` (name, getter, lo, hi, start)
    effect parameters; a getter is 'effects[i].field' or a callable on (model, effects)."""
    spec = prep.spec
    getters = list(spec.parameters) + [e[1] for e in extra]
    bounds = [spec.bounds[k] for k in spec.parameters] + [(e[2], e[3]) for e in extra]
    prob = make_problem(
        cfg.model,
        effects,
        getters,
        bounds,
        height=prep.height,
        channels=spec.channels,
        scale=prep.scale,
        options=options or window_solver_options(spec.window_s),
    )
    start = [spec.start[k] for k in spec.parameters] + [e[4] for e in extra]
    return prob, np.asarray(start, dtype=float)


def start_nuisance(W: WindowSet, offsets: bool) -> np.ndarray:
    """Each window's starting nuisance: its two start-rate estimates and, with `offsets`,
    zero offsets of its two measured start positions (fitted: the measured positions carry
    the sensors' noise, which would otherwise start every window off the true state, an
    errors-in-variables bias of the fit)."""
    if not offsets:
        return W.rate0.copy()
    return np.concatenate([W.rate0, np.zeros((W.n_windows, 2))], axis=1)


def run_lm(prob, start, W: WindowSet, spec: FitSpec, *, state=None, progress=None, checkpoint=None):
    Wa = window_arrays(W)
    if state is None:
        u0 = np.asarray(prob.from_params(jnp.asarray(start)))
        V0 = start_nuisance(W, spec.start_offsets)
        state = LMState(u=u0, V=V0, lam=1e-2, iteration=0, cost=math.nan, history=[])
    return levenberg_marquardt(
        prob,
        Wa,
        state,
        max_iterations=spec.max_iterations,
        tolerance=spec.tolerance,
        progress=progress,
        checkpoint=checkpoint,
    )


AT_BOUND = 1e-3  # within this fraction of the log range from a bound: reported at the bound


def at_bound(prob, u) -> list:
    """'lower', 'upper' or None per fitted parameter: whether it ended within AT_BOUND of
    its log range from a bound (there the bound, not the data, sets its value)."""
    s = np.asarray(jax.nn.sigmoid(jnp.asarray(u)))
    return ["lower" if x < AT_BOUND else "upper" if x > 1 - AT_BOUND else None for x in s]


def parameter_table(prob, res: LMResult, names, units, keys):
    """Values and standard errors per parameter, and the correlation matrix. A standard error
    that does not exist (a parameter at a bound, or one the data do not fix) is None, with a
    `stderr_reason`; its correlations are None too."""
    u = jnp.asarray(res.state.u)
    p = np.asarray(prob.to_params(u))
    dp = np.asarray(prob.dparams_du(u))
    sd_u = np.sqrt(np.maximum(np.diag(res.cov_u), 0.0))
    se = np.abs(dp) * sd_u
    se_robust = np.abs(dp) * np.sqrt(np.maximum(np.diag(res.cov_u_robust), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = res.cov_u / np.outer(sd_u, sd_u)
    corr = np.nan_to_num(corr)
    bound = at_bound(prob, u)
    cov = res.covariance
    missing = {}
    for i in range(len(names)):
        if bound[i]:
            lim = float(np.exp(prob.log_lo[i] if bound[i] == "lower" else prob.log_hi[i]))
            missing[i] = (
                f"at its {bound[i]} bound {lim:g}: the bound, not the data, sets the value;"
                " widen the bounds or stop fitting it"
            )
        elif i in cov.not_identified:
            missing[i] = cov.reason
    out = {}
    for i, n in enumerate(names):
        rel = max(se[i], se_robust[i]) / p[i]
        others = [abs(corr[i, j]) for j in range(len(names)) if j != i and j not in missing]
        weak = bool(i in missing or rel > 0.05 or (others and max(others) > 0.98))
        out[n] = {
            "key": keys[i],
            "value": float(p[i]),
            "stderr": None if i in missing else float(se[i]),
            "stderr_robust": None if i in missing else float(se_robust[i]),
            "relative_stderr": None if i in missing else float(rel),
            "unit": units[i],
            "weakly_identified": weak,
            "at_bound": bound[i],
        }
        if i in missing:
            out[n]["stderr_reason"] = missing[i]
    P = len(names)
    table = [
        [
            1.0 if i == j else None if i in missing or j in missing else round(float(corr[i, j]), 6)
            for j in range(P)
        ]
        for i in range(P)
    ]
    return out, table


@dataclasses.dataclass
class Evaluation:
    """Residuals of a fitted model on a window set, per run and channel."""

    per_run: dict  # run id -> channel -> {rms_residual_m, rms_signal_m, gap}
    model: dict  # channel -> (K, n) model traces
    V: np.ndarray
    ok: np.ndarray


def evaluate(prob, u, W: WindowSet, *, V=None, refine=True, offsets=False) -> Evaluation:
    """Residual statistics on windows, refining only the nuisance (start rates, and with
    `offsets` start-position offsets) when `refine`."""
    Wa = window_arrays(W)
    V = start_nuisance(W, offsets) if V is None else V
    if refine:
        V = fit_nuisance(prob, u, V, Wa)
    ch, ok = window_channels(prob, jnp.asarray(u), jnp.asarray(V), Wa)
    ch = {k: np.asarray(v) for k, v in ch.items()}
    ok = np.asarray(ok)
    if getattr(prob, "free_offsets", False):  # compared up to a constant: the model as fitted
        for ci, c in enumerate(W.channels):
            m = W.mask[:, ci]
            off = np.sum((ch[c] - W.target[:, ci]) * m, axis=1) / np.maximum(m.sum(1), 1)
            ch[c] = ch[c] - off[:, None]
    per_run = {}
    for ri, rid in enumerate(W.run_ids):
        sel = W.run == ri
        d = {}
        for ci, c in enumerate(W.channels):
            m = W.mask[sel, ci]
            res = (ch[c][sel] - W.target[sel, ci]) * m
            sig = W.target[sel, ci] * m
            sig = sig - np.sum(sig) / max(m.sum(), 1)
            n = max(m.sum(), 1)
            rr = float(np.sqrt(np.sum(res**2) / n))
            rs = float(np.sqrt(np.sum((sig * m) ** 2) / n))
            d[c] = {"rms_residual_m": rr, "rms_signal_m": rs, "gap": rr / max(rs, 1e-12)}
        per_run[rid] = d
    return Evaluation(per_run, ch, V, ok)


def band_gaps(spec: FitSpec, ds: Dataset, ev: Evaluation) -> dict:
    """Relative gap (residual RMS over signal RMS, pooled) by frequency band and channel."""
    bands: dict = {}
    for rid, d in ev.per_run.items():
        b = spec.band(ds.run(rid).frequency_hz)
        e = bands.setdefault(b, {"runs": [], "_res": {}, "_sig": {}})
        e["runs"].append(rid)
        for c, s in d.items():
            e["_res"][c] = e["_res"].get(c, 0.0) + s["rms_residual_m"] ** 2
            e["_sig"][c] = e["_sig"].get(c, 0.0) + s["rms_signal_m"] ** 2
    out = {}
    for b, e in bands.items():
        row = {"runs": e["runs"]}
        tr = ts = 0.0
        for c in e["_res"]:
            row[c] = math.sqrt(e["_res"][c] / max(e["_sig"][c], 1e-30))
            tr, ts = tr + e["_res"][c], ts + e["_sig"][c]
        row["all"] = math.sqrt(tr / max(ts, 1e-30))
        out[b] = row
    return dict(sorted(out.items(), key=lambda kv: float(kv[0].split("-")[0])))


def total_gap(ev: Evaluation) -> float:
    tr = sum(s["rms_residual_m"] ** 2 for d in ev.per_run.values() for s in d.values())
    ts = sum(s["rms_signal_m"] ** 2 for d in ev.per_run.values() for s in d.values())
    return math.sqrt(tr / max(ts, 1e-30))


def loss_per_sample(prob, u, V, W: WindowSet) -> float:
    r, ok = residuals(prob, jnp.asarray(u), jnp.asarray(V), window_arrays(W))
    return float(np.sum(np.asarray(r) ** 2) / max(W.mask.sum(), 1))


def missed_channel_warning(channel: str, gap: float) -> str:
    """The warning for a channel the fitted model misses by more than its own signal on the
    fit runs (`gap` = residual RMS over signal RMS > 1)."""
    return (
        f"warning: channel {channel}: on the fit runs the fitted model misses it by more"
        f" than its own signal (residual RMS {gap:.3g} x signal RMS): a model that"
        " stayed at rest would do better; check the channel's name, sign, units and"
        " zero (channels are changes from static rest)"
    )


def channel_gaps_of(ev: Evaluation, ids) -> dict:
    """Per channel, residual RMS over signal RMS pooled over the runs `ids` of an
    evaluation (each run's RMS values weighted alike, as `fit._job.channel_gaps`)."""
    res, sig = {}, {}
    for rid in ids:
        for c, s in ev.per_run.get(rid, {}).items():
            res[c] = res.get(c, 0.0) + s["rms_residual_m"] ** 2
            sig[c] = sig.get(c, 0.0) + s["rms_signal_m"] ** 2
    return {c: math.sqrt(res[c] / sig[c]) for c in res if sig[c] > 0}
