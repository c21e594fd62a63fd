"""Checkpoints: a damaged, foreign or mismatched checkpoint is refused in one line naming
what differs (it was matched on parameters and dataset path only: `windows.per_run: 5` gave
an IndexError after 25 s, `windows.length_s: 0.25` silently continued a different problem);
an interrupted fit resumed finishes with the same digits."""

import json
import shutil

import numpy as np
import pytest
import yaml
from conftest import refused

import fit._optimise as O
import pantojax as pj
from fit.__main__ import main as fit_main
from fit._checkpoint import CHECKPOINT, fingerprint, write_checkpoint
from fit._optimise import LMState
from fit._run import build_problem, prepare
from fit._spec import parse_fit_spec


def _cfg(tiny, tmp_path, edit=None, name="c.yaml"):
    doc = json.loads(json.dumps(tiny["doc"]))
    doc["fit"]["output"] = str(tmp_path / "results")
    if edit is not None:
        edit(doc)
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc))
    return p


@pytest.fixture
def saved(tiny, tmp_path):
    """A folder holding a genuine checkpoint of the tiny problem at its starting point, and
    the config and dataset copy it belongs to."""
    ds = tmp_path / "ds"
    shutil.copytree(tiny["dataset"], ds)
    cfg_path = _cfg(tiny, tmp_path, lambda d: d["fit"].update(dataset=str(ds)))
    cfg = pj.load_config(str(cfg_path))
    spec = parse_fit_spec(cfg)
    data = pj.load_dataset(spec.dataset)
    prep = prepare(spec, data)
    prob, start = build_problem(cfg, prep)
    import jax.numpy as jnp

    state = LMState(np.asarray(prob.from_params(jnp.asarray(start))), prep.W_fit.rate0.copy(),
                    1e-2, 1, 1.0, [])
    folder = tmp_path / "run"
    folder.mkdir()
    write_checkpoint(folder / CHECKPOINT, fingerprint(cfg, spec, data), state.to_json())
    return {"folder": folder, "config": cfg_path, "ds": ds}


def _resume(capsys, saved, *causes, config=None):
    ck = saved["folder"] / CHECKPOINT
    before = ck.read_bytes() if ck.exists() else None
    line = refused(capsys, fit_main, ["--config", config or saved["config"], "--resume",
                                      saved["folder"], "--quiet"], *causes,
                   roots=[saved["folder"]])
    if before is not None:
        assert ck.read_bytes() == before  # the checkpoint is kept as it was
    return line


def test_the_genuine_checkpoint_is_accepted(saved):
    from fit._checkpoint import read_checkpoint

    cfg = pj.load_config(str(saved["config"]))
    spec = parse_fit_spec(cfg)
    data = pj.load_dataset(spec.dataset)
    st = read_checkpoint(saved["folder"] / CHECKPOINT, fingerprint(cfg, spec, data),
                         n_params=5, n_windows=prepare(spec, data).W_fit.n_windows)
    assert st.iteration == 1


def test_a_truncated_checkpoint(saved, capsys):
    """JSONDecodeError before."""
    ck = saved["folder"] / CHECKPOINT
    ck.write_bytes(ck.read_bytes()[:200])
    _resume(capsys, saved, "checkpoint.json", "damaged (truncated or not JSON)")


def test_a_checkpoint_of_binary_garbage(saved, capsys):
    (saved["folder"] / CHECKPOINT).write_bytes(b"\xff\xfe\x00garbage")
    _resume(capsys, saved, "damaged")


@pytest.mark.parametrize("fp", [["a"], "abc", 3])
def test_a_checkpoint_whose_fingerprint_is_not_a_mapping(saved, capsys, fp):
    ck = saved["folder"] / CHECKPOINT
    doc = json.loads(ck.read_text())
    ck.write_text(json.dumps({**doc, "fingerprint": fp}))
    _resume(capsys, saved, "belongs to a different fit problem")


def test_an_old_style_checkpoint_without_a_fingerprint(saved, capsys):
    (saved["folder"] / CHECKPOINT).write_text(json.dumps({"parameters": [], "state": {}}))
    _resume(capsys, saved, "not a pantojax-checkpoint/1 checkpoint")


@pytest.mark.parametrize(
    "edit, cause",
    [
        (lambda d: d["fit"]["windows"].update(per_run=5), "fit.windows"),
        (lambda d: d["fit"]["windows"].update(length_s=0.25), "fit.windows"),
        (lambda d: d["fit"]["parameters"].update({"rig.m_red": {"bounds": [0.5, 40.0]}}),
         "fit.parameters"),
        (lambda d: d["fit"]["split"].update(heldout_hz=[6.0]), "fit.split"),
        (lambda d: d["fit"].update(channels=["frame_m"]), "fit.channels"),
        (lambda d: d["head"]["m_h"].update(value=14.0), "model values"),
    ],
)
def test_a_checkpoint_of_another_problem_names_what_differs(saved, tmp_path, capsys, edit,
                                                            cause):
    doc = yaml.safe_load(saved["config"].read_text())
    edit(doc)
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump(doc))
    line = _resume(capsys, saved, "different fit problem", cause, config=other)
    assert line.count("checkpoint ") >= 1 and "now " in line


def test_a_checkpoint_of_an_edited_dataset(saved, capsys):
    p = saved["ds"] / "f04.csv"
    lines = p.read_text().splitlines()
    k = next(i for i, s in enumerate(lines) if s.startswith("t_s")) + 5
    cells = lines[k].split(",")
    cells[1] = f"{float(cells[1]) + 1e-6:.9g}"  # one ram sample 1 um off
    lines[k] = ",".join(cells)
    p.write_text("\n".join(lines) + "\n")
    _resume(capsys, saved, "dataset content")


def test_a_checkpoint_whose_state_does_not_fit(saved, capsys):
    ck = saved["folder"] / CHECKPOINT
    doc = json.loads(ck.read_text())
    doc["state"]["u"] = doc["state"]["u"][:3]
    ck.write_text(json.dumps(doc))
    _resume(capsys, saved, "does not fit this problem")


def test_a_checkpoint_with_nan_in_its_state(saved, capsys):
    ck = saved["folder"] / CHECKPOINT
    doc = json.loads(ck.read_text())
    doc["state"]["V"][0][0] = float("nan")
    ck.write_text(json.dumps(doc))
    _resume(capsys, saved, "not finite")


def test_resume_from_a_folder_without_a_checkpoint(saved, capsys):
    (saved["folder"] / CHECKPOINT).unlink()
    _resume(capsys, saved, "--resume", "no checkpoint.json")


def test_resume_from_a_file(saved, tmp_path, capsys):
    f = tmp_path / "f.txt"
    f.write_text("x")
    refused(capsys, fit_main, ["--config", saved["config"], "--resume", f], "--resume",
            "not a folder", roots=[tmp_path])


def test_interrupted_then_resumed_gives_the_same_digits(tiny, tmp_path, capsys, monkeypatch):
    """Through the command: Ctrl-C after iteration 2 keeps a checkpoint (written atomically),
    the message says so, and --resume ends where an uninterrupted fit ends."""
    cfg = _cfg(tiny, tmp_path, lambda d: d["fit"]["optimiser"].update(max_iterations=3))
    base = ["--config", str(cfg), "--quiet", "--no-figures", "--json"]
    assert fit_main(base + ["--out", str(tmp_path / "straight")]) == 0
    straight = json.loads(capsys.readouterr().out)
    real, calls = O.linearize, []

    def stop_after_two(*a):
        calls.append(1)
        if len(calls) == 3:  # start, after iteration 1, after iteration 2
            raise KeyboardInterrupt
        return real(*a)

    monkeypatch.setattr(O, "linearize", stop_after_two)
    out = tmp_path / "interrupted"
    assert fit_main(base + ["--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert "checkpoint kept in" in err and (out / CHECKPOINT).is_file()
    assert json.loads((out / CHECKPOINT).read_text())["state"]["iteration"] == 2
    monkeypatch.setattr(O, "linearize", real)
    assert fit_main(["--config", str(cfg), "--quiet", "--no-figures", "--json", "--resume",
                     str(out)]) == 0
    resumed = json.loads(capsys.readouterr().out)
    for name, p in straight["parameters"].items():
        assert resumed["parameters"][name]["value"] == p["value"], name
    assert not (out / CHECKPOINT).exists() and (out / "fitted.json").is_file()
