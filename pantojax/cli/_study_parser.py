"""The parsers of `python -m pantojax study`: options the studies share, written once,
and one builder per study."""

import argparse

from ._parser import Parser, add_common


def common_options(
    p,
    *,
    duration,
    settle,
    sample_rate,
    contacts=("wire", "spring", "rig"),
    contact="wire",
    out_help="write results (CSV, JSON, figures) into this folder",
):
    from ..studies import WIRE_DAMPING, WIRE_STIFFNESS

    add_common(p)
    p.add_argument("--out", metavar="DIR", help=out_help)
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="let --out / --plot write into an existing folder or over a file",
    )
    p.add_argument("--height", type=float, help="operating height, m (default: the config's)")
    p.add_argument(
        "--duration",
        type=float,
        default=duration,
        help="seconds simulated from rest (default: %(default)s)",
    )
    p.add_argument(
        "--settle",
        type=float,
        default=settle,
        help="metrics use t >= settle, s (default: %(default)s)",
    )
    p.add_argument(
        "--sample-rate",
        type=float,
        default=sample_rate,
        help="samples per second the metrics see (default: %(default)s)",
    )
    p.add_argument(
        "--contact",
        choices=contacts,
        default=contact,
        help="wire: one-sided moving wire; spring: two-sided spring; rig: the "
        "test rig's ram (default: %(default)s)",
    )
    p.add_argument(
        "--stiffness",
        type=float,
        default=WIRE_STIFFNESS,
        help="wire / spring contact stiffness, N/m (default: %(default)g)",
    )
    p.add_argument(
        "--damping",
        type=float,
        default=WIRE_DAMPING,
        help="wire / spring contact damping, N s/m (default: %(default)g)",
    )
    p.add_argument(
        "--fixed-preten",
        action="store_true",
        help="keep PRETEN as it is when a parameter changes (default: re-solve "
        "it for the config's calibrate_uplift, if the config has one)",
    )


def batch_option(p):
    p.add_argument(
        "--batch",
        choices=("vmap", "map"),
        default="vmap",
        help="inside a chunk: vmap (lockstep, for accelerators) or map (one point after "
        "another, often faster on a CPU) (default: %(default)s)",
    )


def cluster_option(p, what: str = "the chunks"):
    """--cluster SPEC and --cluster-timeout S: `what` runs as tasks on a Dask cluster."""
    p.add_argument(
        "--cluster",
        metavar="SPEC",
        help=f"run {what} as tasks on a Dask cluster: local (one worker process per "
        "core, started and closed by the command), local:N, or a running scheduler's "
        "address tcp://HOST:PORT (needs the cluster extra: pip install "
        '"pantojax[cluster]"); results identical to the run without it',
    )
    p.add_argument(
        "--cluster-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="seconds to wait for the scheduler and its first worker (default: %(default)s)",
    )


def solver_option_args(p):
    p.add_argument("--rtol", type=float, default=1e-6, help="solver rtol (default: %(default)g)")
    p.add_argument("--atol", type=float, default=1e-9, help="solver atol (default: %(default)g)")
    p.add_argument(
        "--max-steps", type=int, default=400_000, help="solver steps per run (default: %(default)s)"
    )


def build(p: argparse.ArgumentParser) -> None:
    """The `study` command's sub-commands, one builder each."""
    sub = p.add_subparsers(dest="study", metavar="STUDY", parser_class=Parser)
    p.set_defaults(_parser=p)
    _grid(sub)
    _chapter2(sub)
    _sensitivity(sub)
    _scale(sub)


def _grid(sub) -> None:
    """study grid: parameters x frequency x amplitude."""
    g = sub.add_parser(
        "grid",
        help="parameters x frequency x amplitude, metrics per point",
        description="A grid over parameter leaves (config keys) x frequency x "
        "amplitude, solved in fixed-size vmapped chunks; one row "
        "of metrics per point.",
    )
    common_options(g, duration=5.0, settle=1.0, sample_rate=500.0)
    g.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="a parameter and its values, e.g. head.B_hc=0,10,20 (repeatable; "
        "keys: config section.key, or wire.stiffness, wire.damping, "
        "operating.height)",
    )
    g.add_argument("--freq", default="1,3,5", help="frequencies, Hz (default: %(default)s)")
    g.add_argument("--amplitude", default="0.01", help="amplitudes, m (default: %(default)s)")
    g.add_argument(
        "--suspension",
        choices=("stops", "linear"),
        default="stops",
        help="the stop law (3.1) or the linear K_h spring at the same preload",
    )
    g.add_argument(
        "--chunk-size",
        type=int,
        default=32,
        help="points per compiled vmapped solve (default: %(default)s)",
    )
    batch_option(g)
    cluster_option(g)
    solver_option_args(g)


def _chapter2(sub) -> None:
    """study chapter2: the thesis's Chapter 2 studies."""
    c = sub.add_parser(
        "chapter2",
        help="the thesis's Chapter 2 studies (Figs. 2.10-2.23)",
        description="Nonlinear against linear model (Figs. 2.10-2.15), stops "
        "against a linear suspension (2.16-2.17), Coulomb friction "
        "(2.18-2.21), all baseline nonlinearities (2.22-2.23); "
        "tables, figures and the thesis's claims checked.",
    )
    add_common(c)
    c.add_argument(
        "--out",
        metavar="DIR",
        help="write figures, tables (CSV) and chapter2.json into this folder",
    )
    c.add_argument(
        "--overwrite",
        action="store_true",
        help="let --out write into an existing, non-empty folder",
    )
    from ..studies import Chapter2Settings

    d = Chapter2Settings()
    c.add_argument(
        "--stiffness",
        type=float,
        default=d.stiffness,
        help="wire contact stiffness, N/m (default: %(default)g)",
    )
    c.add_argument(
        "--damping",
        type=float,
        default=d.damping,
        help="wire contact damping, N s/m (default: %(default)g)",
    )
    c.add_argument(
        "--duration",
        type=float,
        default=d.duration,
        help="seconds simulated (default: %(default)s)",
    )
    c.add_argument(
        "--window",
        type=float,
        default=d.window,
        help="seconds of head trajectory the linear-model comparison uses (default: %(default)s)",
    )


def _sensitivity(sub) -> None:
    """study sensitivity: elasticities by jacfwd."""
    s = sub.add_parser(
        "sensitivity",
        help="elasticities over a frequency sweep (jacfwd)",
        description="Elasticities d ln(metric) / d ln(parameter) of the RMS "
        "contact-force variation, a smoothed loss-of-contact "
        "fraction, the smoothed peak frame amplitude and peak "
        "head-suspension force, for every physical parameter, by "
        "forward-mode autodiff through the solve.",
    )
    common_options(
        s,
        duration=4.0,
        settle=2.0,
        sample_rate=500.0,
        contacts=("spring", "rig", "wire"),
        contact="spring",
    )
    s.add_argument(
        "--freq", default="1,2,3,4,5,6,7,8,9,10", help="frequencies, Hz (default: %(default)s)"
    )
    s.add_argument(
        "--amplitude", type=float, default=0.01, help="amplitude, m (default: %(default)s)"
    )
    s.add_argument(
        "--params",
        help="comma-separated config keys (default: every physical "
        "parameter of frame, head and rig)",
    )
    s.add_argument(
        "--force-width",
        type=float,
        default=5.0,
        help="width of the smoothed loss-of-contact step, N (default: %(default)s)",
    )
    s.add_argument(
        "--top", type=int, default=8, help="parameters shown per metric (default: %(default)s)"
    )
    s.add_argument(
        "--chunk-size",
        type=int,
        default=10,
        help="frequencies per compiled call (default: %(default)s)",
    )
    solver_option_args(s)


def _scale(sub) -> None:
    """study scale: many random parameter sets, timed."""
    k = sub.add_parser(
        "scale",
        help="N random parameter sets x 17 frequencies, timed",
        description="N random parameter sets (K_h, B_h, B_hc, BRKWY, m_h, "
        "B_b, B_bc log-uniform within +-20 %) x 17 frequencies "
        "(1-9 Hz) in one chunked, vmapped call; prints the time "
        "and the process's peak memory.",
    )
    common_options(k, duration=3.0, settle=1.0, sample_rate=500.0)
    k.add_argument("--n", type=int, default=50, help="parameter sets (default: %(default)s)")
    k.add_argument("--freq", help="frequencies, Hz (default: 1 to 9 in 0.5 Hz steps)")
    k.add_argument(
        "--amplitude", type=float, default=0.005, help="amplitude, m (default: %(default)s)"
    )
    k.add_argument(
        "--spread",
        type=float,
        default=0.2,
        help="relative spread of the parameters (default: %(default)s)",
    )
    k.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    k.add_argument(
        "--chunk-size",
        type=int,
        default=64,
        help="points per compiled vmapped solve (default: %(default)s)",
    )
    batch_option(k)
    cluster_option(k)
    solver_option_args(k)
