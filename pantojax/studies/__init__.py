"""Vmapped studies: grids over parameters x frequency x amplitude, the linear 2-mass model
driven like the nonlinear one, the Chapter 2 reproductions, gradient sensitivities and a
timed scale study.

A study point is (parameter values, frequency, amplitude). Points are solved in fixed-size
chunks (`_points`): each chunk is one vmapped, jit-compiled diffrax solve that returns only
the metrics (and, if asked, a few traces), so memory stays bounded by the chunk size and a
study of any length compiles once (the last chunk is padded by repeating its last point).

Modules: `_varied` (the keys a study may vary), `_points` (one point, its metrics, a chunk),
`_results` (`StudyResult`), `_run` (`run_points`, `run_study`, `run_grid`), `_linear` (the
2-mass model under the same load), `_sensitivity` (elasticities by jacfwd), `_chapter2` (the
thesis's Chapter 2 studies), `_claims` (each of its claims checked), `_plots` (figures),
`_scale` (many random parameter sets, timed), `_write` (results into a folder), `_cluster`
(the chunks as tasks on a Dask cluster: `cluster`, the optional `cluster` extra).
"""

from ._chapter2 import Chapter2Result as Chapter2Result
from ._chapter2 import Chapter2Settings as Chapter2Settings
from ._chapter2 import chapter2 as chapter2
from ._claims import ADEQUATE_NRMS as ADEQUATE_NRMS
from ._cluster import ChunkError as ChunkError
from ._cluster import ClusterExecutor as ClusterExecutor
from ._cluster import cluster as cluster
from ._compiles import trace_counts as trace_counts
from ._linear import LinearField as LinearField
from ._linear import linear_runs as linear_runs
from ._linear import nrms as nrms
from ._plots import plot_chapter2 as plot_chapter2
from ._plots import plot_grid as plot_grid
from ._plots import plot_sensitivity as plot_sensitivity
from ._points import METRICS as METRICS
from ._points import SUSPENSIONS as SUSPENSIONS
from ._points import TRACE_CHANNELS as TRACE_CHANNELS
from ._points import WIRE_DAMPING as WIRE_DAMPING
from ._points import WIRE_STIFFNESS as WIRE_STIFFNESS
from ._points import sharp_metrics as sharp_metrics
from ._results import StudyResult as StudyResult
from ._run import grid_points as grid_points
from ._run import run_grid as run_grid
from ._run import run_points as run_points
from ._run import run_study as run_study
from ._scale import SCALE_FREQUENCIES as SCALE_FREQUENCIES
from ._scale import SCALE_KEYS as SCALE_KEYS
from ._scale import cpu_seconds as cpu_seconds
from ._scale import peak_rss_mb as peak_rss_mb
from ._scale import random_parameter_sets as random_parameter_sets
from ._scale import scale_study as scale_study
from ._sensitivity import SENSITIVITY_CONTACTS as SENSITIVITY_CONTACTS
from ._sensitivity import SENSITIVITY_METRICS as SENSITIVITY_METRICS
from ._sensitivity import SensitivityResult as SensitivityResult
from ._sensitivity import physical_keys as physical_keys
from ._sensitivity import sensitivities as sensitivities
from ._sensitivity import smooth_metrics as smooth_metrics
from ._varied import LOAD_KEYS as LOAD_KEYS
from ._varied import check_keys as check_keys
from ._varied import get_value as get_value
from ._varied import set_value as set_value
from ._varied import study_keys as study_keys
from ._write import write_chapter2 as write_chapter2
from ._write import write_grid as write_grid
from ._write import write_rows as write_rows
from ._write import write_scale as write_scale
from ._write import write_sensitivity as write_sensitivity

# The public API (what the API reference documents): every name imported above.
__all__ = [
    "Chapter2Result",
    "Chapter2Settings",
    "chapter2",
    "ADEQUATE_NRMS",
    "ChunkError",
    "ClusterExecutor",
    "cluster",
    "trace_counts",
    "LinearField",
    "linear_runs",
    "nrms",
    "plot_chapter2",
    "plot_grid",
    "plot_sensitivity",
    "METRICS",
    "SUSPENSIONS",
    "TRACE_CHANNELS",
    "WIRE_DAMPING",
    "WIRE_STIFFNESS",
    "sharp_metrics",
    "StudyResult",
    "grid_points",
    "run_grid",
    "run_points",
    "run_study",
    "SCALE_FREQUENCIES",
    "SCALE_KEYS",
    "cpu_seconds",
    "peak_rss_mb",
    "random_parameter_sets",
    "scale_study",
    "SENSITIVITY_CONTACTS",
    "SENSITIVITY_METRICS",
    "SensitivityResult",
    "physical_keys",
    "sensitivities",
    "smooth_metrics",
    "LOAD_KEYS",
    "check_keys",
    "get_value",
    "set_value",
    "study_keys",
    "write_chapter2",
    "write_grid",
    "write_rows",
    "write_scale",
    "write_sensitivity",
]
