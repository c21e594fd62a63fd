"""The withheld-effect benchmark's cases (data only): what each plants, its seed, and which
catalogue candidates a correct diagnosis names."""

from __future__ import annotations

SINGLES = {  # catalogued effects, several magnitudes (units: kg, kg, m, N s/m, N, N m, s, 1, s)
    "link_mode": (0.3, 1.0, 3.0),
    "head_mode": (0.1, 0.3, 1.0),
    "stop_element": (3e-4, 1e-4),
    "impact_damping": (100.0, 400.0, 1500.0),
    "head_friction": (3.0, 8.0, 20.0),
    "frame_friction": (0.5, 2.0, 6.0),
    "ram_delay": (3e-4, 1e-3, 3e-3),
    "time_base": (1e-4, 3e-4, 1e-3),
    "sensor_lag_frame": (1e-3, 3e-3),
    "sensor_lag_head": (1e-3, 3e-3),
}
FLEX = {"bar_flex": (60.0, 35.0)}  # Hz: the 4 kg bar's link spring on a fixed frame top
STOPS = ((2e6, 1e-4), (2e6, 3e-5), (6e6, 1e-4), (6e6, 3e-5))  # (N/m, m): 10-30 x K_hstf
LAG_BOTH = (2e-3, 4e-3)  # s, the same lag on both response sensors
MEDIUM = {
    "link_mode": 1.0, "head_mode": 0.3, "stop_element": 1e-4, "impact_damping": 400.0,
    "head_friction": 8.0, "frame_friction": 2.0, "ram_delay": 1e-3, "time_base": 3e-4,
    "sensor_lag_frame": 3e-3, "sensor_lag_head": 3e-3,
}  # fmt: skip
PAIRS = (
    ("head_friction", "impact_damping"), ("link_mode", "ram_delay"),
    ("frame_friction", "sensor_lag_head"), ("head_mode", "frame_friction"),
    ("stop_element", "head_friction"), ("ram_delay", "sensor_lag_frame"),
    ("link_mode", "head_friction"), ("impact_damping", "sensor_lag_frame"),
    ("head_mode", "ram_delay"), ("time_base", "frame_friction"),
    ("link_mode", "stop_element"), ("impact_damping", "time_base"),
)  # fmt: skip
ARTEFACTS = (
    dict(aa_hz=50.0, bits=12, pickup_m=2e-5, pickup_hz=50.0, drift_m=3e-5),
    dict(aa_hz=83.0, bits=10, pickup_m=4e-5, pickup_hz=60.0, drift_m=0.0),
    dict(aa_hz=62.5, bits=14, pickup_m=1e-5, pickup_hz=60.0, drift_m=5e-5),
    dict(aa_hz=70.0, bits=12, pickup_m=0.0, pickup_hz=50.0, drift_m=2e-5),
)
# sensors' zeros off the rig's rest, m per channel (fit/_offsets.py is tested by them)
ZEROS = (
    dict(zero_m={"frame_m": 2e-4, "head_rel_m": -1e-4}),
    dict(zero_m={"frame_m": -1.2e-4, "head_rel_m": 6e-5}, aa_hz=70.0, bits=12),
)
# a catalogued effect recorded through one of the recorders above (effect, recorder
# index; "z0": the first of the zeros below)
RECORDED = (
    ("head_friction", 0), ("impact_damping", 1), ("link_mode", 2), ("stop_element", 3),
    ("link_mode", "z0"),
)
HEIGHTS = (1.3, 2.6)
OUTSIDE = {
    "air_drag": (300.0, 1500.0),  # N s^2/m^2
    "frame_hardening": (3e7, 1.5e8),  # N/m^3
    "ram_backlash": (5e-5, 2e-4),  # m
}
# which catalogue names a correct diagnosis gives for a planted kind (any one of a tuple)
EXPECT = {k: (k,) for k in SINGLES} | {
    # friction that sticks (rigsim's is a Dahl law): the smoothed sign or the sticking law
    "head_friction": ("head_friction", "head_stiction"),
    "frame_friction": ("frame_friction", "frame_stiction"),
    "bar_flex": ("bar_flex",),
    "stop_stiff": ("stop_element", "stop_stiff", "true_stop"),
    "stop_element": ("stop_element", "stop_stiff", "true_stop"),
    # one candidate for the common lag, or the two sensors' lags together ("a+b": both)
    "sensor_lag_both": ("sensor_lag_both", "sensor_lag_frame+sensor_lag_head"),
}


def _name(kind, value):
    if isinstance(value, tuple):
        return f"{kind}-" + "-".join(f"{v:g}" for v in value)
    return f"{kind}-{value:g}"


def cases(*, quick=False, nulls=None, seed_offset=0) -> list[dict]:
    """Every case (group, name, effects, seed, and height / ram noise / recorder)."""
    out = []

    def add(group, name, effects, **kw):
        out.append(dict(group=group, name=name, effects=list(effects), seed=1000 + len(out), **kw))

    if quick:
        for kind, i in (("link_mode", 2), ("impact_damping", 1), ("head_friction", 2),
                        ("ram_delay", 1)):  # fmt: skip
            v = SINGLES[kind][i]
            add("single", _name(kind, v), [(kind, v)])
        add("flex", _name("bar_flex", 35.0), [("bar_flex", 35.0)])
        add("stop", _name("stop_stiff", STOPS[1]), [("stop_stiff", STOPS[1])])
        add("pair", "head_friction+impact_damping",
            [("head_friction", 8.0), ("impact_damping", 400.0)])  # fmt: skip
        add("lag_both", _name("sensor_lag_both", 4e-3), [("sensor_lag_both", 4e-3)])
        add("artefact", "artefact-0", [], recorder=ARTEFACTS[0])
        add("height", "null-h2.6", [], height=2.6)
        add("outside", _name("air_drag", 1500.0), [("air_drag", 1500.0)])
        n_null = 2 if nulls is None else nulls
    else:
        for kind, vals in (SINGLES | FLEX).items():
            for v in vals:
                add("flex" if kind in FLEX else "single", _name(kind, v), [(kind, v)])
        for v in STOPS:
            add("stop", _name("stop_stiff", v), [("stop_stiff", v)])
        for v in LAG_BOTH:
            add("lag_both", _name("sensor_lag_both", v), [("sensor_lag_both", v)])
        for a, b in PAIRS:
            add("pair", f"{a}+{b}", [(a, MEDIUM[a]), (b, MEDIUM[b])])
        for i, rec in enumerate(ARTEFACTS):
            add("artefact", f"artefact-{i}", [], recorder=rec)
        for h in HEIGHTS:
            add("height", f"null-h{h:g}", [], height=h)
            for kind in ("head_friction", "link_mode"):
                add("height", f"{_name(kind, MEDIUM[kind])}-h{h:g}", [(kind, MEDIUM[kind])],
                    height=h)  # fmt: skip
        for kind, vals in OUTSIDE.items():
            for v in vals:
                add("outside", _name(kind, v), [(kind, v)])
        n_null = 6 if nulls is None else nulls
        # a sensor zeroed off the rig's rest (a constant in every run), alone and behind
        # a recorder; seeds after every other case's, so theirs stay as they were
        for i, rec in enumerate(ZEROS):
            out.append(dict(group="artefact", name=f"zero-{i}", effects=[],
                            seed=6000 + i, recorder=rec))  # fmt: skip
        # a physical effect behind a recorder's artefacts (seeds after all the others')
        for i, (kind, r) in enumerate(RECORDED):
            rec = ZEROS[int(r[1:])] if isinstance(r, str) else ARTEFACTS[r]
            out.append(dict(group="recorded", name=f"{_name(kind, MEDIUM[kind])}-rec{r}",
                            effects=[(kind, MEDIUM[kind])], seed=6100 + i,
                            recorder=rec))  # fmt: skip
    for j in range(n_null):  # ram noise 5 and 10 um, alternately
        noise = 5e-6 if j % 2 == 0 else 1e-5
        out.append(dict(group="null", name=f"null-{j}-ram{noise * 1e6:g}um", effects=[],
                        seed=5000 + j, ram_noise_m=noise))  # fmt: skip
    for c in out:
        c["seed"] += seed_offset
    return out


def expected(case) -> list[tuple]:
    """One tuple of acceptable catalogue names per planted catalogued effect ([] for a
    null, artefact-only or out-of-catalogue case); "a+b" asks for both a and b."""
    if case["group"] == "outside":
        return []
    return [EXPECT[kind] for kind, _ in case["effects"]]
