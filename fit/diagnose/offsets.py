"""The sensors' offsets common to every run (`fit._offsets`) at the diagnosis's baseline:
tested there, or read from the `fitted.json` the baseline comes from, and given as `where`
entries of the records' artefacts (docs/diagnose.md, "Measurement artefacts")."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from .. import _offsets
from .._run import start_nuisance
from .baseline import fitted_offsets


def at_baseline(base, prep, spec, *, fitted, drifting: bool, log):
    """(where entries, baseline): the offsets a `fitted` file's fit took out, or, for a
    baseline fitted here on records that do not drift, those the test at it keeps (the
    baseline then continued with them). `prep` holds the baseline's windows as fitted and
    the held-out ones; no entries when none are taken out."""
    if fitted is not None:
        entries = entries_of(fitted_offsets(fitted, spec), {}, None)
        if entries:
            log(f"sensor offsets of {fitted}: " + ", ".join(
                f"{e['channel']} {e['offset_m'] * 1e3:+.3f} mm" for e in entries)
                + ", taken out of the records as that fit did")
        return entries, base
    if drifting or base.result is None or spec.artefacts == "none":
        return [], base
    so, res, _, _ = _offsets.resolve(base.prob, base.result, prep, spec, start_nuisance, log)
    log(so.line())
    if not so.kept:
        return [], base
    p = np.asarray(base.prob.to_params(jnp.asarray(res.state.u)))
    base = dataclasses.replace(
        base, u=res.state.u, values={k: float(v) for k, v in zip(spec.parameters, p)},
        iterations=res.n_iterations, seconds=res.seconds, result=None)
    return entries_of(so.offsets_m, so.stderr_m, so.p_value), base


def entries_of(offsets: dict, stderr: dict, p_value) -> list:
    """`where` entries of the sensors' offsets (channel -> m) taken out of the records."""
    return [{
        "kind": "artefact",
        "what": "sensor offset",
        "frequency_hz": None,
        "channel": c,
        "run": "all",
        "amplitude_m": abs(v),
        "offset_m": v,
        "stderr_m": stderr.get(c),
        "p_value": p_value,
        "seen_in": "residual",
    } for c, v in offsets.items()]
