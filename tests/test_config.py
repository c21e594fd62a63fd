"""Config loading and every way a config can be wrong (one InputError naming file and key)."""

import copy
import re
from pathlib import Path

import pytest
import yaml

from pantojax import InputError, load_config
from pantojax._config import find_config, parse_config

SHIPPED = Path(__file__).resolve().parent.parent / "configs" / "bs129.yaml"


@pytest.fixture(scope="module")
def doc():
    return yaml.safe_load(SHIPPED.read_text())


def _write(tmp_path, doc, name="variant.yaml") -> str:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return str(path)


def _fails(tmp_path, doc, *patterns):
    """Load a variant; it must raise one InputError whose message names the file and
    matches every pattern."""
    path = _write(tmp_path, doc)
    with pytest.raises(InputError, match=re.escape(path)) as info:
        load_config(path)
    message = str(info.value)
    for p in patterns:
        assert re.search(p, message), f"{p!r} not in {message!r}"
    assert "\n" not in message
    return message


def _edit(doc, sec, key, **fields):
    d = copy.deepcopy(doc)
    d[sec][key].update(fields)
    return d


def test_loads_shipped_config():
    cfg = load_config("bs129.yaml")
    assert cfg.height_m == 2.0
    assert cfg.uplift_target_N == 90.0
    assert cfg.preten_written_N == 11650.0
    assert float(cfg.model.frame.preten) == pytest.approx(11701.35, abs=0.01)
    assert float(cfg.model.head.Kh) == 9580.0 and float(cfg.model.g) == 9.81
    assert "rig.K_f" in cfg.initial_guesses and "head.K_h" not in cfg.initial_guesses


def test_parse_config_matches_load(doc):
    cfg = parse_config(copy.deepcopy(doc), "inline")
    assert cfg.path == "inline"
    assert float(cfg.model.frame.preten) == float(load_config("bs129.yaml").model.frame.preten)


def test_bare_name_resolves_from_another_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = load_config("bs129.yaml")
    assert float(cfg.model.frame.l1) == 1.64
    assert find_config("bs129.yaml").is_file()


def test_file_in_current_folder_wins(tmp_path, monkeypatch, doc):
    d = _edit(doc, "head", "K_h", value=9000.0)
    (tmp_path / "bs129.yaml").write_text(yaml.safe_dump(d))
    monkeypatch.chdir(tmp_path)
    assert float(load_config("bs129.yaml").model.head.Kh) == 9000.0


def test_file_not_found(tmp_path):
    with pytest.raises(InputError, match=r"nowhere\.yaml.*not found"):
        load_config("nowhere.yaml")
    missing = str(tmp_path / "missing.yaml")
    with pytest.raises(InputError, match=re.escape(missing) + ".*not found"):
        load_config(missing)


def test_yaml_syntax_error_names_line(tmp_path):
    path = tmp_path / "broken.yaml"
    text = SHIPPED.read_text().splitlines()
    line = next(i for i, t in enumerate(text) if t.lstrip().startswith("K_h:"))
    text[line] = "  K_h:    {value: 9580.0, unit: N/m"  # unclosed flow mapping
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(InputError, match=re.escape(str(path)) + r".*line \d+.*not valid YAML"):
        load_config(str(path))


def test_not_a_mapping(tmp_path):
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(InputError, match=re.escape(str(path)) + ".*mapping of sections"):
        load_config(str(path))


def test_unknown_section_did_you_mean(tmp_path, doc):
    d = copy.deepcopy(doc)
    d["haed"] = d.pop("head")
    _fails(tmp_path, d, "unknown section 'haed'", "did you mean 'head'")


def test_unknown_key_did_you_mean(tmp_path, doc):
    d = copy.deepcopy(doc)
    d["head"]["K_hh"] = d["head"].pop("K_h")
    _fails(tmp_path, d, r"unknown key head\.K_hh", "did you mean 'K_h'")


def test_unknown_entry_field(tmp_path, doc):
    d = copy.deepcopy(doc)
    d["head"]["K_h"]["valeu"] = 1.0
    _fails(tmp_path, d, r"head\.K_h\.valeu", "did you mean 'value'")


def test_missing_section(tmp_path, doc):
    d = copy.deepcopy(doc)
    del d["rig"]
    _fails(tmp_path, d, "missing section 'rig'")


def test_missing_key(tmp_path, doc):
    d = copy.deepcopy(doc)
    del d["frame"]["m2"]
    _fails(tmp_path, d, r"missing key frame\.m2")


def test_missing_value(tmp_path, doc):
    d = copy.deepcopy(doc)
    del d["head"]["BRKWY"]["value"]
    _fails(tmp_path, d, r"missing head\.BRKWY\.value")


def test_missing_unit(tmp_path, doc):
    d = copy.deepcopy(doc)
    del d["frame"]["K_b"]["unit"]
    _fails(tmp_path, d, r"missing frame\.K_b\.unit", "N/m")


def test_entry_not_a_mapping(tmp_path, doc):
    d = copy.deepcopy(doc)
    d["head"]["K_h"] = 9580.0
    _fails(tmp_path, d, r"head\.K_h must be a mapping")


@pytest.mark.parametrize("value, kind", [("9580", "str"), (True, "bool"), ([1.0], "list")])
def test_wrong_type(tmp_path, doc, value, kind):
    _fails(tmp_path, _edit(doc, "head", "K_h", value=value), r"head\.K_h\.value", "number", kind)


def test_not_finite(tmp_path, doc):
    _fails(tmp_path, _edit(doc, "head", "K_h", value=float("inf")), r"head\.K_h\.value", "finite")


def test_wrong_unit(tmp_path, doc):
    _fails(tmp_path, _edit(doc, "head", "K_h", unit="N/mm"), r"head\.K_h\.unit", "'N/m'")


def test_equivalent_unit_spellings_accepted(tmp_path, doc):
    d = _edit(doc, "head", "B_h", unit="N/(m/s)")
    d = _edit(d, "frame", "I1", unit="kg*m^2")
    load_config(_write(tmp_path, d))


def test_initial_guess_must_be_bool(tmp_path, doc):
    _fails(tmp_path, _edit(doc, "rig", "K_f", initial_guess="yes"), r"rig\.K_f\.initial_guess")


def test_negative_mass(tmp_path, doc):
    _fails(tmp_path, _edit(doc, "frame", "m1", value=-30.85), r"frame\.m1\.value", "> 0")


def test_negative_stiffness(tmp_path, doc):
    _fails(tmp_path, _edit(doc, "frame", "K_b", value=-65000.0), r"frame\.K_b\.value", "> 0")


def test_negative_damping(tmp_path, doc):
    _fails(tmp_path, _edit(doc, "head", "B_h", value=-1.0), r"head\.B_h\.value", ">= 0")


def test_zero_length(tmp_path, doc):
    _fails(tmp_path, _edit(doc, "frame", "l1", value=0.0), r"frame\.l1\.value", "> 0")


def test_angle_out_of_range(tmp_path, doc):
    _fails(tmp_path, _edit(doc, "frame", "theta0", value=4.0), r"frame\.theta0\.value", "angle")


def test_centre_of_mass_beyond_link(tmp_path, doc):
    _fails(tmp_path, _edit(doc, "frame", "r1", value=2.0), r"frame\.r1", r"frame\.l1", "beyond")


def test_stops_softer_than_spring(tmp_path, doc):
    _fails(tmp_path, _edit(doc, "head", "K_hstf", value=9580.0), r"head\.K_hstf", r"head\.K_h\b")


@pytest.mark.parametrize("height", [5.0, 0.01])
def test_unreachable_height(tmp_path, doc, height):
    _fails(
        tmp_path,
        _edit(doc, "operating", "height", value=height),
        r"operating\.height",
        str(height),
        "cannot reach",
    )


def test_negative_uplift(tmp_path, doc):
    d = copy.deepcopy(doc)
    del d["operating"]["calibrate_uplift"]
    d["frame"]["PRETEN"]["value"] = 9000.0
    _fails(tmp_path, d, r"operating\.height", "uplift", r"frame\.PRETEN")


def test_without_calibration_keeps_written_preten(tmp_path, doc):
    d = copy.deepcopy(doc)
    del d["operating"]["calibrate_uplift"]
    cfg = load_config(_write(tmp_path, d))
    assert cfg.uplift_target_N is None
    assert float(cfg.model.frame.preten) == 11650.0


def test_passthrough_sections_kept(tmp_path, doc):
    d = copy.deepcopy(doc)
    d["fit"] = {"anything": [1, 2]}
    cfg = load_config(_write(tmp_path, d))
    assert cfg.sections["fit"] == {"anything": [1, 2]}
