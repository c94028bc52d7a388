"""What ``mfpc-casadi reproduce`` runs: the paper's experiments (:mod:`~mfpc_casadi.reproduce.experiments`,
a registry), the robustness and equal-budget studies, and the identification studies.

Its modules are imported on demand (``from mfpc_casadi.reproduce import experiments``), so that
``import mfpc_casadi`` does not build every experiment.
"""
