"""Ready plants of the paper (and a Van der Pol oscillator, relative degree 2): the model, its
scenarios, its flat outputs and its figure layout."""

from mfpc_casadi.plants.cascaded_tanks import (CASCADED_TANKS_BOUNDS, CASCADED_TANKS_LEVELS, CASCADED_TANKS_START,
                                               cascaded_tanks_measurement, cascaded_tanks_model, cascaded_tanks_params,
                                               fit_cascaded_tanks, fit_cascaded_tanks_ladder)
from mfpc_casadi.plants.cstr import (CSTR_FLAT_OUTPUTS, CSTR_PAPER_PRINTED_PARAMS, CSTR_PARAMS, cstr, cstr_flat_system,
                                     cstr_operating_point, cstr_panels, cstr_scenario, cstr_true_alpha)
from mfpc_casadi.plants.two_tanks import (TWO_TANKS_FLAT_OUTPUTS, TWO_TANKS_PARAMS, TWO_TANKS_SCHEDULE, two_tanks,
                                          two_tanks_flat_system, two_tanks_panels, two_tanks_scenario)
from mfpc_casadi.plants.van_der_pol import (VAN_DER_POL_PARAMS, VAN_DER_POL_SCHEDULE, VAN_DER_POL_U_MAX, VanDerPolError,
                                            van_der_pol, van_der_pol_panels, van_der_pol_scenario)

__all__ = [
    "CSTR_PARAMS", "CSTR_PAPER_PRINTED_PARAMS", "CSTR_FLAT_OUTPUTS", "cstr", "cstr_operating_point", "cstr_scenario",
    "cstr_flat_system", "cstr_true_alpha", "cstr_panels",
    "TWO_TANKS_PARAMS", "TWO_TANKS_SCHEDULE", "TWO_TANKS_FLAT_OUTPUTS", "two_tanks", "two_tanks_scenario",
    "two_tanks_flat_system", "two_tanks_panels",
    "CASCADED_TANKS_BOUNDS", "CASCADED_TANKS_LEVELS", "CASCADED_TANKS_START", "cascaded_tanks_measurement",
    "cascaded_tanks_model", "cascaded_tanks_params", "fit_cascaded_tanks", "fit_cascaded_tanks_ladder",
    "VAN_DER_POL_PARAMS", "VAN_DER_POL_SCHEDULE", "VAN_DER_POL_U_MAX", "VanDerPolError", "van_der_pol",
    "van_der_pol_scenario", "van_der_pol_panels",
]
