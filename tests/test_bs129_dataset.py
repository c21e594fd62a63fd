"""The shipped synthetic BS129 datasets and the script that rebuilds them from a seed.

`datasets/bs129-sweep/` and `datasets/bs129-mini/` are made by
`scripts/make_bs129_sweep.py` from the bench model in `scripts/bench_model.py`. Their
`truth.yaml` is read here only to compare with the manifest: no fitting code reads it.
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from pantojax import load_dataset, model_leaf, parse_config

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "make_bs129_sweep.py"
SWEEP = ROOT / "datasets" / "bs129-sweep"
MINI = ROOT / "datasets" / "bs129-mini"
THESIS = {"head.K_h": 9580.0, "head.B_h": 300.0, "head.BRKWY": 260.0}
CHANNELS = ("ram_m", "head_rel_m", "frame_m")


def _truth(root: Path) -> dict:
    return yaml.safe_load((root / "truth.yaml").read_text())


@pytest.mark.parametrize("root", [SWEEP, MINI], ids=["sweep", "mini"])
def test_loads_marked_synthetic_with_provenance(root):
    ds = load_dataset(root)
    assert ds.synthetic is True
    assert "scripts/make_bs129_sweep.py" in ds.provenance
    assert "not measured" in ds.provenance
    assert ds.operating_height_m == 2.0
    for run in ds.runs:
        for name in CHANNELS:
            values = run.channel(name)
            assert np.all(np.isfinite(values)), (run.id, name)
        assert run.actual_frequency_hz is not None
        assert 0.04 < abs(run.actual_frequency_hz - run.frequency_hz) < 0.21
        assert run.amplitude_m is not None and 0.001 <= run.amplitude_m <= 0.005


def test_sweep_covers_the_thesis_sweep():
    ds = load_dataset(SWEEP)
    assert len(ds.runs) >= 15
    assert min(ds.frequencies) >= 1.0 and max(ds.frequencies) <= 20.0
    assert len(ds.frequencies) == len(ds.runs)
    for run in ds.runs:
        assert run.sample_rate_hz >= 500.0 - 1e-9
        assert run.duration_s == pytest.approx(20.0, abs=1e-9)
        assert run.t_s[0] == 0.0
        # the runs start mid-motion (after a lead-in), not at rest
        assert np.ptp(run.channel("frame_m")[:50]) > 1e-4
    size = sum(f.stat().st_size for f in SWEEP.iterdir() if f.is_file())
    assert size < 7e6


def test_mini_is_small():
    ds = load_dataset(MINI)
    assert 3 <= len(ds.runs) <= 4
    for run in ds.runs:
        assert 250.0 - 1e-9 <= run.sample_rate_hz <= 500.0 + 1e-9
        assert run.duration_s == pytest.approx(4.0, abs=1e-9)


@pytest.mark.parametrize("root", [SWEEP, MINI], ids=["sweep", "mini"])
def test_truth_beside_the_data_agrees_with_the_manifest(root):
    truth = _truth(root)
    ds = load_dataset(root)
    assert truth["dataset"] == ds.name
    targets = truth["fit_targets"]
    assert set(targets) == {"head.K_h", "head.B_h", "head.BRKWY", "rig.K_f", "rig.m_red"}
    for key, thesis in THESIS.items():
        value = targets[key]["value"]
        assert value != thesis and abs(value / thesis - 1.0) <= 0.15, key
    assert 0.5 < targets["rig.m_red"]["value"] < 13.1  # below the whole head mass
    assert targets["rig.K_f"]["value"] > 0
    # the lumped truth is a complete config, and agrees with the targets
    model = parse_config(truth["config"], "truth.yaml").model
    for key, entry in targets.items():
        assert float(model_leaf(model, key)) == entry["value"], key
    by_id = {r["id"]: r for r in truth["runs"]}
    for run in ds.runs:
        assert by_id[run.id]["actual_frequency_hz"] == run.actual_frequency_hz
        assert by_id[run.id]["amplitude_m"] == run.amplitude_m
    assert f"--seed {truth['seed']}" in ds.provenance


@pytest.mark.slow
@pytest.mark.parametrize("root", [SWEEP, MINI], ids=["sweep", "mini"])
def test_rebuild_from_seed_is_byte_identical(root, tmp_path):
    """Same seed, same bytes (on one platform and set of library versions)."""
    seed = _truth(root)["seed"]
    out = tmp_path / root.name
    cmd = [sys.executable, str(SCRIPT), "--seed", str(seed), "--out", str(out)]
    if root == MINI:
        cmd.append("--mini")
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert done.returncode == 0, done.stderr
    shipped = sorted(p.name for p in root.iterdir() if p.is_file())
    rebuilt = sorted(p.name for p in out.iterdir() if p.is_file())
    assert rebuilt == shipped
    for name in shipped:
        assert (out / name).read_bytes() == (root / name).read_bytes(), name


def test_script_refuses_to_overwrite_without_asking(tmp_path):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--mini", "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=900,
    )
    assert done.returncode == 2
    assert "overwrite" in done.stderr
    assert (out / "keep.txt").read_text() == "mine"
