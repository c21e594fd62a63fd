"""Shared test setup.

Float64 is switched on before any test builds an array: derivative checks by finite
differences and closed-form comparisons need it, and JAX defaults to float32.
"""

import pantojax  # noqa: F401, I001  (first: its runtime choices precede numpy's and JAX's start)

import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)


def tree_allclose(x, y, *, rtol: float = 1e-5, atol: float = 1e-8) -> bool:
    """Whether two pytrees have the same structure and all leaves close.

    Arguments:
        x, y: pytrees (Modules, tuples, dicts, arrays, numbers).
        rtol, atol: tolerances, as for `numpy.allclose`.

    Returns:
        True when the tree structures match and every pair of leaves has the same shape and
        close values (NaNs in the same places count as equal).
    """
    x_leaves, x_def = jax.tree_util.tree_flatten(x)
    y_leaves, y_def = jax.tree_util.tree_flatten(y)
    if x_def != y_def:
        return False
    for a, b in zip(x_leaves, y_leaves, strict=True):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape:
            return False
        if not np.allclose(a, b, rtol=rtol, atol=atol, equal_nan=True):
            return False
    return True


@pytest.fixture(name="tree_allclose")
def _tree_allclose_fixture():
    """The `tree_allclose` helper as a fixture, for tests that prefer not to import it."""
    return tree_allclose


def one_error(err: str) -> str:
    """The single `error:` line a command printed on stderr for bad input (no traceback)."""
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, err
    return lines[0]



def selfmade_dataset(path, model, freqs, *, duration: float, seed: int, name: str = "selfmade"):
    """Write a dataset made by the rig model itself (1.5 mm sine rams at `freqs`, height
    2.0 m, 0.01 mm sensor noise) to `path`; returns the folder."""
    import pantojax as pj

    sw = pj.sweep(model, frequencies=freqs, amplitudes=0.0015, height=2.0, duration=duration)
    rng = np.random.default_rng(seed)
    t = np.asarray(sw.ts[0])
    runs = []
    for i, f in enumerate(freqs):
        ch = {
            k: np.asarray(sw.channels[k][i]) + rng.normal(0.0, 1e-5, t.shape)
            for k in ("ram_m", "head_rel_m", "frame_m")
        }
        runs.append(pj.Run(id=f"f{int(f):02d}", file=None, frequency_hz=f, amplitude_m=0.0015,
                           t_s=t, channels=ch))
    return pj.write_dataset(path, name, runs, description="made by the fitted model itself",
                            synthetic=True, operating_height_m=2.0,
                            provenance="pantojax rig model + 0.01 mm noise (tests)")


TINY_FREQS = (4.0, 6.0, 7.0)


@pytest.fixture(scope="session")
def tiny(tmp_path_factory):
    """A few-second fit problem: three 2.5 s runs made by the rig model itself (0.01 mm
    noise), and a config fitting the default parameters from the shipped values on short
    windows (7 Hz held out). Returns a dict: root, dataset, config (paths), doc (the config
    as a mapping, to edit into bad variants)."""
    import yaml

    import pantojax as pj
    from pantojax._config import find_config

    root = tmp_path_factory.mktemp("tiny")
    model = pj.load_config("bs129.yaml").model
    ds = selfmade_dataset(root / "ds", model, TINY_FREQS, duration=2.5, seed=11, name="tiny")
    doc = yaml.safe_load(find_config("bs129.yaml").read_text())
    doc["fit"]["dataset"] = str(ds)
    doc["fit"]["split"] = {"heldout_hz": [7.0], "fit_max_hz": 13.5}
    doc["fit"]["windows"] = {"length_s": 0.3, "per_run": 2, "skip_s": 0.5}
    doc["fit"]["optimiser"] = {"max_iterations": 4, "tolerance": 1e-6}
    doc["fit"]["output"] = str(root / "results")
    cfg = root / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    return {"root": root, "dataset": ds, "config": cfg, "doc": doc}


def tree_files(*roots) -> set:
    """Every file and folder under `roots` (to assert that a refused command wrote none)."""
    from pathlib import Path

    return {p for r in roots if Path(r).exists() for p in Path(r).rglob("*")}


def refused(capsys, main, argv, *causes, roots=(), status=2) -> str:
    """Run `main(argv)` in-process and check it refused: the exit status, one `error:` line
    naming every one of `causes`, no traceback, and nothing new under `roots`. Returns the
    line."""
    before = tree_files(*roots)
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert rc == status, (rc, err)
    line = one_error(err)
    for cause in causes:
        assert cause in line, (cause, line)
    assert tree_files(*roots) == before, "a refused command wrote files"
    return line
