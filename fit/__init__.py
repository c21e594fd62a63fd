"""fit: identification of the BS129 model from recorded traces (`python -m fit`), usable as a
library:

    import fit
    result = fit.fit("bs129.yaml")              # FitResult
    result.values["K_h"], result.to_json()      # the fitted.json document
    diag = fit.diagnose("bs129.yaml")           # Diagnosis; diag.verdict, diag.to_json()

The diagnosis's stages are the modules of `fit.diagnose` (import them as
`from fit.diagnose.verdict import decide`; the name `fit.diagnose` itself is the function).
"""

# pantojax first: its runtime choices (one BLAS thread, the XLA devices) must precede
# numpy's and JAX's start (pantojax/_runtime.py)
import pantojax  # noqa: F401, I001

from ._fitting import FitInputs as FitInputs
from ._fitting import fit as fit
from ._result import FitResult as FitResult
from ._result import ParameterEstimate as ParameterEstimate
from .diagnose.api import DiagnoseInputs as DiagnoseInputs
from .diagnose.api import diagnose as diagnose
from .diagnose.result import Diagnosis as Diagnosis

__all__ = [
    "DiagnoseInputs",
    "Diagnosis",
    "FitInputs",
    "FitResult",
    "ParameterEstimate",
    "diagnose",
    "fit",
]
