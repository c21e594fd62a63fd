"""`python -m pantojax static` and `linear`, through the entry point as a user runs them."""

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import one_error

from pantojax.__main__ import main

SHIPPED = Path(__file__).resolve().parent.parent / "configs" / "bs129.yaml"


def _run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err



def test_static_json(capsys):
    rc, out, err = _run(capsys, "static", "--config", "bs129.yaml", "--json")
    assert rc == 0 and err == ""
    doc = json.loads(out)  # nothing but the one document on stdout
    assert isinstance(doc, list) and all(set(r) == {"height_m", "uplift_N"} for r in doc)
    heights = [r["height_m"] for r in doc]
    # The documented default grid: 0.3 to 3.4 m in 0.1 m steps.
    np.testing.assert_allclose(heights, np.arange(0.3, 3.4001, 0.1), atol=1e-9)
    by_h = {round(r["height_m"], 3): r["uplift_N"] for r in doc}
    assert by_h[2.0] == pytest.approx(90.0, abs=1e-9)  # the config calibrates PRETEN
    assert max(by_h[h] for h in (0.9, 1.0, 1.1)) - min(by_h[h] for h in (0.9, 1.0, 1.1)) < 0.5


def test_static_heights_and_range(capsys):
    rc, out, _ = _run(capsys, "static", "--heights", "1", "2", "--json")
    assert rc == 0 and [r["height_m"] for r in json.loads(out)] == [1.0, 2.0]
    rc, out, _ = _run(capsys, "static", "--range", "0.5", "3.0", "300", "--json")
    doc = json.loads(out)
    assert rc == 0 and len(doc) == 300
    assert doc[0]["height_m"] == 0.5 and doc[-1]["height_m"] == 3.0
    assert all(np.isfinite(r["uplift_N"]) for r in doc)


def test_static_table_names_preten(capsys):
    rc, out, _ = _run(capsys, "static", "--heights", "2.0")
    assert rc == 0
    assert "PRETEN = 11701.35 N" in out and "written 11650 N" in out
    assert "90.000" in out


def test_linear_json_holds_table_2_1(capsys):
    rc, out, err = _run(
        capsys, "linear", "--config", "bs129.yaml", "--heights", "1", "2", "3", "--json"
    )
    assert rc == 0 and err == ""
    doc = json.loads(out)
    keys = {"height_m", "M_F_kg", "K_F_N_m", "B_F_N_s_m", "M_H_kg", "K_H_N_m", "B_H_N_s_m"}
    assert [set(r) for r in doc] == [keys] * 3
    table = {1.0: (21.0, -1.0, 0.9), 2.0: (22.5, 17.0, 1.1), 3.0: (29.7, 0.0, 2.3)}
    for r in doc:
        M_F, K_F, B_F = table[r["height_m"]]
        assert r["M_F_kg"] == pytest.approx(M_F, rel=0.02)
        assert r["K_F_N_m"] == pytest.approx(K_F, abs=1.5)
        # B_F rounds to the printed value (see test_linear.py for why not 2 % at 2 m).
        assert round(r["B_F_N_s_m"], 1) == B_F
        assert (r["M_H_kg"], r["K_H_N_m"], r["B_H_N_s_m"]) == (13.1, 9580.0, 300.0)
    assert doc[1]["M_F_kg"] == pytest.approx(22.77, rel=0.005)


def test_linear_tangent_head(capsys):
    rc, out, _ = _run(capsys, "linear", "--heights", "2", "--head", "tangent", "--json")
    assert rc == 0
    (r,) = json.loads(out)
    assert r["K_H_N_m"] > 5 * 9580.0  # at rest the head sits on the stiff transition


def test_linear_default_heights_table(capsys):
    rc, out, _ = _run(capsys, "linear")
    assert rc == 0
    assert "PRETEN" in out and "M_F" in out and len(out.strip().splitlines()) == 6


@pytest.mark.parametrize("command", ["static", "linear"])
@pytest.mark.parametrize("value", ["5.0", "0.01"])
def test_unreachable_height(capsys, command, value):
    rc, out, err = _run(capsys, command, "--heights", "2.0", value, "--json")
    assert rc == 2 and out == ""
    line = one_error(err)
    assert "--heights" in line and f"{float(value):g} m" in line and "reachable" in line


@pytest.mark.parametrize("command", ["static", "linear"])
def test_non_number_height(capsys, command):
    rc, out, err = _run(capsys, command, "--heights", "two")
    assert rc == 2 and out == ""
    line = one_error(err)
    assert "--heights" in line and "'two'" in line


@pytest.mark.parametrize("argv", [["0.5", "3", "1"], ["0.5", "3", "2.5"], ["3", "0.5", "10"]])
def test_bad_range(capsys, argv):
    rc, _, err = _run(capsys, "static", "--range", *argv)
    assert rc == 2 and "--range" in one_error(err)


def test_heights_and_range_exclusive(capsys):
    rc, _, err = _run(capsys, "static", "--heights", "1", "--range", "1", "2", "3")
    assert rc == 2 and "not allowed" in one_error(err)


@pytest.mark.parametrize("command", ["static", "linear"])
def test_bad_config(capsys, tmp_path, command):
    doc = yaml.safe_load(SHIPPED.read_text())
    bad = copy.deepcopy(doc)
    bad["head"]["K_hh"] = bad["head"].pop("K_h")
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(bad))
    rc, out, err = _run(capsys, command, "--config", str(path), "--json")
    assert rc == 2 and out == ""
    line = one_error(err)
    assert str(path) in line and "K_hh" in line and "'K_h'" in line
    rc, _, err = _run(capsys, command, "--config", "no-such-config.yaml")
    assert rc == 2 and "no-such-config.yaml" in one_error(err)


@pytest.mark.parametrize("command", ["static", "linear"])
def test_plot_written_and_not_overwritten(capsys, tmp_path, command):
    png = tmp_path / f"{command}.png"
    rc, out, _ = _run(capsys, command, "--heights", "1", "2", "3", "--plot", str(png), "--json")
    assert rc == 0
    json.loads(out)  # --plot does not add to the JSON document
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    before = png.read_bytes()
    rc, _, err = _run(capsys, command, "--heights", "1", "2", "3", "--plot", str(png))
    assert rc == 2 and "--overwrite" in one_error(err) and str(png) in err
    assert png.read_bytes() == before
    rc, _, _ = _run(capsys, command, "--heights", "1", "2", "3", "--plot", str(png), "--overwrite")
    assert rc == 0 and png.read_bytes()[:4] == b"\x89PNG"


def test_plot_into_missing_folder(capsys, tmp_path):
    rc, _, err = _run(capsys, "static", "--plot", str(tmp_path / "nope" / "f.png"))
    assert rc == 2 and "--plot" in one_error(err)


@pytest.mark.parametrize("command", ["static", "linear"])
def test_help(capsys, command):
    with pytest.raises(SystemExit) as info:
        main([command, "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "--heights" in out and "--range" in out and "--overwrite" in out


def test_vmapped_curves_match_single_evaluations_and_are_fast():
    import time

    import equinox as eqx
    import jax.numpy as jnp

    from pantojax import linear_curve, linearise, load_config, uplift, uplift_curve

    model = load_config("bs129.yaml").model
    hs = jnp.linspace(0.3, 3.4, 300)
    F = uplift_curve(model, hs).block_until_ready()
    lin = linear_curve(model, hs)
    single = eqx.filter_jit(linearise)
    for i in (0, 123, 299):
        assert float(F[i]) == pytest.approx(float(uplift(model, hs[i])), rel=1e-12)
        one = single(model, hs[i])
        assert float(lin.K_F[i]) == pytest.approx(float(one.K_F), abs=1e-9)
        assert float(lin.M_F[i]) == pytest.approx(float(one.M_F), rel=1e-12)
    t = time.perf_counter()
    uplift_curve(model, hs).block_until_ready()
    linear_curve(model, hs).K_F.block_until_ready()
    assert time.perf_counter() - t < 1.0  # 300 heights, after compilation (a few ms)
