"""Bad configs and fit sections: one `error:` line naming the key (and the line, the value
and the range expected), exit status 2, nothing written. The issue-10 probe cases first,
then what a careful user tries next."""

import json

import pytest
import yaml
from conftest import refused

from fit.__main__ import main as fit_main
from pantojax.__main__ import main as pj_main
from pantojax._config import find_config

SHIPPED = find_config("bs129.yaml").read_text()


def _write(tmp_path, text, name="c.yaml", mode="w"):
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return p


def _edited(tiny, tmp_path, edit):
    doc = json.loads(json.dumps(tiny["doc"]))
    doc["fit"]["output"] = str(tmp_path / "results")
    edit(doc)
    return _write(tmp_path, yaml.safe_dump(doc))


# --- the YAML file itself ------------------------------------------------------------------


def test_a_second_section_is_refused_with_both_lines(tmp_path, capsys):
    """A second `rig:` block used to replace the first silently (19.4 mm -> 0.012 mm)."""
    lines = SHIPPED.splitlines()
    first = next(i for i, s in enumerate(lines) if s.startswith("rig:")) + 1
    text = SHIPPED + "\nrig:\n  K_f: {value: 1.0, unit: N/m}\n"
    last = len(text.splitlines()) - 1
    cfg = _write(tmp_path, text)
    refused(capsys, pj_main, ["static", "--config", cfg], "duplicate key 'rig'",
            f"lines {first} and {last}", str(cfg), roots=[tmp_path])


def test_a_key_given_twice_is_refused(tmp_path, capsys):
    old = "  K_h:    {value: 9580.0"
    text = SHIPPED.replace(old, "  K_h: {value: 1.0, unit: N/m}\n" + old)
    cfg = _write(tmp_path, text)
    refused(capsys, pj_main, ["linear", "--config", cfg, "--heights", "2"], "duplicate key 'K_h'",
            roots=[tmp_path])


def test_a_field_given_twice_is_refused(tmp_path, capsys):
    old = "{value: 300.0,   unit: N s/m,"
    text = SHIPPED.replace(old, "{value: 300.0, value: 3.0, unit: N s/m,")
    cfg = _write(tmp_path, text)
    refused(capsys, pj_main, ["static", "--config", cfg], "duplicate key 'value'", roots=[tmp_path])


def test_a_duplicate_in_the_fit_section_is_refused(tiny, tmp_path, capsys):
    text = tiny["config"].read_text() + "fit:\n  dataset: elsewhere\n"
    cfg = _write(tmp_path, text)
    refused(capsys, fit_main, ["--config", cfg], "duplicate key 'fit'", roots=[tmp_path])


def test_a_latin1_config_is_one_line(tmp_path, capsys):
    text = SHIPPED.replace("as measured for the 1983 thesis", "mesur\u00e9 pour la th\u00e8se")
    cfg = _write(tmp_path, text.encode("latin-1"))
    refused(capsys, pj_main, ["static", "--config", cfg], "not UTF-8", "0xe9", str(cfg),
            roots=[tmp_path])


def test_a_binary_config_is_one_line(tmp_path, capsys):
    cfg = _write(tmp_path, b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe")
    refused(capsys, pj_main, ["static", "--config", cfg], "not UTF-8", roots=[tmp_path])


def test_a_config_that_is_a_folder_is_one_line(tmp_path, capsys):
    refused(capsys, pj_main, ["static", "--config", tmp_path], "not found", roots=[tmp_path])


def test_a_yaml_syntax_error_names_the_line(tmp_path, capsys):
    cfg = _write(tmp_path, SHIPPED.replace("rig:\n", "rig: [\n", 1))
    refused(capsys, pj_main, ["static", "--config", cfg], "line ", "YAML", roots=[tmp_path])


# --- values outside a physical range -------------------------------------------------------


@pytest.mark.parametrize(
    "old, new, cause",
    [
        ("{value: 300.0,   unit: N s/m", "{value: 1.0e+300, unit: N s/m",
         "head.B_h.value = 1e+300"),
        ("{value: 13.10,", "{value: 1.0e+6,", "head.m_h.value = 1e+06"),
        ("{value: 1.640,", "{value: 1500.0,", "frame.l1.value = 1500"),
        ("{value: 0.001,   unit: m,        note: \"width", "{value: 5.0, unit: m, note: \"width",
         "head.w.value = 5"),
        ("g: {value: 9.81", "g: {value: 1.0e+4", "environment.g.value = 10000"),
        ("{value: 65000.0, unit: N/m", "{value: 1.0e+15, unit: N/m", "frame.K_b.value = 1e+15"),
        ("calibrate_uplift: {value: 90.0", "calibrate_uplift: {value: 900000.0",
         "operating.calibrate_uplift.value = 900000"),
    ],
)
def test_values_outside_a_physical_range_name_the_range(tmp_path, capsys, old, new, cause):
    assert old in SHIPPED
    cfg = _write(tmp_path, SHIPPED.replace(old, new, 1))
    line = refused(capsys, pj_main, ["linear", "--config", cfg, "--heights", "2"], cause,
                   "physical range", roots=[tmp_path])
    assert "]" in line  # the range itself is spelled out


def test_a_calibrated_preten_that_would_push_names_the_geometry(tmp_path, capsys):
    """theta0 = -3 rad calibrated PRETEN to -11 kN (a spring that pushes) without a word."""
    old = "theta0: {value: 0.97,"
    assert old in SHIPPED
    cfg = _write(tmp_path, SHIPPED.replace(old, "theta0: {value: -3.0,", 1))
    refused(capsys, pj_main, ["static", "--config", cfg], "frame.PRETEN = -1.109e+04 N",
            "a spring that pushes", "frame.theta0 (= -3 rad)", roots=[tmp_path])


def test_an_unreachable_operating_height_names_the_reachable_range(tmp_path, capsys):
    cfg = _write(tmp_path, SHIPPED.replace("height: {value: 2.0,", "height: {value: 5.0,"))
    refused(capsys, pj_main, ["static", "--config", cfg], "operating.height.value = 5.0",
            "reachable", roots=[tmp_path])


# --- the fit section -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "edit, causes",
    [
        (lambda d: d["fit"]["windows"].update(rate_hz=1), ["fit.windows.rate_hz = 1 Hz"]),
        (lambda d: d["fit"]["windows"].update(rate_hz=1e9), ["fit.windows.rate_hz = 1e+09",
                                                              "exceeds"]),
        (lambda d: d["fit"]["windows"].update(length_s=1e300), ["fit.windows.length_s = 1e+300",
                                                                "too short"]),
        (lambda d: d["fit"]["windows"].update(length_s=0.005), ["fit.windows.length_s = 0.005",
                                                                "at least 8"]),
        (lambda d: d["fit"]["windows"].update(skip_s=-1.0), ["fit.windows.skip_s", ">= 0"]),
        (lambda d: d["fit"]["windows"].update(per_run=10**6), ["fit.windows.per_run = 1000000"]),
        (lambda d: d["fit"]["windows"].update(per_run=0), ["fit.windows.per_run", "whole number"]),
        (lambda d: d["fit"]["windows"].update(length_s="half"), ["fit.windows.length_s",
                                                                 "number"]),
        (lambda d: d["fit"]["optimiser"].update(tolerance=5.0), ["fit.optimiser.tolerance",
                                                                 "(0, 1)"]),
        (lambda d: d["fit"]["optimiser"].update(max_iterations=True), ["max_iterations"]),
        (lambda d: d["fit"].update(output=["a", "b"]), ["fit.output must be a path"]),
        (lambda d: d["fit"].update(bands_hz=[13.5, 5.5]), ["fit.bands_hz", "increasing"]),
        (lambda d: d["fit"]["split"].update(heldout_hz=7.0), ["fit.split.heldout_hz", "list"]),
        (lambda d: d["fit"].update(parameters={"head.K_h": {"bounds": [-1.0, 10.0]}}),
         ["bounds[0]", "> 0"]),
        (lambda d: d["fit"].update(parameters={"operating.height": {}}), ["unknown parameter"]),
        (lambda d: d["fit"].update(parameters={}), ["non-empty"]),
        (lambda d: d["fit"].update(colour="red"), ["unknown key fit.colour"]),
        (lambda d: d["fit"].update(dataset=7), ["fit.dataset must be a path"]),
        (lambda d: d["fit"].update(bands_hz=[5.5, "a"]), ["fit.bands_hz[1]", "'a'"]),
        (lambda d: d["fit"].update(bands_hz=[None, None]), ["fit.bands_hz[0]", "None"]),
        (lambda d: d["fit"].update(bands_hz=[5.5, 5.5]), ["fit.bands_hz", "increasing"]),
        (lambda d: d["fit"].update(parameters=["head.K_h", ["rig.K_f"]]),
         ["fit.parameters", "['rig.K_f']", "mapping form"]),
        (lambda d: d["fit"].update(parameters=["head.K_h", {"rig.K_f": {"bounds": [1, 2]}}]),
         ["fit.parameters", "mapping form"]),
        (lambda d: d["fit"].update(channels=["frame_m", "frame_m"]), ["fit.channels",
                                                                      "twice"]),
        (lambda d: d["fit"]["split"].update(fit_min_hz=-5.0), ["fit.split.fit_min_hz", ">= 0"]),
        (lambda d: d["fit"].update(parameters=["head.K_h", "rig.c_f"]),
         ["fit.parameters.rig.c_f", "starting value", "is 0", "positive"]),
        # an unquoted `off` is YAML's false: said so, not left as 'got False'
        (lambda d: d["fit"].update(ram_smoothing=False), ["fit.ram_smoothing", "got False",
                                                          "YAML reads", "none"]),
        (lambda d: d["fit"].update(parameters=["head.K_h", "head.K_h"]),
         ["fit.parameters names head.K_h twice"]),
    ],
)
def test_bad_fit_section_values(tiny, tmp_path, capsys, edit, causes):
    cfg = _edited(tiny, tmp_path, edit)
    refused(capsys, fit_main, ["--config", cfg, "--quiet"], *causes, roots=[tmp_path])


# --- command-line options ------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv, causes",
    [
        (["--max-iterations", "-3"], ["--max-iterations", "-3"]),
        (["--max-iterations", "many"], ["invalid int value"]),
        (["--data", "no/such/dataset"], ["no/such/dataset", "not found"]),
        (["--resume"], ["--resume", "expected one argument"]),
        (["--frobnicate"], ["unrecognized arguments: --frobnicate"]),
        (["--data", ""], ["--data", "is empty"]),
        (["--out", " "], ["--out", "is empty"]),
        (["--resume", "somewhere", "--out", "elsewhere"], ["--out", "does not apply with"]),
    ],
)
def test_bad_fit_options(tiny, tmp_path, capsys, argv, causes):
    refused(capsys, fit_main, ["--config", tiny["config"], *argv], *causes, roots=[tmp_path])


@pytest.mark.parametrize(
    "argv, causes",
    [
        (["study", "grid", "--amplitude", "10", "--freq", "6", "--contact", "rig"], ["10 m",
                                                                 "ram stroke"]),
        (["study", "grid", "--amplitude", "0.8", "--freq", "6", "--contact", "spring"],
         ["--amplitude", "0.8 m", "reach"]),
        (["study", "sensitivity", "--amplitude", "0.2", "--contact", "rig"], ["--amplitude",
                                                                              "0.2 m"]),
        (["simulate", "--freq", "6", "--amplitude", "0.3"], ["--amplitude"]),
        (["simulate", "--freq", "1e6"], ["--sample-rate"]),
        (["linear", "--heights", "9"], ["9"]),
        (["static", "--range", "1", "2", "100000000"], ["--range", "from 2 to 100000"]),
        (["study", "scale", "--seed", "-1", "--n", "1"], ["--seed", "-1", ">= 0"]),
        (["study", "scale", "--n", "100000000"], ["--n", "at most 1000000"]),
        (["study", "grid", "--param", "head.w=5", "--freq", "6"], ["--param", "head.w",
                                                                   "physical range"]),
        (["study", "grid", "--param", "frame.r1=5", "--freq", "6"], ["frame.r1 = 5",
                                                                     "below frame.l1"]),
        (["study", "grid", "--param", "head.K_hstf=100", "--freq", "6"], ["head.K_h = 9580",
                                                                          "head.K_hstf = 100"]),
        (["study", "sensitivity", "--top", "0"], ["--top", "0 must be a whole number >= 1"]),
        # not a solve that does not finish, with advice to raise --max-steps
        (["study", "grid", "--param", "operating.height=5", "--freq", "6"],
         ["--param", "operating.height = 5 m", "reachable range"]),
    ],
)
def test_bad_model_command_options(tmp_path, capsys, argv, causes):
    refused(capsys, pj_main, argv, *causes, roots=[tmp_path])


# --- what a careful user tries next --------------------------------------------------------


def test_an_empty_config_is_one_line(tmp_path, capsys):
    refused(capsys, pj_main, ["static", "--config", _write(tmp_path, "")], "mapping of sections",
            roots=[tmp_path])


def test_a_config_that_is_a_list_is_one_line(tmp_path, capsys):
    refused(capsys, pj_main, ["static", "--config", _write(tmp_path, "- frame\n- head\n")],
            "mapping of sections", roots=[tmp_path])


def test_a_dataset_manifest_given_as_the_config_is_one_line(tiny, tmp_path, capsys):
    refused(capsys, fit_main, ["--config", tiny["dataset"] / "manifest.yaml"],
            "unknown section 'format'", roots=[tmp_path])


def test_data_naming_a_csv_instead_of_a_dataset_is_one_line(tiny, tmp_path, capsys):
    refused(capsys, fit_main, ["--config", tiny["config"], "--data", tiny["dataset"] / "f04.csv"],
            "f04.csv", roots=[tmp_path, tiny["root"]])


def test_a_config_with_a_byte_order_mark_is_fine(tmp_path, capsys):
    cfg = _write(tmp_path, "\ufeff" + SHIPPED)
    assert pj_main(["static", "--config", str(cfg), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)


def test_json_mode_prints_nothing_on_stdout_for_bad_input(tiny, tmp_path, capsys):
    cfg = _edited(tiny, tmp_path, lambda d: d["fit"]["windows"].update(rate_hz=1))
    assert fit_main(["--config", str(cfg), "--json"]) == 2
    out = capsys.readouterr()
    assert out.out == "" and out.err.startswith("error:")


def test_an_exponent_without_a_decimal_point_is_a_number(tmp_path, capsys):
    """PyYAML (YAML 1.1) reads 1e4 and 1.5e3 as strings; the configs read them as numbers."""
    from pantojax import load_config

    text = SHIPPED.replace("K_h:    {value: 9580.0", "K_h:    {value: 9.58e3")
    assert text != SHIPPED
    cfg = load_config(str(_write(tmp_path, text)))
    assert float(cfg.model.head.Kh) == 9580.0
    assert float(load_config(str(_write(tmp_path, text.replace("9.58e3", "958e1"), "d.yaml")))
                 .model.head.Kh) == 9580.0
