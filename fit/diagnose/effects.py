"""A catalogue of candidate unmodelled effects, for the sim-to-real gap diagnosis.

Each candidate is a physical augmentation of the rig model that is *exactly* off at a known
value of one "amplitude" leaf (its trajectories are then bit-for-bit those of the baseline),
with a first derivative of the outputs at that value that is finite and, in general,
nonzero, so a score (Lagrange-multiplier) test at the fitted baseline can see it without
refitting. Most are small `pantojax.Effect` Modules that add a force, a state or a sensor
transform through the rig's effect hook; four are leaves the model already has (impact
damping, head and frame Coulomb friction, the stop law's transition width).

| name | physics | amplitude leaf (off value); + also refitted |
| --- | --- | --- |
| `link_mode` | upper-link bending mode at the control bar (Sec. 3.5) | m_l, kg (0); + f_l, zeta_l |
| `bar_flex` | control-bar flexing in the load path (Sec. 3.5) | phi_b, 1 (0); + f_b, m_b, zeta_b |
| `head_mode` | head-structure mode on the head mass (Sec. 3.5) | m_s, kg (0); + f_s, zeta_s |
| `stop_element` | a true stop, stiff and sharp (Sec. 3.5) | head.w, m (config); + K_hstf |
| `impact_damping` | extra damping moving into the stops (Fig. 3.5) | head.B_imp, N s/m (0) |
| `head_friction` | head-suspension Coulomb friction off its estimate | head.B_hc, N (config) |
| `frame_friction` | base-pivot Coulomb friction off its estimate (Ch.4) | frame.B_bc, Nm (config) |
| `head_stiction` | head-suspension Coulomb friction that sticks (a Dahl law) | F_st, N (0) |
| `frame_stiction` | base-pivot Coulomb friction that sticks (a Dahl law) | T_st, N m (0) |
| `ram_delay` | the head sees the ram late or early | delay, s (0) |
| `time_base` | the ram record's time base scaled by (1 + eps) | eps (0) |
| `sensor_lag_frame` | first-order lag of the frame DCDT | tau, s (0) |
| `sensor_lag_head` | first-order lag of the head LVDT | tau, s (0) |
| `sensor_lag_both` | one first-order lag on both response channels | tau, s (0) |

The two modes and the flexing bar have no natural frequency at which they are "off", so the
score test is run on a grid of frequencies (`mode_grid`, for the bar `bar_grid`), each grid
point one tested column; the refit starts at the best one and fits the frequency too. Both
modes and the bar *redistribute* mass that the lumped model already counts rigidly (the
link's and the bar's mass is in the frame, the flexible members' in m_red), as a modal model
of a flexible member does: a mode far above the excitation then moves rigidly and changes
nothing, one far below decouples and leaves its mass behind. Their damping ratio is fixed
(`MODE_ZETA`).

Signed parameters (the ram delay) are stored as a positive leaf plus a fixed offset, because
the fit works in bounded log space.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from pantojax import delta3, inertia_terms, model_leaf, theta1_from_height

from .effect_models import DELAY_OFFSET_S as DELAY_OFFSET_S
from .effect_models import MODE_ZETA as MODE_ZETA
from .effect_models import BarFlex as BarFlex
from .effect_models import FrameStiction as FrameStiction
from .effect_models import HeadMode as HeadMode
from .effect_models import HeadStiction as HeadStiction
from .effect_models import LinkMode as LinkMode
from .effect_models import RamDelay as RamDelay
from .effect_models import SensorLag as SensorLag
from .effect_models import TimeBase as TimeBase
from .starts import stop_starts

NAMES = (
    "link_mode",
    "bar_flex",
    "head_mode",
    "stop_element",
    "impact_damping",
    "head_friction",
    "frame_friction",
    "head_stiction",
    "frame_stiction",
    "ram_delay",
    "time_base",
    "sensor_lag_frame",
    "sensor_lag_head",
    "sensor_lag_both",
)  # the catalogue's candidates, in its order


# two laws of one physical effect: never refitted together as a pair
SAME_EFFECT = (
    frozenset({"head_friction", "head_stiction"}),
    frozenset({"frame_friction", "frame_stiction"}),
)


def same_effect(a: str, b: str) -> bool:
    """Whether candidates `a` and `b` are two laws of one effect (`SAME_EFFECT`)."""
    return frozenset({a, b}) in SAME_EFFECT


@dataclasses.dataclass(frozen=True)
class Leaf:
    """One parameter of a candidate: a leaf of the (model, effects) base.

    Attributes:
        key: a config key ('head.B_imp') or 'effects[{i}].field' with {i} the effect's slot.
        name: short name for reports.
        unit: physical unit.
        off: leaf value at which the effect is exactly off.
        lo, hi: refit bounds on the leaf (> 0; the fit works in bounded log space).
        one_sided: only leaf > off is physical (a mass, a damper, a lag).
        offset: physical value = leaf - offset (signed parameters).
        hi_is_physical: the upper bound is a physical end (the whole load path), not a
            fit that ran away: ending there leaves a refit valid.
    """

    key: str
    name: str
    unit: str
    off: float
    lo: float
    hi: float
    one_sided: bool
    offset: float = 0.0
    hi_is_physical: bool = False

    def physical(self, leaf: float) -> float:
        return float(leaf) - self.offset

    def at(self, slot: int) -> str:
        return self.key.format(i=slot)


# The step budget of a solve with a stiff candidate in (`Candidate.own_solve`), as a multiple
# of the windows' (`fit._run.window_solver_options`: 20 000 steps per simulated second, about
# 12 times what the rig needs at 20 Hz). A Dahl bristle's rate grows with the sliding
# speed over its pre-sliding displacement: at 3 mm and 18 Hz (rigsim, 1.6 m) a 0.5 s window
# took 12 409 steps with the head's law at 0 N, past the 10 000 of the windows' budget.
STIFF_STEPS = 10


def stiff_options(options, cands):
    """`options` for a solve with candidates `cands` in: `STIFF_STEPS` times its step budget
    when one of them is stiff (`own_solve`), else as they are."""
    if not any(c.own_solve for c in cands):
        return options
    return dataclasses.replace(options, max_steps=STIFF_STEPS * options.max_steps)


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One candidate effect (a family of columns when it has a frequency grid).

    Attributes:
        name: identifier used in the JSON document.
        title: one line for reports.
        physics: what it is, in a sentence.
        amplitude: the leaf the score test perturbs (exactly off at `amplitude.off`).
        extra: leaves refitted with it (a mode's frequency first, started at the best grid
            value; any other started at its `off` value).
        grid: for modes: the frequencies (Hz) at which the score test is run.
        make: builds the effect (None for model leaves): make(amplitude_leaf, grid_values).
        state_nuisance: initial values of the effect's first extra states that a refit
            treats as per-window nuisance parameters, like the rates (a mode's deflection and
            its rate, which no sensor sees).
        starts: alternative starting leaf tuples (amplitude, extras...) for a refit besides
            the one-step estimate; the refit starts from the one whose training residual is
            lowest (`fit.diagnose.starts`): for effects far from linear in their leaves.
        own_solve: its state is stiffer than the rig's (it sets the solver's steps even at
            the off value), so the score pass solves it on its own rather than with the
            other candidates without a grid, and every solve with it in gets
            `STIFF_STEPS` times the windows' step budget (`stiff_options`).
    """

    name: str
    title: str
    physics: str
    amplitude: Leaf
    extra: tuple = ()
    grid: tuple = ()
    make: object = None
    state_nuisance: int = 0
    starts: tuple = ()
    own_solve: bool = False

    @property
    def is_model_leaf(self) -> bool:
        return self.make is None

    @property
    def n_columns(self) -> int:
        return max(len(self.grid), 1)

    def bank(self):
        """The effect at its off value, with the whole grid (for the score test)."""
        if self.make is None:
            return None
        if not self.grid:
            return self.make(self.amplitude.off, None)
        return self.make(np.full(self.n_columns, self.amplitude.off), np.asarray(self.grid))

    def single(self, amplitude: float, grid_value: float | None = None):
        """The effect with one amplitude (and one grid value), for a refit."""
        if self.make is None:
            return None
        return self.make(amplitude, grid_value)


def mode_grid(f_min_hz: float, f_max_hz: float, rate_hz: float, ratio: float = 1.2):
    """Candidate mode frequencies: geometric, from 0.7 x the lowest excitation (>= 2 Hz) to
    1.6 x the highest (its harmonics), below a fifth of the residual sample rate."""
    lo = max(2.0, 0.7 * f_min_hz)
    hi = min(1.6 * f_max_hz, rate_hz / 5.0)
    if hi <= lo:
        return (round(lo, 3),)
    n = int(math.floor(math.log(hi / lo) / math.log(ratio))) + 1
    return tuple(round(lo * ratio**k, 3) for k in range(n))


def bar_grid(grid, rate_hz: float | None, ratio: float = 1.2):
    """Frequencies for the flexing bar: the mode grid continued up to a fifth of the sample
    rate (a bar in the load path is stiff: its frequency may lie well above the excitation,
    where its quasi-static deflection under the suspension's force still shows)."""
    grid = tuple(float(g) for g in grid)
    if rate_hz is None:
        return grid
    out = list(grid)
    while out[-1] * ratio <= rate_hz / 5.0:
        out.append(round(out[-1] * ratio, 3))
    return tuple(out)


def catalogue(
    model,
    *,
    height: float,
    grid: tuple,
    fitted_keys=(),
    rate_hz: float | None = None,
) -> list[Candidate]:
    """The candidates for a baseline `model` at operating `height` (m).

    Arguments:
        model: the baseline `Pantograph` (its configured values are the off values of the
            model-leaf candidates).
        height: static control-bar height, m (bounds the link mode's mass).
        grid: mode frequencies for the score test, Hz (see `mode_grid`).
        fitted_keys: config keys the baseline already fits; candidates on them are dropped.
        rate_hz: the residual's sample rate (extends the flexing bar's grid; see `bar_grid`).

    Returns:
        The list of `Candidate`s, in a fixed order.
    """
    th1 = theta1_from_height(model.frame, jnp.asarray(height, dtype=jnp.float64))
    inertia, _ = inertia_terms(model.frame, th1)
    M_F = float(inertia / delta3(model.frame, th1) ** 2)
    m_red = float(model.rig.m_red)
    m_bar = min(float(model.frame.mc), 0.4 * M_F)  # the control bar's own mass, to start
    grid = tuple(float(g) for g in grid)
    f_lo, f_hi = min(grid) / 1.5, max(grid) * 1.5
    bgrid = bar_grid(grid, rate_hz)
    return [
        *_structural(grid, bgrid, f_lo, f_hi, M_F=M_F, m_red=m_red, m_bar=m_bar, height=height),
        *_model_leaves(model, fitted_keys),
        *_timing_and_sensors(),
    ]


ZETA_BOUNDS = (0.005, 0.4)  # the refit's bounds on a mode's damping ratio


def _zeta_leaf(name: str) -> Leaf:
    """A mode's damping ratio, refitted with its mass and frequency from `MODE_ZETA`: a
    structure's modal damping is never known beforehand (0.01-0.1), and a mode refitted at
    the wrong ratio leaves a residual at its resonance that a second, spurious effect takes."""
    return Leaf("effects[{i}].zeta", name, "1", MODE_ZETA, *ZETA_BOUNDS, False)


def _structural(grid, bgrid, f_lo, f_hi, *, M_F, m_red, m_bar, height) -> list[Candidate]:
    """The flexible members: the link mode, the flexing control bar, the head mode (masses
    bounded by the frame's reduced mass `M_F` and the head's `m_red`, kg)."""
    return [
        Candidate(
            "link_mode",
            "link structural mode at the control bar",
            "a bending mode of the frame links (modal mass on a tuned spring at the control"
            " bar, mass taken from the rigid frame)",
            Leaf("effects[{i}].m_kg", "m_l", "kg", 0.0, 1e-3, 0.5 * M_F, True),
            (Leaf("effects[{i}].f_hz", "f_l", "Hz", 0.0, f_lo, f_hi, False),
             _zeta_leaf("zeta_l")),
            grid,
            lambda m, f: LinkMode(m, f),
            2,
        ),
        Candidate(
            "bar_flex",
            "control-bar flexibility in the load path",
            "the control bar flexing on the frame (bar mass on a link spring; the suspension's"
            " force passes through it; the sensors read the flexing bar)",
            Leaf("effects[{i}].phi", "phi_b", "1", 0.0, 1e-3, 1.0, True, hi_is_physical=True),
            (
                Leaf("effects[{i}].f_hz", "f_b", "Hz", 0.0, f_lo, 1.5 * max(bgrid), False),
                Leaf("effects[{i}].m_kg", "m_b", "kg", m_bar, 0.02 * M_F, 0.5 * M_F, False),
                _zeta_leaf("zeta_b"),
            ),
            bgrid,
            lambda p, f: BarFlex(p, f, m_bar, height=float(height)),
            2,
        ),
        Candidate(
            "head_mode",
            "head-structure flexibility (mode on the head mass)",
            "a bending mode of the head structure (modal mass on a tuned spring, carried by"
            " the reduced head mass)",
            Leaf("effects[{i}].m_kg", "m_s", "kg", 0.0, 1e-4, 0.6 * m_red, True),
            (Leaf("effects[{i}].f_hz", "f_s", "Hz", 0.0, f_lo, f_hi, False),
             _zeta_leaf("zeta_s")),
            grid,
            lambda m, f: HeadMode(m, f),
            2,
        ),
    ]


def _model_leaves(model, fitted_keys) -> list[Candidate]:
    """The candidates that are leaves the model already has (off at their configured value),
    less those the baseline fits."""

    def leaf(key, name, unit, lo_factor, hi_factor, floor, ceiling):
        v = float(model_leaf(model, key))
        if v > 0:
            return Leaf(key, name, unit, v, max(v * lo_factor, floor), v * hi_factor, False)
        return Leaf(key, name, unit, 0.0, floor, ceiling, True)

    stiff = (
        ()
        if "head.K_hstf" in fitted_keys
        else (leaf("head.K_hstf", "K_hstf", "N/m", 0.2, 100.0, 1e3, 1e8),)
    )
    model_cands = [
        (
            "stop_element",
            "true stop element (stiffer and sharper stops)",
            "the suspension's stops: their Region II transition width w (w -> 0 is a true"
            " stop instead of the stiffening spring of Eq. (3.1)) and their stiffness K_hstf,"
            " freed together",
            leaf("head.w", "w", "m", 0.01, 5.0, 1e-6, 5e-3),
            stiff,
        ),
        (
            "impact_damping",
            "impact-region damping",
            "extra viscous damping while the head moves into the stops (Fig. 3.5)",
            leaf("head.B_imp", "B_imp", "Ns/m", 0.01, 100.0, 0.1, 2e4),
            (),
        ),
        (
            "head_friction",
            "head-suspension Coulomb friction",
            "Coulomb friction in the head suspension away from its configured value",
            leaf("head.B_hc", "B_hc", "N", 0.01, 20.0, 0.01, 200.0),
            (),
        ),
        (
            "frame_friction",
            "frame Coulomb friction",
            "Coulomb friction at the base pivot away from its configured value",
            leaf("frame.B_bc", "B_bc", "Nm", 0.01, 50.0, 0.01, 50.0),
            (),
        ),
    ]
    out = []
    for name, title, physics, lf, extra in model_cands:
        if lf.key in fitted_keys:
            continue
        starts = stop_starts(lf, extra) if name == "stop_element" else ()
        out.append(Candidate(name, title, physics, lf, extra, starts=starts))
    return out


def _stiction(name, where, holds, leaf, law) -> Candidate:
    """A friction that sticks (`law`: a Dahl law at one place), solved on its own in the
    score pass (its bristle is stiffer than the rig)."""
    return Candidate(
        name,
        f"{where} friction that sticks",
        f"Coulomb friction {holds} reverses (a Dahl bristle law; the model's smoothed sign"
        " never sticks)",
        leaf,
        make=lambda x, _=None: law(x),
        own_solve=True,
    )


def _timing_and_sensors() -> list[Candidate]:
    """Friction that sticks, the ram's timing and the response sensors' lags."""
    return [
        _stiction("head_stiction", "head-suspension",
                  "in the head suspension that holds it while the relative motion",
                  Leaf("effects[{i}].force_n", "F_st", "N", 0.0, 0.01, 200.0, True),
                  HeadStiction),
        _stiction("frame_stiction", "base-pivot",
                  "at the base pivot that holds the frame while its motion",
                  Leaf("effects[{i}].torque_nm", "T_st", "Nm", 0.0, 0.01, 50.0, True),
                  FrameStiction),
        Candidate(
            "ram_delay",
            "ram timing (actuator lag or recorder skew)",
            "the head sees the recorded ram late (or early) by a fixed delay",
            Leaf(
                "effects[{i}].shifted_s",
                "delay",
                "s",
                DELAY_OFFSET_S,
                DELAY_OFFSET_S - 0.015,
                DELAY_OFFSET_S + 0.015,
                False,
                DELAY_OFFSET_S,
            ),
            make=lambda x, _=None: RamDelay(x),
        ),
        Candidate(
            "time_base",
            "time-base error of the ram record",
            "the ram channel's time axis is scaled by (1 + eps) against the responses",
            Leaf("effects[{i}].kappa", "eps", "1", 1.0, 0.995, 1.005, False, 1.0),
            make=lambda x, _=None: TimeBase(x),
        ),
        Candidate(
            "sensor_lag_frame",
            "frame sensor (DCDT) lag",
            "a first-order lag of the frame displacement sensor",
            Leaf("effects[{i}].tau_s", "tau_frame", "s", 0.0, 1e-5, 0.03, True),
            make=lambda x, _=None: SensorLag(x, "frame_m"),
        ),
        Candidate(
            "sensor_lag_head",
            "head sensor (LVDT) lag",
            "a first-order lag of the relative head displacement sensor",
            Leaf("effects[{i}].tau_s", "tau_head", "s", 0.0, 1e-5, 0.03, True),
            make=lambda x, _=None: SensorLag(x, "head_rel_m"),
        ),
        Candidate(
            "sensor_lag_both",
            "response recorder lag (both sensors alike)",
            "one first-order lag on both response channels (their recorder's filter; the ram"
            " recorded without it)",
            Leaf("effects[{i}].tau_s", "tau_both", "s", 0.0, 1e-5, 0.03, True),
            make=lambda x, _=None: SensorLag(x, ("frame_m", "head_rel_m")),
        ),
    ]


def by_name(cands, name: str) -> Candidate:
    for c in cands:
        if c.name == name:
            return c
    raise KeyError(name)
