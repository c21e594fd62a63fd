"""pantojax: a differentiable JAX model of the August Stemman BS129 pantograph.

float64 is switched on at import: the model is stiff and nonsmooth, and its parameters
span eight orders of magnitude.
"""

from ._runtime import prefer_classic_cpu_runtime, single_blas_thread, use_all_cores

prefer_classic_cpu_runtime()
single_blas_thread()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
use_all_cores(jax)

from ._config import Config as Config  # noqa: E402
from ._config import find_config as find_config  # noqa: E402
from ._config import load_config as load_config  # noqa: E402
from ._config import parse_config as parse_config  # noqa: E402
from ._errors import InputError as InputError  # noqa: E402
from ._errors import did_you_mean as did_you_mean  # noqa: E402
from ._frame import centripetal as centripetal  # noqa: E402
from ._frame import conservative_torque as conservative_torque  # noqa: E402
from ._frame import generalized_inertia as generalized_inertia  # noqa: E402
from ._frame import inertia_terms as inertia_terms  # noqa: E402
from ._frame import pivot_friction_torque as pivot_friction_torque  # noqa: E402
from ._geometry import control_bar_height as control_bar_height  # noqa: E402
from ._geometry import delta3 as delta3  # noqa: E402
from ._geometry import height_range as height_range  # noqa: E402
from ._geometry import theta1_from_height as theta1_from_height  # noqa: E402
from ._geometry import theta2 as theta2  # noqa: E402
from ._keys import config_value_names as config_value_names  # noqa: E402
from ._keys import key_check as key_check  # noqa: E402
from ._keys import leaf_getter as leaf_getter  # noqa: E402
from ._keys import model_leaf as model_leaf  # noqa: E402
from ._keys import set_leaf as set_leaf  # noqa: E402
from ._linear import LinearModel as LinearModel  # noqa: E402
from ._linear import frequency_response as frequency_response  # noqa: E402
from ._linear import linear_curve as linear_curve  # noqa: E402
from ._linear import linearise as linearise  # noqa: E402
from ._linear import state_space as state_space  # noqa: E402
from ._loads import RAM_STROKE_M as RAM_STROKE_M  # noqa: E402
from ._loads import ForceLoad as ForceLoad  # noqa: E402
from ._loads import RamLoad as RamLoad  # noqa: E402
from ._loads import Signal as Signal  # noqa: E402
from ._loads import Sine as Sine  # noqa: E402
from ._loads import SpringContact as SpringContact  # noqa: E402
from ._loads import Trace as Trace  # noqa: E402
from ._loads import WireLoad as WireLoad  # noqa: E402
from ._loads import make_load as make_load  # noqa: E402
from ._loads import rest_penetration as rest_penetration  # noqa: E402
from ._loads import trace as trace  # noqa: E402
from ._output import atomic_write as atomic_write  # noqa: E402
from ._output import check_output_dir as check_output_dir  # noqa: E402
from ._output import made_dirs as made_dirs  # noqa: E402
from ._output import remove_empty as remove_empty  # noqa: E402
from ._output import write_json as write_json  # noqa: E402
from ._parallel import can_spread as can_spread  # noqa: E402
from ._parallel import cpu_devices as cpu_devices  # noqa: E402
from ._parallel import map_spread as map_spread  # noqa: E402
from ._params import Frame as Frame  # noqa: E402
from ._params import Head as Head  # noqa: E402
from ._params import Pantograph as Pantograph  # noqa: E402
from ._params import Rig as Rig  # noqa: E402
from ._params import Smoothing as Smoothing  # noqa: E402
from ._params import as_float64 as as_float64  # noqa: E402
from ._rig import Effect as Effect  # noqa: E402
from ._rig import EffectTerms as EffectTerms  # noqa: E402
from ._rig import Equilibrium as Equilibrium  # noqa: E402
from ._rig import PantographField as PantographField  # noqa: E402
from ._rig import equilibrium as equilibrium  # noqa: E402
from ._rig import make_field as make_field  # noqa: E402
from ._runtime import classic_cpu_runtime as classic_cpu_runtime  # noqa: E402
from ._simulate import Simulation as Simulation  # noqa: E402
from ._simulate import SimulationError as SimulationError  # noqa: E402
from ._simulate import SolverOptions as SolverOptions  # noqa: E402
from ._simulate import observe as observe  # noqa: E402
from ._simulate import simulate as simulate  # noqa: E402
from ._simulate import simulate_batch as simulate_batch  # noqa: E402
from ._simulate import solve_states as solve_states  # noqa: E402
from ._simulate import sweep as sweep  # noqa: E402
from ._smooth import smooth_ramp as smooth_ramp  # noqa: E402
from ._smooth import smooth_sign as smooth_sign  # noqa: E402
from ._smooth import smooth_step as smooth_step  # noqa: E402
from ._static import calibrate_preten as calibrate_preten  # noqa: E402
from ._static import static_suspension_force as static_suspension_force  # noqa: E402
from ._static import uplift as uplift  # noqa: E402
from ._static import uplift_curve as uplift_curve  # noqa: E402
from ._suspension import rest_deflection as rest_deflection  # noqa: E402
from ._suspension import spring_force as spring_force  # noqa: E402
from ._suspension import stop_law_constants as stop_law_constants  # noqa: E402
from ._suspension import suspension_force as suspension_force  # noqa: E402
from ._variants import LinearSuspension as LinearSuspension  # noqa: E402
from .data import FORMAT as FORMAT  # noqa: E402
from .data import Dataset as Dataset  # noqa: E402
from .data import Run as Run  # noqa: E402
from .data import append_run as append_run  # noqa: E402
from .data import import_webplotdigitizer as import_webplotdigitizer  # noqa: E402
from .data import import_webplotdigitizer_multi as import_webplotdigitizer_multi  # noqa: E402
from .data import load_dataset as load_dataset  # noqa: E402
from .data import read_trace_csv as read_trace_csv  # noqa: E402
from .data import write_dataset as write_dataset  # noqa: E402
from .data import write_trace_csv as write_trace_csv  # noqa: E402

# The public API (what the API reference documents): every name imported above.
__all__ = [
    "Config",
    "find_config",
    "load_config",
    "parse_config",
    "InputError",
    "did_you_mean",
    "centripetal",
    "conservative_torque",
    "generalized_inertia",
    "inertia_terms",
    "pivot_friction_torque",
    "control_bar_height",
    "delta3",
    "height_range",
    "theta1_from_height",
    "theta2",
    "config_value_names",
    "key_check",
    "leaf_getter",
    "model_leaf",
    "set_leaf",
    "LinearModel",
    "frequency_response",
    "linear_curve",
    "linearise",
    "state_space",
    "RAM_STROKE_M",
    "ForceLoad",
    "RamLoad",
    "Signal",
    "Sine",
    "SpringContact",
    "Trace",
    "WireLoad",
    "make_load",
    "rest_penetration",
    "trace",
    "atomic_write",
    "check_output_dir",
    "made_dirs",
    "remove_empty",
    "write_json",
    "Frame",
    "Head",
    "Pantograph",
    "Rig",
    "Smoothing",
    "as_float64",
    "Effect",
    "EffectTerms",
    "Equilibrium",
    "PantographField",
    "equilibrium",
    "make_field",
    "classic_cpu_runtime",
    "Simulation",
    "SimulationError",
    "SolverOptions",
    "observe",
    "simulate",
    "simulate_batch",
    "solve_states",
    "can_spread",
    "cpu_devices",
    "map_spread",
    "sweep",
    "smooth_ramp",
    "smooth_sign",
    "smooth_step",
    "calibrate_preten",
    "static_suspension_force",
    "uplift",
    "uplift_curve",
    "rest_deflection",
    "spring_force",
    "stop_law_constants",
    "suspension_force",
    "LinearSuspension",
    "FORMAT",
    "Dataset",
    "Run",
    "append_run",
    "import_webplotdigitizer",
    "import_webplotdigitizer_multi",
    "load_dataset",
    "read_trace_csv",
    "write_dataset",
    "write_trace_csv",
]
