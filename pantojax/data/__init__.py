"""Trace datasets (format `pantojax-traces/1`): read, checked and written at the edge.

Everything a fit consumes passes through here once, so a bad file is stopped with one message
that names the file, the line or field, the value and what was expected, before any model or
solver sees a NaN. Plain numpy is used on purpose: loading data should not need JAX.

Modules: `_types` (`Run`, `Dataset`, the format's constants), `_csv` (one run's trace CSV,
read and written), `_read` (`load_dataset`: the manifest and every run), `_write`
(`write_dataset`, `append_run`), `_wpd` (WebPlotDigitizer exports -> a `Run`).
"""

from ._csv import read_ram_trace as read_ram_trace
from ._csv import read_trace_csv as read_trace_csv
from ._csv import write_trace_csv as write_trace_csv
from ._read import load_dataset as load_dataset
from ._types import FORMAT as FORMAT
from ._types import MAX_DISPLACEMENT_M as MAX_DISPLACEMENT_M
from ._types import OPTIONAL_CHANNELS as OPTIONAL_CHANNELS
from ._types import REQUIRED_CHANNELS as REQUIRED_CHANNELS
from ._types import Dataset as Dataset
from ._types import Run as Run
from ._wpd import import_webplotdigitizer as import_webplotdigitizer
from ._wpd import import_webplotdigitizer_multi as import_webplotdigitizer_multi
from ._write import append_run as append_run
from ._write import write_dataset as write_dataset

# The public API (what the API reference documents): every name imported above.
__all__ = [
    "read_ram_trace",
    "read_trace_csv",
    "write_trace_csv",
    "load_dataset",
    "FORMAT",
    "MAX_DISPLACEMENT_M",
    "OPTIONAL_CHANNELS",
    "REQUIRED_CHANNELS",
    "Dataset",
    "Run",
    "import_webplotdigitizer",
    "import_webplotdigitizer_multi",
    "append_run",
    "write_dataset",
]
