"""Shared test setup.

Float64 is switched on before any test builds an array: derivative checks by finite
differences and closed-form comparisons need it, and JAX defaults to float32.
"""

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
