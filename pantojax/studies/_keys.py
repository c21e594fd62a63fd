"""The keys a study may vary: config keys ('head.B_hc', 'environment.g') and the load's own
('wire.stiffness', 'wire.damping', 'operating.height'), checked with a "did you mean" hint."""

from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp

from .._config import config_value_names, leaf_getter
from .._errors import InputError
from .._params import Pantograph

LOAD_KEYS = {"wire.stiffness": "N/m", "wire.damping": "Ns/m", "operating.height": "m"}


def study_keys() -> dict[str, str]:
    """Every key a study may vary -> its unit: config keys ('head.B_hc', 'environment.g')
    and the load's own ('wire.stiffness', 'wire.damping', 'operating.height')."""
    out = {}
    for sec, keys in config_value_names().items():
        if sec == "operating":
            continue
        for k, unit in keys.items():
            out[f"{sec}.{k}"] = unit
    out.update(LOAD_KEYS)
    return out


def check_keys(keys: Sequence[str], where: str = "params") -> None:
    allowed = study_keys()
    for k in keys:
        if k not in allowed:
            import difflib

            close = difflib.get_close_matches(k, list(allowed), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise InputError(
                f"{k!r} is not a parameter{hint} (expected section.key, one of: "
                f"{', '.join(allowed)})",
                where=where,
            )


def set_value(model: Pantograph, key: str, value) -> Pantograph:
    """`model` with the leaf of config key `key` (e.g. 'head.B_hc', 'environment.g') set."""
    if key == "environment.g":
        return eqx.tree_at(lambda m: m.g, model, jnp.asarray(value, dtype=jnp.float64))
    return eqx.tree_at(leaf_getter(key), model, jnp.asarray(value, dtype=jnp.float64))


def get_value(model: Pantograph, key: str):
    """The leaf of config key `key` in `model`."""
    if key == "environment.g":
        return model.g
    return leaf_getter(key)(model)
