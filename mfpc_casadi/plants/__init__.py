"""Ready plants of the paper and their scenarios."""

from .cstr import CSTR_PARAMS, CSTR_PAPER_PRINTED_PARAMS, cstr, cstr_operating_point, cstr_scenario
from .two_tanks import TWO_TANKS_PARAMS, TWO_TANKS_SCHEDULE, two_tanks, two_tanks_scenario

__all__ = [
    "CSTR_PARAMS", "CSTR_PAPER_PRINTED_PARAMS", "cstr", "cstr_operating_point", "cstr_scenario",
    "TWO_TANKS_PARAMS", "TWO_TANKS_SCHEDULE", "two_tanks", "two_tanks_scenario",
]
