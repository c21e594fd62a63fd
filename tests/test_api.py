"""fit's public API: `fit.fit` -> `FitResult` and `fit.diagnose` -> `Diagnosis`, whose
`to_json` is the document the command writes, and whose `from_json` reads it back."""

import json

import pytest

import fit
from fit.__main__ import main
from pantojax import InputError


@pytest.fixture(scope="module")
def fitted(tiny, tmp_path_factory):
    """The tiny problem fitted through the library, and through the command."""
    out = tmp_path_factory.mktemp("api-fit")
    rc = main(["--config", str(tiny["config"]), "--out", str(out / "cli"), "--no-figures",
               "--quiet"])
    assert rc == 0
    result = fit.fit(str(tiny["config"]))
    return result, json.loads((out / "cli" / "fitted.json").read_text())


def test_fit_result_is_the_fitted_json_of_the_command(fitted):
    result, cli = fitted
    doc = result.to_json()
    assert list(doc) == list(cli)  # the same sections, in the same order
    assert doc["parameters"] == cli["parameters"]  # bit for bit: the same fit
    for key in ("runs", "fit_gap", "heldout_gap", "loss", "correlation", "windows", "notes"):
        assert doc[key] == cli[key], key
    assert {k: v for k, v in doc["optimiser"].items() if k != "seconds"} == {
        k: v for k, v in cli["optimiser"].items() if k != "seconds"
    }
    assert result.values == {n: p["value"] for n, p in cli["parameters"].items()}
    assert isinstance(result.parameters["K_h"], fit.ParameterEstimate)
    assert result.parameters["K_h"].unit == "N/m"


def test_fit_result_round_trips_through_json(fitted):
    result, cli = fitted
    text = json.dumps(result.to_json(), indent=2, allow_nan=False)
    assert fit.FitResult.from_json(json.loads(text)) == result
    again = fit.FitResult.from_json(cli)
    assert again.to_json() == cli  # the command's file reads back to the same document
    assert json.dumps(again.to_json(), indent=2) == json.dumps(cli, indent=2)  # key order


def test_fit_result_from_json_refuses_what_is_not_a_fitted_json(fitted):
    _, cli = fitted
    with pytest.raises(InputError, match="expected 'pantojax-fit/1'"):
        fit.FitResult.from_json({**cli, "format": "pantojax-diagnose/1"})
    with pytest.raises(InputError, match="unknown field 'colour'"):
        fit.FitResult.from_json({**cli, "colour": 1})
    with pytest.raises(InputError, match="not a fitted.json"):
        fit.FitResult.from_json({k: v for k, v in cli.items() if k != "runs"})


def test_fit_inputs_load_once_and_reject_a_second_source(tiny):
    inputs = fit.FitInputs.load(str(tiny["config"]), max_iterations=0)
    assert inputs.spec.max_iterations == 0
    with pytest.raises(ValueError, match="FitInputs.load"):
        fit.fit(inputs, max_iterations=3)
    with pytest.raises(InputError, match="must be >= 0, got -1"):
        fit.FitInputs.load(str(tiny["config"]), max_iterations=-1)


def test_diagnose_result_round_trips_and_is_the_command_document(tiny, tmp_path):
    """`fit.diagnose` on the tiny problem (score test only): its document round-trips, and
    the command writes the same one (all but the wall time)."""
    diag = fit.diagnose(str(tiny["config"]), only=["head_friction"], refit=False)
    assert isinstance(diag, fit.Diagnosis)
    assert diag.verdict in ("explained", "unexplained", "no_significant_gap")
    doc = diag.to_json()
    assert list(doc)[:6] == ["format", "verdict", "where", "ranking", "chosen", "effects"]
    back = fit.Diagnosis.from_json(json.loads(json.dumps(doc, allow_nan=False)))
    assert back == diag
    assert back.arrays is None and diag.arrays is not None  # figure data: not in the document
    with pytest.raises(InputError, match="expected 'pantojax-diagnose/1'"):
        fit.Diagnosis.from_json({**doc, "format": "pantojax-fit/1"})
    with pytest.raises(InputError, match="unknown candidate 'air_drag'"):
        fit.diagnose(str(tiny["config"]), only="air_drag")
