"""Names of the signals controllers log, defined once for controllers, results and plots.

A controller's ``signals`` dict is recorded by the engine at every sample. The names below are
read back by :class:`~mfpc_casadi.result.Result` (solver health, dropouts) and by the plots
(references, nominal inputs); a controller that logs these quantities uses these names.

Examples
--------
>>> missing("h2"), reference("h2"), nominal("u")
('missing_h2', 'h2_ref', 'u_nominal')
"""

from __future__ import annotations

#: 1.0 when the optimization solved at a control instant, 0.0 when it failed, NaN in between.
SOLVER_SUCCESS = "solver_success"
#: 1.0 when the input applied at a control instant came from the fallback, not from a solve.
FALLBACK = "fallback"
#: 1.0 when a feasible steady-state target was found for the set-points, 0.0 when not.
TARGET_SUCCESS = "target_success"
#: The solver's numeric status code (IPOPT's; 0 = solved) and its iteration count.
SOLVER_STATUS = "solver_status"
SOLVER_ITERATIONS = "solver_iterations"

#: The solver-health signals every optimization-based controller records.
SOLVER_HEALTH = (SOLVER_SUCCESS, FALLBACK, TARGET_SUCCESS)


def missing(output: str) -> str:
    """Count of measurements of ``output`` skipped so far (NaN samples and rejected outliers)."""
    return f"missing_{output}"


def reference(output: str) -> str:
    """The reference trajectory a controller tracks for ``output`` (``y*``)."""
    return f"{output}_ref"


def nominal(input_name: str) -> str:
    """The nominal (feedforward) value of an input (``u*``)."""
    return f"{input_name}_nominal"


def plan(output: str) -> str:
    """The output trajectory a predictive controller planned (``y*`` of the last plan)."""
    return f"{output}_plan"
