"""All cores: batches spread over the host's CPU devices give the one-device answers bit for
bit, and the device count is set up at import without overriding the user."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pantojax as pj
from pantojax import _parallel

several = pytest.mark.skipif(
    len(_parallel.cpu_devices()) < 2, reason="one host device (PANTOJAX_CPU_DEVICES=1)"
)
GRID = dict(height=2.0, duration=0.6, sample_rate=200.0)


@pytest.mark.parametrize("size, n", [(1, 1), (5, 2), (6, 2), (17, 2), (7, 3), (3, 4)])
def test_layout_interleaves_and_puts_every_item_back(size, n):
    order, where = _parallel.layout(size, n)
    assert order.size % n == 0 and order.size >= size
    assert list(order[where]) == list(range(size))  # item i is found where it says
    per = order.size // n
    for d in range(n):  # device d holds d, d + n, ... then repeats of the last item
        mine = list(range(d, size, n))
        assert list(order[d * per : d * per + len(mine)]) == mine


def _item(b, s):
    return {"y": jnp.sin(b["x"]) * s}


@several
def test_map_spread_is_lax_map():
    x = np.linspace(0.0, 1.0, 21).reshape(7, 3)
    got = _parallel.map_spread(_item, {"x": x}, jnp.asarray(2.0))
    want = jax.lax.map(lambda b: _item(b, jnp.asarray(2.0)), {"x": jnp.asarray(x)})
    np.testing.assert_array_equal(np.asarray(got["y"]), np.asarray(want["y"]))
    assert got["y"].shape == (7, 3)


@several
def test_spread_sweep_equals_one_device_bit_for_bit():
    import equinox as eqx

    # a plain float leaf (as eqx.tree_at leaves it) is shared by every run, not mapped over
    model = eqx.tree_at(lambda m: m.rig.Kf, pj.load_config("bs129.yaml").model, 35000.0)
    kw = dict(frequencies=[3.0, 7.0, 11.0], **GRID)
    spread = pj.sweep(model, **kw)
    one = pj.sweep(model, options=pj.SolverOptions(devices=1), **kw)
    for name in ("frame_m", "head_rel_m", "contact_force_N"):
        np.testing.assert_array_equal(np.asarray(spread.channels[name]), one.channels[name])
    np.testing.assert_array_equal(np.asarray(spread.num_steps), np.asarray(one.num_steps))
    assert list(spread.ok()) == [True] * 3


def _tiny_problem(tiny):
    """The tiny fit's problem, its start (u) and its fitted windows' starting nuisance."""
    from fit._run import build_problem, prepare, start_nuisance
    from fit._spec import parse_fit_spec

    cfg = pj.load_config(str(tiny["config"]))
    spec = parse_fit_spec(cfg)
    prep = prepare(spec, pj.load_dataset(spec.dataset))
    prob, start = build_problem(cfg, prep)
    u = np.asarray(prob.from_params(jnp.asarray(start)))
    return prob, u, start_nuisance(prep.W_fit, spec.start_offsets), prep.W_fit


@several
def test_spread_fit_windows_equal_one_device_bit_for_bit(tiny):
    from fit import _loss

    prob, u, V, Wset = _tiny_problem(tiny)
    u = u + 0.05
    W = _loss.window_arrays(Wset)
    spread = _loss.linearize(prob, u, V, W)  # chunks spread over the devices
    uj, Vj = jnp.asarray(u), jnp.asarray(V)
    one = (*_loss._simulate(prob, uj, Vj, W)[:1], *_loss._jacobians(prob, uj, Vj, W),
           _loss._simulate(prob, uj, Vj, W)[1])
    for a, b in zip(spread, one):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_devices_option_is_checked():
    with pytest.raises(ValueError, match="devices must be"):
        pj.SolverOptions(devices=0).build()


def _python(code: str, **env) -> subprocess.CompletedProcess:
    base = {k: v for k, v in os.environ.items() if k not in ("JAX_NUM_CPU_DEVICES",)}
    base.pop("PANTOJAX_CPU_DEVICES", None)
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={**base, **env},
        cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
        check=False,
    )


COUNT = "import pantojax, jax; print(len(jax.devices()))"


def test_device_count_at_import_respects_the_user():
    assert _python(COUNT, PANTOJAX_CPU_DEVICES="3").stdout.strip() == "3"
    assert _python(COUNT, PANTOJAX_CPU_DEVICES="3", JAX_NUM_CPU_DEVICES="2").stdout.strip() == "2"
    started = "import jax; jax.numpy.zeros(1); import pantojax; print(len(jax.devices()))"
    assert _python(started, PANTOJAX_CPU_DEVICES="3").stdout.strip() == "1"


def test_bad_device_count_is_one_error_line():
    p = _python(COUNT, PANTOJAX_CPU_DEVICES="lots")
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == [
        "error: PANTOJAX_CPU_DEVICES: must be a whole number >= 1, got 'lots'"
    ]


@several
def test_spread_score_pass_equals_one_device_bit_for_bit(tiny):
    from fit import _loss
    from fit.diagnose import score

    prob, u, V, Wset = _tiny_problem(tiny)
    setters = [("head.B_hc", (), 10.0), ("head.w", (), 0.001)]
    spread = score.score_jacobians(prob, u, V, Wset, setters)
    theta, offs = jnp.zeros(2), (jnp.asarray(10.0), jnp.asarray(0.001))
    one = score._score_lin(prob, jnp.asarray(u), theta, (("head.B_hc", ()), ("head.w", ())),
                           offs, jnp.asarray(V), _loss.window_arrays(Wset))
    for a, b in zip(spread, one):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.abs(np.asarray(spread[3])).max() > 0  # the candidate columns are not empty
