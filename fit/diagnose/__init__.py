"""The sim-to-real gap diagnosis (`python -m fit diagnose`, docs/diagnose.md), one module per
stage:

- `options`: the thresholds and switches (`diagnose:` section of the config);
- `stats`: small statistics (chi-square quantile, Ljung-Box, excitation frequency);
- `windows`: window sets stacked, trimmed and cut for the diagnosis;
- `baseline`: the configured fit or a `fitted.json` read back;
- `noise_model`: the noise floor (sensor noise, ram noise through the model), whitening,
  mains lines and drift;
- `where`: the gap by run, channel, harmonic and phase of the cycle;
- `score`: the score (Lagrange-multiplier) test of every catalogue column, ranking;
- `refit`: refits of the leading candidates, judged on held-out runs;
- `verdict`: sequential selection and the verdict (`decide`);
- `pruning`: the chosen effects each refitted out of the final model, the redundant left out;
- `effects`, `effect_models`: the candidates (catalogue) and their Effect Modules;
- `alias`: twins of a refitted candidate, aliases of a chosen effect;
- `starts`: several starting points for a refit (the true stop's);
- `diagnosis`: the whole pipeline, to a JSON document;
- `api`, `result`: `diagnose(config, ...) -> Diagnosis`, whose `to_json` is diagnosis.json;
- `report`, `figures`, `command`: report.md, the figures and the command line.
"""

from .api import DiagnoseInputs as DiagnoseInputs
from .api import diagnose as diagnose
from .baseline import fitted_values as fitted_values
from .options import DEFAULTS as DEFAULTS
from .options import DiagnoseOptions as DiagnoseOptions
from .options import parse_options as parse_options
from .result import Diagnosis as Diagnosis
from .verdict import decide as decide
