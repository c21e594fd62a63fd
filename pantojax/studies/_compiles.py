"""How often each compiled study function has been traced, as equinox counts it
(`eqx.debug.assert_max_traces`): a chunked study of any length compiles once."""

import equinox as eqx

from ._linear import _linear_point
from ._points import _chunk
from ._sensitivity import _sens_freq


def trace_counts() -> dict[str, int]:
    """Traces so far of the chunked solve, the linear-model runs and the sensitivity solve."""
    return {
        "chunk": eqx.debug.get_num_traces(_chunk),
        "linear": eqx.debug.get_num_traces(_linear_point),
        "sensitivity": eqx.debug.get_num_traces(_sens_freq),
    }
