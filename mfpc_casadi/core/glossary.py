"""The toolkit's vocabulary: one name per concept, with its unit.

``GLOSSARY`` maps each public parameter name that stands for a concept to its meaning and unit;
``RETIRED`` maps the names the concept had before (or elsewhere) to the one name. The test
``tests/test_api_vocabulary.py`` walks every public callable of :mod:`mfpc_casadi` and fails on
a retired name, so the vocabulary stays one. The documentation's Glossary page is generated
from the two tables.

Names of types follow one pattern each (``tests/test_architecture.py`` checks the first two):
an exception is a ``<Thing>Error``, a warning a ``<Thing>Warning``; settings are frozen
dataclasses named for what they set (``PILoop``, ``MFPCLoop``, ``NMPCSettings``); results are
frozen dataclasses named for what they hold (``Result`` of a run, ``Comparison`` of many,
``ControllerTuning``, ``Interaction``, ``Oscillation``), never ``*Result``.

Examples
--------
>>> GLOSSARY["control_period"].unit
'time'
>>> RETIRED["hold"]
'control_period'
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Term:
    """One concept: what it means and its unit (``"time"`` is the plant's time unit)."""

    meaning: str
    unit: str


GLOSSARY: dict[str, Term] = {
    "sample_time": Term("period of the measurements and of the estimators", "time"),
    "control_period": Term("time between two control moves, a whole multiple of sample_time", "time"),
    "horizon": Term("prediction or optimization horizon, as a time", "time"),
    "n_horizon": Term("prediction horizon as a count of control periods (MPC)", "count"),
    "duration": Term("length of a run", "time"),
    "transition": Term("length of a rest-to-rest Bézier transition between two set-points", "time"),
    "window": Term("length of the algebraic estimator's sliding window", "time"),
    "n_intervals": Term("a count of intervals (estimator samples, collocation mesh, a constrained MFPC's pieces)", "count"),
    "alpha": Term("input gain of the ultra-local model y^(order) = F + alpha u", "output / (time^order input)"),
    "order": Term("order of the ultra-local model: 1 (dy/dt = F + alpha u) or 2 (d2y/dt2 = F + alpha u, "
                  "for a relative degree of 2)", "-"),
    "gain": Term("closed-loop rate K of an iP loop (de/dt = -K e); K_P of an order-2 loop", "1 / time^order"),
    "derivative_gain": Term("K_D of an order-2 loop (e'' + K_D e' + K_P e = 0)", "1 / time"),
    "rate_limit": Term("largest |du/dt| inside a constrained MFPC's optimization", "input / time"),
    "margin": Term("gain margin of a tuning: stable for a true alpha in [alpha / margin, margin alpha]", "-"),
    "update": Term("how a model-free move is applied between control instants: 'hold' (one input held), "
                   "'play' (the plan played), 'feedback' (recomputed every sample; MFPC only)", "-"),
    "startup": Term("what a model-free loop does before its estimator window is full: 'wait' (hold u0) "
                    "or 'steady' (assume rest before the run); the estimator also takes 'history' (given)", "-"),
    "Q": Term("weight of the measured outputs' deviations from their steady-state targets (MPC)", "1 / output^2"),
    "R": Term("weight of the inputs' deviations from their targets (MPC)", "1 / input^2"),
    "rate_weight": Term("weight of the input moves u_k - u_(k-1) (MPC)", "1 / input^2"),
    "terminal_weight": Term("weight of the state's deviation from its target at the horizon's end (MPC)",
                            "1 / state^2"),
    "q": Term("weight of (y - y_sp)^2 in the MFPC cost", "1 / output^2"),
    "r": Term("weight of u^2 in the MFPC cost", "1 / input^2"),
    "disturbance_model": Term("integrating disturbances for offset-free MPC (a DisturbanceModel)", "-"),
    "controlled_outputs": Term("the outputs an MPC drives to their set-points", "-"),
    "process_noise_std": Term("state estimator's process noise, standard deviation per sample", "state"),
    "disturbance_noise_std": Term("random-walk step of the disturbances, standard deviation per sample",
                                  "input or output"),
    "measurement_noise_std": Term("measurement noise, standard deviation", "output"),
    "noise_std": Term("standard deviation of the simulated measurement noise", "output"),
    "references": Term("{output: Reference}: smooth trajectories y*(t) a controller tracks", "-"),
    "solver_options": Term("options passed to the CasADi solver plugin", "-"),
    "method": Term("the numerical method of a computation: an integrator ('rk4', 'cvodes'); how an NMPC "
                   "solves its OCP each control period ('ipopt': the collocation NLP to convergence; 'rti': "
                   "real-time iteration, Gauss–Newton SQP on multiple shooting)", "-"),
    "max_iterations": Term("SQP iterations per control period of a real-time-iteration NMPC (1: the RTI proper)",
                           "count"),
    "qp_solver": Term("the CasADi conic plugin that solves a real-time iteration's QPs", "-"),
    "seed": Term("seed of the simulated measurement noise (recorded in the result)", "-"),
    "model": Term("a controller's own model when it is not the scenario's nominal plant (identified, learned)", "-"),
    "initial_state": Term("the model's state at the start of a run (a model with its own states)", "state"),
    "budget": Term("the number of trials of a controller's tuning, each one comparison of all its runs", "count"),
    "space": Term("{parameter: (low, high, 'linear' or 'log') or [choices]}: the settings a tuning searches", "-"),
    "objective": Term("what a tuning minimizes: 'iae', 'ise' (scaled, summed over the controlled outputs, mean "
                      "per run) or a callable of the Comparison", "time (iae, ise)"),
    "initial": Term("settings a tuning tries first, as one of its budget's trials (e.g. the hand tuning)", "-"),
    "sampler_seed": Term("seed of a tuning's TPE sampler: the same seed, the same trials", "-"),
    "error_scales": Term("{output: scale} dividing each output's IAE (ISE: its square) in a tuning's objective",
                         "output"),
    "uncertainty": Term("{parameter: values}: the values each uncertain model parameter may take "
                        "(a multi-stage NMPC's scenario tree)", "parameter"),
    "robust_horizon": Term("control periods at which a scenario tree branches, then each scenario stays constant",
                           "count"),
}

#: Names a concept had before 0.2 (or in another class), and the one name it has now.
RETIRED: dict[str, str] = {
    "hold": "control_period",
    "hold_samples": "samples_per_period",
    "mode": "update",
    "intervals": "n_intervals",
    "input_rate_weight": "rate_weight",
    "S": "rate_weight",
    "P": "terminal_weight",
    "terminal_cost": "terminal_weight",
    "process_noise": "process_noise_std",
    "disturbance_noise": "disturbance_noise_std",
    "measurement_noise": "measurement_noise_std",
    "input_disturbances": "disturbance_model",
    "output_disturbances": "disturbance_model",
    "offset_free": "disturbance_model",
    "dt": "sample_time",
    "Ts": "sample_time",
    "period": "control_period",
    "n_trials": "budget",
}
