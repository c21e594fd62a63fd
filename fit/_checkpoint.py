"""Checkpoints of an interrupted fit: written atomically, read with checks, and bound to a
fingerprint of everything that defines the problem.

The fingerprint holds the fit section as parsed (fitted parameters with their bounds, split,
windows, channels), a hash of the config's fixed model values, the operating height and a
hash of the dataset's files (manifest and every run's CSV). Resuming against anything else
is refused, naming each part that differs; the optimiser settings (max_iterations,
tolerance) may change between runs.
"""

import hashlib
import json
from pathlib import Path

import numpy as np

from pantojax import InputError, atomic_write, config_value_names, model_leaf

from ._optimise import LMState

FORMAT = "pantojax-checkpoint/1"
CHECKPOINT = "checkpoint.json"


def dataset_digest(ds) -> str:
    """SHA-256 over the dataset's manifest and its runs' files, in run order."""
    h = hashlib.sha256()
    files = ([ds.root / "manifest.yaml"] if ds.root is not None else []) + [
        r.file for r in ds.runs if r.file is not None
    ]
    for f in files:
        h.update(Path(f).name.encode() + b"\0" + Path(f).read_bytes() + b"\0")
    return h.hexdigest()


def _model_digest(cfg, fitted) -> str:
    h = hashlib.sha256(f"height={cfg.height_m!r};uplift={cfg.uplift_target_N!r};".encode())
    for sec, keys in config_value_names().items():
        if sec == "operating":
            continue
        for k in keys:
            key = f"{sec}.{k}"
            if key not in fitted:
                h.update(f"{key}={float(model_leaf(cfg.model, key))!r};".encode())
    return h.hexdigest()


def fingerprint(cfg, spec, ds) -> dict:
    """What defines the fit problem, part by part (JSON-safe)."""
    return {
        "fit.parameters": {k: list(spec.bounds[k]) for k in spec.parameters},
        "fit.split": {
            "heldout_hz": list(spec.heldout_hz),
            "fit_min_hz": spec.fit_min_hz,
            "fit_max_hz": spec.fit_max_hz,
        },
        "fit.windows": {
            "length_s": spec.window_s,
            "per_run": spec.windows_per_run,
            "skip_s": spec.skip_s,
            "rate_hz": spec.rate_hz,
        },
        "fit.channels": list(spec.channels),
        "model values (config sections other than fit)": _model_digest(cfg, spec.parameters),
        "operating height (dataset)": float(ds.operating_height_m),
        "dataset content (manifest and CSV files)": dataset_digest(ds),
    }


def write_checkpoint(path: Path, fp: dict, state_doc: dict) -> None:
    atomic_write(path, json.dumps({"format": FORMAT, "fingerprint": fp, "state": state_doc}))


def _short(v) -> str:
    s = json.dumps(v)
    return s if len(s) <= 80 else s[:12] + "..."


def read_checkpoint(path: Path, fp: dict, *, n_params: int, n_windows: int) -> LMState:
    """The state in a checkpoint written for this same problem.

    Raises:
        InputError: missing, unreadable, damaged (truncated) or foreign checkpoints, naming
            what differs.
    """
    where = str(path)
    if not path.is_file():
        raise InputError(f"no {CHECKPOINT} in {path.parent} (nothing to resume)", where="--resume")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise InputError(f"cannot read the checkpoint: {e.strerror}", where=where) from None
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise InputError(
            "the checkpoint is damaged (truncated or not JSON) and cannot be resumed; start"
            " the fit afresh",
            where=where,
        ) from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(
            f"not a {FORMAT} checkpoint (an older or foreign file); start the fit afresh",
            where=where,
        )
    old = doc.get("fingerprint")
    old = old if isinstance(old, dict) else {}
    differs = [k for k in fp if old.get(k) != fp[k]]
    if differs:
        what = "; ".join(
            f"{k} (checkpoint {_short(old.get(k))}, now {_short(fp[k])})" for k in differs
        )
        raise InputError(
            f"the checkpoint belongs to a different fit problem: {what}; resume with the"
            " config and dataset it was written for, or start afresh",
            where=where,
        )
    try:
        state = LMState.from_json(doc["state"])
    except (KeyError, TypeError, ValueError):
        raise InputError("the checkpoint's state is incomplete", where=where) from None
    shapes_ok = state.u.shape == (n_params,) and state.V.ndim == 2 and len(state.V) == n_windows
    finite = bool(np.isfinite(state.u).all() and np.isfinite(state.V).all())
    if not (shapes_ok and finite and state.iteration >= 0 and state.lam > 0):
        raise InputError(
            f"the checkpoint's state does not fit this problem ({n_params} parameters,"
            f" {n_windows} windows) or is not finite",
            where=where,
        )
    return state
