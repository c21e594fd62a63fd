"""The withheld-effect benchmark's bookkeeping (benchmarks/diagnose.py): what counts as
found, spurious, a false alarm, and the baseline bias."""

import numpy as np
import pytest

from benchmarks import diagnose as B
from benchmarks.rigsim import cases, expected


def _r(name, group, effects, named, verdict, D=5.0, each=None, **kw):
    c = dict(name=name, group=group, effects=effects)
    return dict(c, expected=expected(c), status="ok", named=named, verdict=verdict,
                top1=(named or ["head_mode"])[0], detectability=D,
                detectability_each=each or {}, ram_noise_m=kw.pop("noise", 1e-5), **kw)  # fmt: skip


def test_named_prefers_the_effects_list():
    assert B.named({"chosen": ["a"], "effects": [{"effect": "a"}, {"effect": "b"}]}) == ["a", "b"]
    assert B.named({"chosen": ["a"]}) == ["a"]
    assert B.named({"chosen": []}) == []


def test_expected_names():
    lag = _r("l", "lag_both", [("sensor_lag_both", 2e-3)], ["sensor_lag_head"], "unexplained")
    assert not B._found(lag, lag["expected"][0])
    lag["named"] = ["sensor_lag_head", "sensor_lag_frame"]
    assert B._found(lag, lag["expected"][0])
    lag["named"] = ["sensor_lag_both"]
    assert B._found(lag, lag["expected"][0])
    assert expected(dict(group="outside", effects=[("air_drag", 300.0)])) == []
    assert "stop_element" in expected(dict(group="stop", effects=[("stop_stiff", (2e6, 1e-4))]))[0]


def test_summary_counts():
    truth = {"Kh": 100.0, "Bh": 1.0, "brkwy": 1.0, "Kf": 1.0, "m_red": 1.0}
    res = [
        _r("a", "single", [("link_mode", 3.0)], ["link_mode"], "explained"),
        _r("b", "single", [("head_mode", 1.0)], ["head_mode", "ram_delay"], "explained"),
        _r("c", "single", [("ram_delay", 1e-3)], ["time_base"], "explained"),
        _r("d", "single", [("ram_delay", 1e-3)], ["sensor_lag_both"], "explained",
           aliases={"sensor_lag_both": ["ram_delay"]}),
        _r(
            "p",
            "pair",
            [("link_mode", 1.0), ("ram_delay", 1e-3)],
            ["ram_delay", "link_mode"],
            "explained",
            each={"link_mode": 4.0, "ram_delay": 6.0},
        ),  # fmt: skip
        _r("n1", "null", [], [], "no_significant_gap", baseline={"K_h": 101.0}, noise=5e-6),
        _r("n2", "null", [], ["head_mode"], "unexplained", baseline={"K_h": 103.0}, noise=5e-6),
        _r("o", "outside", [("air_drag", 300.0)], [], "unexplained"),
        dict(name="x", group="single", effects=[], status="traceback", error="Traceback\nBoom"),
    ]
    s = B.summarise(res, truth)
    assert "tracebacks 1" in s
    # head_mode with an extra still names it first; so does a stand-in aliased to it
    assert "named first 3/4 (75 %)" in s
    # ram_delay extra; time_base wrong; the aliased stand-in is the planted effect found
    assert "spurious extra effect named: 2/4" in s
    assert "both found 1/1" in s
    assert "physical attributions 1" in s and "false alarms 1/2" in s
    assert "unexplained 1/1" in s
    mean, sd = 102.0, np.std([101.0, 103.0], ddof=1)
    assert f"K_h {(mean - 100.0) / sd:+.2f}" in s


def test_quick_cases_cover_every_group():
    groups = {c["group"] for c in cases(quick=True)}
    assert groups == {"single", "flex", "stop", "pair", "lag_both", "artefact", "height",
                      "outside", "null"}  # fmt: skip
    full = cases(nulls=4)
    assert len({c["name"] for c in full}) == len(full)
    assert sum(c["group"] == "pair" for c in full) >= 10
    assert {c.get("ram_noise_m") for c in full if c["group"] == "null"} == {5e-6, 1e-5}
    shifted = cases(nulls=4, seed_offset=100)
    assert all(a["seed"] + 100 == b["seed"] for a, b in zip(full, shifted))


def test_a_packed_case_unpacks_with_its_config_pointing_at_it(tmp_path):
    import yaml

    case = tmp_path / "made" / "c1"
    (case / "runs").mkdir(parents=True)
    (case / "runs" / "r1.csv").write_bytes(b"t_s,ram_m\n0.0,1e-3\n")
    (case / "dataset.yaml").write_text("name: c1\n")
    doc = {"head": {"K_h": {"value": 1.0}}, "fit": {"dataset": str(case), "windows": {}}}
    (case / "diagnose.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    files = B.pack(case)
    assert set(files) == {"runs/r1.csv", "dataset.yaml", "diagnose.yaml"}
    there = B.unpack(files, tmp_path / "worker" / "c1")
    assert (there / "runs" / "r1.csv").read_bytes() == b"t_s,ram_m\n0.0,1e-3\n"
    got = yaml.safe_load((there / "diagnose.yaml").read_text())
    assert got["fit"]["dataset"] == str(there.resolve())
    assert {k: v for k, v in got.items() if k != "fit"} == {"head": {"K_h": {"value": 1.0}}}


def test_cluster_without_dask_is_one_error_line(capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)
    rc = B.main(["--only", "null", "--nulls", "1", "--cluster", "local:2"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    assert err.startswith("error: --cluster: ") and "pantojax[cluster]" in err


@pytest.mark.slow
def test_a_true_stop_thirty_times_stiffer_is_named_alone(tmp_path):
    """rigsim's true stop (a penalty contact of 6e6 N/m, 30 x the config's K_hstf, onset over
    0.1 mm, with Hunt-Crossley contact damping): the baseline cannot represent it and runs
    K_h to its bound; the stop, refitted from the config's baseline values, is named alone
    and removes nearly all of the excess held-out power."""
    from benchmarks.rigsim import write_cases

    case = next(c for c in cases() if c["name"] == "stop_stiff-6e+06-0.0001")
    made = write_cases([case], tmp_path)[0]
    r = B.run_case(case, made["folder"])
    assert r["status"] == "ok", r.get("error")
    assert r["verdict"] == "explained" and r["named"] == ["stop_element"], r
    assert r["effects_list"][0]["share_of_excess"] >= 0.95, r
