"""The closed-loop engine: one run (:func:`simulate`), many runs in one pass
(:func:`simulate_batch`), the :class:`Result` of a run, its metrics and end-of-run diagnostics
(oscillation, chattering).
"""

from mfpc_casadi.engine.batch import simulate_batch
from mfpc_casadi.engine.chattering import (Chattering, ChatteringError, ChatteringSettings, ChatteringWarning,
                                           detect_chattering)
from mfpc_casadi.engine.metrics import SolverHealth
from mfpc_casadi.engine.oscillation import (Oscillation, OscillationError, OscillationSettings, OscillationWarning,
                                            detect_oscillation)
from mfpc_casadi.engine.result import Outcome, Result
from mfpc_casadi.engine.simulate import BoundExit, SimulationError, simulate, simulate_many

__all__ = ["simulate_batch", "detect_chattering", "Chattering", "ChatteringSettings", "ChatteringError",
           "ChatteringWarning", "SolverHealth", "detect_oscillation", "Oscillation", "OscillationSettings",
           "OscillationError", "OscillationWarning", "Result", "Outcome", "simulate", "simulate_many",
           "SimulationError", "BoundExit"]
