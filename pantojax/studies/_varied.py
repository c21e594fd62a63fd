"""The keys a study may vary: config keys ('head.B_hc', 'environment.g') and the load's own
('wire.stiffness', 'wire.damping', 'operating.height'), checked with a "did you mean" hint."""

from collections.abc import Sequence

from .._errors import InputError, did_you_mean
from .._keys import config_value_names, model_leaf, set_leaf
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
            hint = did_you_mean(k, allowed)
            raise InputError(
                f"{k!r} is not a parameter{hint} (expected section.key, one of: "
                f"{', '.join(allowed)})",
                where=where,
            )


def set_value(model: Pantograph, key: str, value) -> Pantograph:
    """`model` with the leaf of config key `key` (e.g. 'head.B_hc', 'environment.g') set."""
    return set_leaf(model, key, value)


def get_value(model: Pantograph, key: str):
    """The leaf of config key `key` in `model`."""
    return model_leaf(model, key)
