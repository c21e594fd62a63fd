"""Config keys <-> model leaves: the one table that says which leaf of the `Pantograph` a
config key such as `head.K_h` is (field `Kh` of `Head`), with its canonical unit and the
check its value must pass. The config parser, the studies, the fit and the scripts all map
keys to leaves through the functions here.
"""

import equinox as eqx
import jax.numpy as jnp

from ._params import Frame, Head, Pantograph, Rig, Smoothing

# section -> key -> (field of the section's Module, canonical unit, check)
POS, NONNEG, ANGLE, ANY = "positive", "non-negative", "angle", "any"
SCHEMA: dict[str, dict[str, tuple[str, str, str]]] = {
    "frame": {
        "l1": ("l1", "m", POS),
        "l2": ("l2", "m", POS),
        "r1": ("r1", "m", NONNEG),
        "r2": ("r2", "m", NONNEG),
        "rb": ("rb", "m", POS),
        "offst": ("offst", "m", NONNEG),
        "theta0": ("theta0", "rad", ANGLE),
        "m1": ("m1", "kg", POS),
        "m2": ("m2", "kg", POS),
        "mc": ("mc", "kg", NONNEG),
        "mk": ("mk", "kg", NONNEG),
        "I1": ("I1", "kgm^2", NONNEG),
        "I2": ("I2", "kgm^2", NONNEG),
        "K_b": ("Kb", "N/m", POS),
        "B_b": ("Bb", "Nms/rad", NONNEG),
        "B_bc": ("Bbc", "Nm", NONNEG),
        "PRETEN": ("preten", "N", ANY),
    },
    "head": {
        "m_h": ("mh", "kg", POS),
        "K_h": ("Kh", "N/m", POS),
        "B_h": ("Bh", "Ns/m", NONNEG),
        "B_hc": ("Bhc", "N", NONNEG),
        "BRKWY": ("brkwy", "N", POS),
        "K_hstf": ("Khstf", "N/m", POS),
        "w": ("w", "m", POS),
        "B_imp": ("B_imp", "Ns/m", NONNEG),
    },
    "rig": {
        "K_f": ("Kf", "N/m", POS),
        "c_f": ("cf", "Ns/m", NONNEG),
        "m_red": ("m_red", "kg", POS),
    },
    "smoothing": {
        "head_velocity": ("head_velocity", "m/s", POS),
        "frame_rate": ("frame_rate", "rad/s", POS),
        "contact": ("contact", "m", POS),
    },
    "environment": {"g": ("g", "m/s^2", POS)},
    "operating": {"height": ("height", "m", POS), "calibrate_uplift": ("", "N", POS)},
}
MODULES = {"frame": Frame, "head": Head, "rig": Rig, "smoothing": Smoothing}


def config_value_names() -> dict[str, dict[str, str]]:
    """Section -> key -> unit, for docs and for tools that map keys to model leaves."""
    return {sec: {k: v[1] for k, v in keys.items()} for sec, keys in SCHEMA.items()}


def model_leaf(model: Pantograph, dotted: str):
    """The model's array for a config key such as 'head.K_h' (or 'environment.g')."""
    sec, key = dotted.split(".")
    if sec == "environment":
        return model.g
    return getattr(getattr(model, sec), SCHEMA[sec][key][0])


def leaf_getter(dotted: str):
    """A function model -> leaf for `eqx.tree_at`, for a config key such as 'rig.K_f'."""
    sec, key = dotted.split(".")
    if sec not in MODULES or key not in SCHEMA[sec]:
        raise KeyError(dotted)
    field = SCHEMA[sec][key][0]
    return lambda m: getattr(getattr(m, sec), field)


def key_check(dotted: str) -> str:
    """The check a config key's value must pass: "positive", "non-negative", "angle" or
    "any" (also for a key that is not a config key)."""
    sec, _, key = dotted.partition(".")
    return SCHEMA.get(sec, {}).get(key, (None, None, ANY))[2]


def set_leaf(model: Pantograph, dotted: str, value) -> Pantograph:
    """`model` with the leaf of config key `dotted` (e.g. 'head.B_hc', 'environment.g') set
    to `value` as a float64 array."""
    if dotted == "environment.g":
        return eqx.tree_at(lambda m: m.g, model, jnp.asarray(value, dtype=jnp.float64))
    return eqx.tree_at(leaf_getter(dotted), model, jnp.asarray(value, dtype=jnp.float64))
