"""Several starting points for a refit, the best by its training residual before any step.

A candidate whose effect is far from linear in its parameters (a true stop: much stiffer
than the stiffening spring and much narrower than its transition) is not reached by a
Levenberg-Marquardt started from the one-step estimate at the configured stiffness: the
first-order column sees only the width, and the stiffness's effect only shows once the
width is small. Such a candidate lists alternative starts (`Candidate.starts`); each is
simulated once on the training windows (a forward pass, no Jacobian) and the refit starts
from the one with the lowest residual power. Each start is tried twice: with the baseline
parameters at the baseline fit's values, and at the config's. A baseline that cannot
represent the effect absorbs it (with a stop ten times stiffer than its own, the
benchmark's baseline ran K_h to its bound), and the effect's refit is then best started
from the config.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax.numpy as jnp
import numpy as np

from .._loss import residuals, window_arrays

if TYPE_CHECKING:
    from .effects import Leaf


def start_cost(prob, start, W, nuisance) -> float:
    """Residual power on the windows `W` at parameters `start`, each window from the better
    of the starting nuisance sets in `nuisance` (inf where it cannot be simulated)."""
    Wa = window_arrays(W)
    u = prob.from_params(jnp.asarray(start))
    best = None
    for V in nuisance:
        r, ok = residuals(prob, u, jnp.asarray(V), Wa)
        c = np.where(np.asarray(ok), np.sum(np.asarray(r) ** 2, axis=1), np.inf)
        best = c if best is None else np.minimum(best, c)
    return float(np.sum(best))


def pick_start(prob, starts, W, nuisance, log=None):
    """The start vector (of `starts`, the first being the default) with the lowest
    `start_cost`; the default when only one is given."""
    if len(starts) == 1:
        return np.asarray(starts[0])
    costs = [start_cost(prob, s, W, nuisance) for s in starts]
    i = int(np.argmin(costs))
    if log is not None and i:
        log(f"  start {i} of {len(starts)} (residual {costs[i]:.4g} against {costs[0]:.4g})")
    return np.asarray(starts[i])


def variants(start, slots, alternatives) -> list:
    """The default start and, for each alternative leaf tuple, the start with the leaves at
    `slots` replaced by it."""
    out = [np.asarray(start, dtype=float)]
    for alt in alternatives:
        s = np.array(start, dtype=float)
        s[list(slots)] = alt
        out.append(s)
    return out


def with_config_baseline(start, config, slots, alternatives) -> list:
    """`variants` of `start` (its first len(config) entries the baseline fit's values), then,
    where the config's values `config` differ from those, the same with them instead."""
    out = variants(start, slots, alternatives)
    prior = np.array(start, dtype=float)
    prior[: len(config)] = config
    if not np.allclose(prior, out[0], rtol=1e-9, atol=0.0):
        out += variants(prior, slots, alternatives)
    return out


# a true stop: 1-30 x stiffer than the stiffening spring, its transition 1-30 x narrower
STOP_WIDTH_FACTORS = (1.0, 0.1, 0.03)
STOP_STIFFNESS_FACTORS = (1.0, 10.0, 30.0)


def stop_starts(w: Leaf, extra: tuple) -> tuple:
    """Starting (w, K_hstf) pairs for the stop's refit: a real stop is an order of magnitude
    stiffer and narrower than the configured law, where the one-step estimate of w at the
    configured stiffness does not lead (the stiffness only shows once w is small)."""
    if not extra or w.off <= 0:
        return ()
    k = extra[0]
    out = []
    for fw in STOP_WIDTH_FACTORS:
        for fk in STOP_STIFFNESS_FACTORS:
            if fw == 1.0 and fk == 1.0:
                continue
            out.append((min(max(w.off * fw, w.lo), w.hi), min(max(k.off * fk, k.lo), k.hi)))
    return tuple(out)
