"""Output paths are checked before any work starts; results are written atomically; a
failed or interrupted run leaves no empty results folder and no claim of a checkpoint that
does not exist; a file-system fault is one line, not a traceback."""

import errno
import json

import pytest
import yaml
from conftest import one_error, refused, tree_files

import fit._job as J
import fit._optimise as O
from fit.__main__ import main as fit_main
from pantojax.__main__ import main as pj_main
from pantojax._output import atomic_target, atomic_write

UNWRITABLE = "/proc/pantojax-cannot-write-here"  # even root cannot make files in /proc


def _cfg(tiny, tmp_path, **fit):
    doc = json.loads(json.dumps(tiny["doc"]))
    doc["fit"]["output"] = str(tmp_path / "results")
    doc["fit"].update(fit)
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


# --- python -m fit -------------------------------------------------------------------------


def test_fit_out_with_a_name_too_long_for_a_file_system(tiny, tmp_path, capsys):
    """Refused before the fit (it failed when the results were written, exit 1)."""
    refused(capsys, fit_main, ["--config", _cfg(tiny, tmp_path), "--out",
                               tmp_path / ("a" * 300)], "--out", "300 characters", "255 bytes",
            roots=[tmp_path])


def test_empty_names_are_said_to_be_empty(tiny, tmp_path, capsys):
    refused(capsys, fit_main, ["--config", ""], "config file", "the name is empty",
            roots=[tmp_path])
    refused(capsys, pj_main, ["simulate", "--freq", "6", "--duration", "0.5", "--out", ""],
            "--out", "is empty", roots=[tmp_path])


def test_fit_out_naming_an_existing_file(tiny, tmp_path, capsys):
    """NotADirectoryError, after the work was done."""
    f = tmp_path / "README.md"
    f.write_text("mine")
    refused(capsys, fit_main, ["--config", _cfg(tiny, tmp_path), "--out", f], "--out",
            "exists and is not a folder", roots=[tmp_path])
    assert f.read_text() == "mine"


def test_fit_out_below_a_file(tiny, tmp_path, capsys):
    f = tmp_path / "notes.txt"
    f.write_text("mine")
    refused(capsys, fit_main, ["--config", _cfg(tiny, tmp_path), "--out", f / "run1"], "--out",
            "is a file, not a folder", roots=[tmp_path])


def test_fit_output_in_the_config_naming_a_file(tiny, tmp_path, capsys):
    """FileExistsError."""
    f = tmp_path / "README.md"
    f.write_text("mine")
    cfg = _cfg(tiny, tmp_path, output=str(f))
    refused(capsys, fit_main, ["--config", cfg], "fit.output", "exists and is not a folder",
            roots=[tmp_path])


def test_fit_out_in_a_folder_that_cannot_be_written(tiny, tmp_path, capsys):
    """PermissionError (a read-only folder)."""
    refused(capsys, fit_main, ["--config", _cfg(tiny, tmp_path), "--out", UNWRITABLE],
            "--out", "cannot write in folder /proc", roots=[tmp_path])


def test_a_failed_start_leaves_no_results_folder(tiny, tmp_path, capsys, monkeypatch):
    real = O.linearize

    def failing(*a):
        r, A, B, ok = real(*a)
        return r, A, B, ok & False

    monkeypatch.setattr(O, "linearize", failing)
    refused(capsys, fit_main, ["--config", _cfg(tiny, tmp_path), "--quiet"],
            "could not be simulated", "starting values", roots=[tmp_path])
    assert not (tmp_path / "results").exists()


def test_ctrl_c_during_compilation_claims_no_checkpoint(tiny, tmp_path, capsys, monkeypatch):
    def interrupted(*a):
        raise KeyboardInterrupt

    monkeypatch.setattr(O, "linearize", interrupted)
    cfg = _cfg(tiny, tmp_path)
    before = tree_files(tmp_path)
    rc = fit_main(["--config", str(cfg)])
    err = capsys.readouterr().err
    assert rc == 130 and "no checkpoint was written" in err and "kept in" not in err
    assert tree_files(tmp_path) == before  # no empty results folder either


def test_a_disk_fault_while_writing_results_is_one_line(tiny, tmp_path, capsys, monkeypatch):
    def full(path, doc, **kw):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(J, "write_json", full)
    cfg = _cfg(tiny, tmp_path)
    rc = fit_main(["--config", str(cfg), "--quiet", "--no-figures", "--max-iterations", "0"])
    line = one_error(capsys.readouterr().err)
    assert rc == 1 and "fitted.json: No space left on device" in line
    assert not (tmp_path / "results").exists()


# --- python -m pantojax --------------------------------------------------------------------


def test_simulate_plot_with_an_unsupported_type_writes_nothing(tmp_path, capsys):
    """ValueError after run.csv was written, so a rerun was then refused."""
    out, plot = tmp_path / "run.csv", tmp_path / "run.txt"
    refused(capsys, pj_main, ["simulate", "--freq", "6", "--duration", "0.5", "--out", out,
                              "--plot", plot], "--plot", "unsupported file type", "'.txt'",
            roots=[tmp_path])


@pytest.mark.parametrize(
    "argv, causes",
    [
        (["static", "--plot", "{d}/curve"], ["--plot", "no extension"]),
        (["static", "--plot", "{d}/curve.jpg"], ["--plot", "'.jpg'"]),
        (["linear", "--heights", "2", "--plot", "{d}"], ["--plot", "unsupported"]),
        (["static", "--plot", "{d}/no/such/folder/a.png"], ["--plot", "does not exist"]),
        (["static", "--plot", UNWRITABLE + ".png"], ["--plot", "cannot write in folder"]),
        (["simulate", "--freq", "6", "--out", "{d}"], ["--out", "is a folder"]),
        (["simulate", "--freq", "6", "--out", UNWRITABLE + ".csv"], ["--out", "cannot write"]),
        (["study", "grid", "--freq", "6", "--out", "{d}/file.txt"], ["--out",
                                                                      "exists and is not a"]),
        (["study", "grid", "--freq", "6", "--out", "{d}/file.txt/sub"], ["--out", "is a file"]),
        (["study", "grid", "--freq", "6", "--out", UNWRITABLE], ["--out", "cannot write"]),
    ],
)
def test_model_command_output_paths(tmp_path, capsys, argv, causes):
    (tmp_path / "file.txt").write_text("mine")
    argv = [a.replace("{d}", str(tmp_path)) for a in argv]
    refused(capsys, pj_main, argv, *causes, roots=[tmp_path])
    assert (tmp_path / "file.txt").read_text() == "mine"


def test_diagnose_output_paths(tiny, tmp_path, capsys):
    f = tmp_path / "file.txt"
    f.write_text("mine")
    refused(capsys, fit_main, ["diagnose", "--config", _cfg(tiny, tmp_path), "--out", f],
            "--out", "not a folder", roots=[tmp_path])
    refused(capsys, fit_main, ["diagnose", "--config", _cfg(tiny, tmp_path, output=str(f))],
            "fit.output", roots=[tmp_path])


# --- atomic writes -------------------------------------------------------------------------


def test_a_failed_atomic_write_leaves_the_old_file_and_no_temporary(tmp_path):
    p = tmp_path / "fitted.json"
    p.write_text("old")
    with pytest.raises(RuntimeError), atomic_target(p) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed half way")
    assert p.read_text() == "old" and sorted(x.name for x in tmp_path.iterdir()) == [p.name]
    atomic_write(p, "new")
    assert p.read_text() == "new" and len(list(tmp_path.iterdir())) == 1
