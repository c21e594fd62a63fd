"""The linear 2-mass model (Table 2.1) driven by the same load as the nonlinear runs."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array
from .._linear import linearise
from .._loads import Load, make_load, rest_penetration
from .._params import Pantograph
from .._simulate import SolverOptions
from .._static import static_suspension_force, uplift
from ._points import WIRE_DAMPING, WIRE_STIFFNESS, _solve


class LinearField(eqx.Module):
    """The 2-mass model (2.5)-(2.6) as a vector field, coupled to any `Load`: state
    (y_F, y_F', y_H, y_H'), displacements from rest; the load's F_c acts on the head."""

    lin: eqx.Module
    load: Load
    model: Pantograph
    F_c0: Array

    def contact(self, t, y):
        return self.load.contact_force(t, y[2], y[3], self.F_c0, self.model)

    def __call__(self, t, y, args):
        L = self.lin
        yF, vF, yH, vH = y[0], y[1], y[2], y[3]
        head = L.K_H * (yH - yF) + L.B_H * (vH - vF)
        aF = (-L.K_F * yF - L.B_F * vF + head) / L.M_F
        aH = (-head - (self.contact(t, y) - self.F_c0)) / L.M_H
        return jnp.stack([vF, aF, vH, aH])


@eqx.debug.assert_max_traces(max_traces=None)  # counted: `trace_counts`
def _linear_point(model, contact, f, a, height, stiffness, damping, ts, options, head):
    load = make_load(contact, f, a, stiffness, damping)
    mh = load.head_mass(model)
    lin = linearise(model, height, head=head, head_mass=mh)
    F_c0 = uplift(model, height, head_mass=mh)
    field = LinearField(lin, load, model, F_c0)
    ys, finished, _ = _solve(field, jnp.zeros(4), ts, options)
    Fc = jax.vmap(field.contact)(ts, ys)
    w = jax.vmap(lambda t: load.input(t)[0])(ts)
    Fh = jax.vmap(
        lambda y: (
            static_suspension_force(model, height)
            - lin.K_H * (y[2] - y[0])
            - lin.B_H * (y[3] - y[1])
        )
    )(ys)
    ch = {
        "ram_m": w,
        "head_m": ys[:, 2],
        "frame_m": ys[:, 0],
        "head_rel_m": ys[:, 2] - ys[:, 0],
        "contact_force_N": Fc,
        "suspension_force_N": Fh,
    }
    if contact == "wire":
        ch["separation_m"] = (
            w - ys[:, 2] - rest_penetration(F_c0, stiffness, model.smoothing.contact)
        )
    return ch, finished


_linear_jit = eqx.filter_jit(
    eqx.filter_vmap(_linear_point, in_axes=(None, None, 0, 0, None, None, None, None, None, None))
)


def linear_runs(
    model: Pantograph,
    *,
    height: float,
    frequencies,
    amplitudes,
    duration: float,
    sample_rate: float = 500.0,
    contact: str = "spring",
    stiffness: float = WIRE_STIFFNESS,
    damping: float = WIRE_DAMPING,
    head: str = "nominal",
    options: SolverOptions = SolverOptions(),
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The linearised 2-mass model (`linearise`, Table 2.1) at `height`, driven by the same
    load as the nonlinear runs, for each (frequency, amplitude) pair (broadcast); integrated
    with diffrax. With `contact="spring"` the whole system is linear (checked in the tests
    against `frequency_response`).

    Returns:
        (ts, channels): channel -> (runs, len(ts)), the names of `TRACE_CHANNELS`.
    """
    f, a = np.broadcast_arrays(
        np.atleast_1d(np.asarray(frequencies, dtype=float)),
        np.atleast_1d(np.asarray(amplitudes, dtype=float)),
    )
    ts = jnp.asarray(np.arange(int(round(duration * sample_rate)) + 1) / sample_rate)
    ch, res = _linear_jit(
        model,
        contact,
        jnp.asarray(f),
        jnp.asarray(a),
        jnp.asarray(float(height)),
        jnp.asarray(float(stiffness)),
        jnp.asarray(float(damping)),
        ts,
        options,
        head,
    )
    if not np.all(np.asarray(res)):
        raise RuntimeError("a linear-model solve did not finish")
    return np.asarray(ts), {k: np.asarray(v) for k, v in ch.items()}


def nrms(test, reference, mask=None) -> float:
    """Normalised RMS difference: RMS(test - reference) / RMS(reference - mean), on mask."""
    test, reference = np.asarray(test), np.asarray(reference)
    if mask is not None:
        test, reference = test[..., mask], reference[..., mask]
    den = np.sqrt(np.mean((reference - reference.mean(-1, keepdims=True)) ** 2, -1))
    return np.sqrt(np.mean((test - reference) ** 2, -1)) / den
