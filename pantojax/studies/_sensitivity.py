"""Gradient sensitivities: elasticities of smooth response metrics with respect to every
physical parameter, by forward-mode differentiation through the diffrax solve."""

import dataclasses
import time
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._keys import config_value_names
from .._loads import (
    make_load,
)
from .._params import Pantograph
from .._rig import make_field
from .._simulate import SolverOptions, observe
from .._smooth import smooth_step
from .._static import calibrate_preten
from ._points import (
    WIRE_DAMPING,
    WIRE_STIFFNESS,
    _solve,
)
from ._results import _jsonable, _py
from ._varied import check_keys, get_value, set_value

SENSITIVITY_METRICS = (
    "contact_force_rms_N",
    "loss_of_contact_smooth",
    "frame_peak_smooth_m",
    "suspension_force_peak_smooth_N",
)
SENSITIVITY_CONTACTS = ("spring", "rig", "wire")


def physical_keys() -> list[str]:
    """Every physical parameter of the frame, head and rig, as config keys (smoothing
    widths and g left out)."""
    names = config_value_names()
    return [f"{sec}.{k}" for sec in ("frame", "head", "rig") for k in names[sec]]


def smooth_metrics(ch, mask, contact: str, *, force_width, p: int) -> dict:
    """Differentiable versions of the study metrics, on `mask`.

    contact_force_rms_N: RMS of F_c about its mean. loss_of_contact_smooth: the mean of
    smooth_step(-F_c, force_width), the time fraction with F_c < 0 (the contact would
    have let go); for the one-sided wire, whose F_c never goes below zero, it is
    2 smooth_step(-F_c, force_width) = 1 - F_c / sqrt(F_c^2 + width^2), 1 without contact.
    frame_peak_smooth_m, suspension_force_peak_smooth_N: p-means (mean |x|^p)^(1/p), a
    smooth stand-in for the peak (below it by a factor that depends on the waveform, not
    on the parameters to first order, so elasticities compare with those of the peak).
    """
    w = mask.astype(jnp.float64)
    n = jnp.sum(w)

    def mean(x):
        return jnp.sum(w * x) / n

    def pmean(x):
        scale = jax.lax.stop_gradient(jnp.max(jnp.where(mask, jnp.abs(x), 0.0))) + 1e-300
        return scale * mean((x / scale) ** p) ** (1.0 / p)

    Fc = ch["contact_force_N"]
    dF = Fc - mean(Fc)
    step = smooth_step(-Fc, force_width)
    lost = 2.0 * step if contact == "wire" else step
    return {
        "contact_force_rms_N": jnp.sqrt(mean(dF**2)),
        "loss_of_contact_smooth": mean(lost),
        "frame_peak_smooth_m": pmean(ch["frame_m"]),
        "suspension_force_peak_smooth_N": pmean(ch["suspension_force_N"]),
    }


@dataclasses.dataclass
class SensitivityResult:
    """Elasticities d ln(metric) / d ln(parameter) over a frequency sweep.

    Attributes:
        keys: the parameters (config keys).
        values: their nominal values.
        frequencies: Hz.
        metrics: metric name -> (frequencies,) nominal values.
        derivative: metric -> (frequencies, keys) d metric / d parameter (per unit).
        elasticity: metric -> (frequencies, keys); 0 for a parameter whose value is 0
            (its derivative is still in `derivative`), NaN where the metric is 0.
        settings: how it was computed.
    """

    keys: list[str]
    values: np.ndarray
    frequencies: np.ndarray
    metrics: dict[str, np.ndarray]
    derivative: dict[str, np.ndarray]
    elasticity: dict[str, np.ndarray]
    settings: dict

    def ranking(self, metric: str, floor: float = 0.01) -> list[dict]:
        """Parameters ranked by the RMS over frequency of |elasticity| for `metric`,
        leaving out frequencies where the metric is below `floor` times its largest value
        over the sweep (an elasticity of a near-zero metric is large and says little)."""
        E = self.elasticity[metric].copy()
        M = np.abs(self.metrics[metric])
        if np.any(np.isfinite(M)):
            E[M < floor * np.nanmax(M)] = np.nan
        valid = np.isfinite(E)
        count = valid.sum(axis=0)
        sq = np.where(valid, E, 0.0) ** 2
        # NaN where no frequency is left (a metric that is zero over the whole sweep)
        score = np.where(count > 0, np.sqrt(sq.sum(axis=0) / np.maximum(count, 1)), np.nan)
        peak_i = np.nanargmax(np.abs(np.where(np.isnan(E), 0.0, E)), axis=0)
        order = np.argsort(-np.nan_to_num(score, nan=-1.0), kind="stable")
        return [
            {
                "parameter": self.keys[j],
                "value": float(self.values[j]),
                "rms_elasticity": _py(score[j]),
                "largest_elasticity": _py(E[peak_i[j], j]),
                "at_frequency_hz": float(self.frequencies[peak_i[j]]),
            }
            for j in order
        ]

    def rows(self) -> list[dict]:
        out = []
        for i, f in enumerate(self.frequencies):
            for j, k in enumerate(self.keys):
                row = {"frequency_hz": float(f), "parameter": k, "value": float(self.values[j])}
                for m in self.metrics:
                    row[m] = _py(self.metrics[m][i])
                    row[f"elasticity_{m}"] = _py(self.elasticity[m][i, j])
                    row[f"derivative_{m}"] = _py(self.derivative[m][i, j])
                out.append(row)
        return out

    def to_json(self) -> dict:
        return {
            "settings": _jsonable(self.settings),
            "parameters": [{"key": k, "value": float(v)} for k, v in zip(self.keys, self.values)],
            "frequencies_hz": self.frequencies.tolist(),
            "metrics": {m: _jsonable(v) for m, v in self.metrics.items()},
            "elasticity": {m: _jsonable(v) for m, v in self.elasticity.items()},
            "ranking": {m: self.ranking(m) for m in self.metrics},
        }


@dataclasses.dataclass(frozen=True)
class _SensSpec:
    """The static part of a sensitivity study (hashable: part of the jit cache key)."""

    keys: tuple[str, ...]
    contact: str
    options: SolverOptions
    force_width: float
    p: int
    hold: float | None


def _sens_point(model, spec: _SensSpec, scales, s, f, drive, ts, settle):
    """The metrics at frequency f with parameter k at p0_k + scales_k s_k; `drive` is
    (amplitude, height, stiffness, damping)."""
    a, height, stiffness, damping = drive
    for k, sc, si in zip(spec.keys, scales, s):
        model = set_value(model, k, get_value(model, k) + sc * si)
    if spec.hold is not None:
        model = calibrate_preten(model, height, spec.hold)
    load = make_load(spec.contact, f, a, stiffness, damping)
    field = make_field(model, load, height)
    ys, finished, _ = _solve(field, field.rest_state(), ts, spec.options)
    ch = observe(field, ts, ys)
    met = smooth_metrics(ch, ts >= settle, spec.contact, force_width=spec.force_width, p=spec.p)
    vec = jnp.stack([met[m] for m in SENSITIVITY_METRICS])
    return vec, (vec, finished)


@eqx.debug.assert_max_traces(max_traces=None)  # counted: `trace_counts`
def _sens_freq(model, spec: _SensSpec, scales, f, drive, ts, settle):

    def g(s):
        return _sens_point(model, spec, scales, s, f, drive, ts, settle)

    jac, (vals, finished) = jax.jacfwd(g, has_aux=True)(jnp.zeros(len(spec.keys)))
    return jac, vals, finished


_sens_jit = eqx.filter_jit(
    eqx.filter_vmap(_sens_freq, in_axes=(None, None, None, 0, None, None, None))
)


def sensitivities(
    model: Pantograph,
    *,
    height: float,
    frequencies,
    amplitude: float = 0.01,
    keys: Sequence[str] | None = None,
    duration: float = 4.0,
    settle: float = 2.0,
    sample_rate: float = 500.0,
    contact: str = "spring",
    stiffness: float = WIRE_STIFFNESS,
    damping: float = WIRE_DAMPING,
    force_width: float = 5.0,
    p: int = 16,
    hold_uplift: float | None = None,
    chunk_size: int = 8,
    options: SolverOptions = SolverOptions(adjoint="forward"),
) -> SensitivityResult:
    """Elasticities of the `SENSITIVITY_METRICS` with respect to every physical parameter,
    by forward-mode differentiation (jax.jacfwd) through the diffrax solve, vmapped over
    the frequency sweep (in chunks of `chunk_size` frequencies).

    Each parameter is perturbed as p = p0 + |p0| s (or p0 + s when p0 = 0), so the
    derivative in s at 0, divided by the metric, is the elasticity d ln M / d ln p.
    The static rest (equilibrium) moves with the parameters; PRETEN is not recalibrated.

    Arguments:
        contact: "spring" (two-sided wire spring on m_h, the default: F_c < 0 marks where
            a wire would let go, and the response is smooth in the parameters), "rig"
            (the test rig, where K_f, c_f, m_red act) or "wire" (one-sided; its
            loss-of-contact bouncing is chaotic, so derivatives over long runs are not
            meaningful).
        force_width: the smooth step's width for the loss-of-contact fraction, N.
        hold_uplift: if given, PRETEN is re-solved after each perturbation so the static
            uplift stays at this value (N): the sensitivities then show the dynamics alone,
            not the shift of the uplift (and PRETEN's own elasticity is 0).
        p: the p-mean exponent (even) standing in for peaks.
        options: solver settings; adjoint "forward" is what jacfwd needs.

    Returns:
        A `SensitivityResult`.
    """
    if contact not in SENSITIVITY_CONTACTS:
        raise ValueError(f"contact must be one of {SENSITIVITY_CONTACTS}, got {contact!r}")
    if p % 2 or p < 2:
        raise ValueError(f"p must be an even integer >= 2, got {p!r}")
    if not 0 <= settle < duration:
        raise ValueError(f"settle must lie in [0, duration), got {settle!r}")
    keys = list(physical_keys() if keys is None else keys)
    check_keys(keys, where="keys")
    values = np.array([float(get_value(model, k)) for k in keys])
    scales = jnp.asarray(np.where(values != 0.0, np.abs(values), 1.0))
    freqs = np.atleast_1d(np.asarray(frequencies, dtype=float))
    ts = jnp.asarray(np.arange(int(round(duration * sample_rate)) + 1) / sample_rate)
    n = freqs.size
    n_chunks = -(-n // chunk_size)
    padded = np.concatenate([freqs, np.repeat(freqs[-1:], n_chunks * chunk_size - n)])
    spec = _SensSpec(tuple(keys), contact, options, float(force_width), int(p), hold_uplift)
    drive = tuple(jnp.asarray(float(x)) for x in (amplitude, height, stiffness, damping))
    t0 = time.perf_counter()
    jacs, vals, res = [], [], []
    for c in range(n_chunks):
        fc = jnp.asarray(padded[c * chunk_size : (c + 1) * chunk_size])
        j, v, r = _sens_jit(model, spec, scales, fc, drive, ts, jnp.asarray(float(settle)))
        jacs.append(np.asarray(j))
        vals.append(np.asarray(v))
        res.append(np.asarray(r))
    jac = np.concatenate(jacs)[:n]  # (F, M, P): d metric / d s
    val = np.concatenate(vals)[:n]  # (F, M)
    finished = np.concatenate(res)[:n]
    if not np.all(finished):
        bad = freqs[~finished]
        raise RuntimeError(f"sensitivity solves did not finish at {bad.tolist()} Hz")
    sc = np.asarray(scales)
    sign = np.where(values != 0.0, np.sign(values), 0.0)
    metrics, deriv, elast = {}, {}, {}
    for i, m in enumerate(SENSITIVITY_METRICS):
        metrics[m] = val[:, i]
        deriv[m] = jac[:, i, :] / sc
        with np.errstate(divide="ignore", invalid="ignore"):
            e = jac[:, i, :] * sign / val[:, i : i + 1]
        e[np.abs(val[:, i]) < 1e-12] = np.nan
        elast[m] = e
    settings = {
        "height_m": float(height),
        "amplitude_m": float(amplitude),
        "contact": contact,
        "stiffness_N_per_m": float(stiffness) if contact != "rig" else None,
        "damping_Ns_per_m": float(damping) if contact != "rig" else None,
        "duration_s": float(duration),
        "settle_s": float(settle),
        "sample_rate_hz": float(sample_rate),
        "force_width_N": float(force_width),
        "p": int(p),
        "hold_uplift_N": hold_uplift,
        "solver": dataclasses.asdict(options),
        "elapsed_s": time.perf_counter() - t0,
        "note": "elasticity = d ln metric / d ln parameter (0 for a parameter equal to 0)",
    }
    return SensitivityResult(keys, values, freqs, metrics, deriv, elast, settings)
