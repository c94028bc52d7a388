"""Henson & Seborg's pH neutralization tank: a titration curve whose gain swings by orders of magnitude.

An acid stream (HNO3, ``q1``), a buffer stream (NaHCO3, ``q2``) and a base stream (NaOH, ``q3``,
the input) mix in a tank of cross-section ``A`` that drains through a valve. Each stream's
chemistry is summed up in two reaction invariants, ``Wa = [H+] - [OH-] - [HCO3-] - 2 [CO3--]`` and
``Wb = [H2CO3] + [HCO3-] + [CO3--]`` (M), which mix linearly (flows in ml/s, level in cm, time in s):

``A h Wa4' = q1 (Wa1 - Wa4) + q2 (Wa2 - Wa4) + q3 (Wa3 - Wa4)`` (and the same for ``Wb4``)
``A h' = q1 + q2 + q3 - Cv sqrt(h)``

and the pH is the root of the titration equation
``g = Wa4 + 10^(pH-14) - 10^(-pH) + Wb4 (1 + 2 10^(pH-pK2)) / (1 + 10^(pK1-pH) + 10^(pH-pK2)) = 0``.

The engine measures states, so the pH is a fourth state here, whose derivative follows from the
implicit function theorem: ``pH' = -(g_Wa Wa4' + g_Wb Wb4' + KAPPA g) / g_pH``. Started on the
curve (``g = 0``), ``dg/dt = -KAPPA g`` keeps it there; the term ``KAPPA g`` (zero on the curve)
pulls a numerical drift back at the rate ``KAPPA`` (1/s), and makes a steady state (``pH' = 0``) the
root ``g = 0`` itself, not any pH. The linearization then has the extra pole ``-KAPPA`` (uncontrollable,
the off-curve direction) instead of an uncontrollable pole at 0.

Reference: M. A. Henson, D. E. Seborg, "Adaptive nonlinear control of a pH neutralization
process", IEEE Trans. Control Syst. Technol. 2(3):169-182, 1994, Table I (nominal operating
conditions): ``A = 207 cm^2``, ``Cv = 8.75 ml/(cm^0.5 s)``, ``pK1 = 6.35``, ``pK2 = 10.25``,
``Wa1 = 3e-3 M``, ``Wb1 = 0``, ``Wa2 = -3e-2 M``, ``Wb2 = 3e-2 M``, ``Wa3 = -3.05e-3 M``,
``Wb3 = 5e-5 M``, ``q1 = 16.6 ml/s``, ``q2 = 0.55 ml/s``, ``q3 = 15.6 ml/s``, ``h = 14.0 cm``,
``Wa4 = -4.32e-4 M``, ``Wb4 = 5.28e-4 M``, ``pH = 7.0``. These are the values public reproductions of the
model use; the paper's own text was not at hand to check them line by line. The outlet: the single-tank reduced model ``Cv sqrt(h)``, ``Cv = 8.75``, as
those reproductions write it; others write a power-law valve ``Cv (h + z)^n`` (``Cv = 4.59``,
``z = 11.5 cm``, ``n = 0.607``), which passes the same flow at ``h = 14 cm`` (32.74 against 32.78 ml/s)
and changes only the level's pole, not the steady pH, Wa4, Wb4 or the titration gain. With
``Cv = 8.75`` the printed flows give the printed ``h = 14.0``, and the printed ``Wa4``, ``Wb4`` solve
``g = 0`` at ``pH = 7.0``, which the reference test checks. The printed ``q3`` is rounded: the
operating point is the exact steady state at ``pH = 7`` (``q3 = 15.5497 ml/s``, 15.55).
The static gain ``d pH / d q3`` is 0.50 pH/(ml/s) at pH 7 and 2.9 at pH 8.2 (the weakly
buffered middle between pK1 and pK2), six times larger. Its test: ``tests/benchmarks/test_ph_neutralization.py``.

Examples
--------
>>> round(OPERATING_POINT["q3"], 2), round(OPERATING_POINT["h"], 2), OPERATING_POINT["pH"]
(15.55, 13.97, 7.0)
"""

from __future__ import annotations

import casadi as ca

from mfpc_casadi.benchmarks.case import Benchmark
from mfpc_casadi.benchmarks.cases import register
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.core.scenario import ParameterStep

#: The published parameters (Table I): area (cm^2), valve (ml/(cm^0.5 s)), pK's, the inlet
#: streams' invariants (M) and the acid and buffer flows (ml/s).
PARAMS = {"A": 207.0, "Cv": 8.75, "pK1": 6.35, "pK2": 10.25,
          "Wa1": 3e-3, "Wb1": 0.0, "Wa2": -3e-2, "Wb2": 3e-2, "Wa3": -3.05e-3, "Wb3": 5e-5,
          "q1": 16.6, "q2": 0.55}
#: The rate (1/s) at which the pH state is pulled back onto the titration curve (module docstring):
#: faster than the tank (its residence time is about 90 s), slow for the engine's RK4 at 1 s.
KAPPA = 0.2


def titration(wa, wb, ph, pk1, pk2):
    """The titration equation ``g(Wa, Wb, pH)``, zero at the tank's pH (module docstring)."""
    r1, r2 = 10.0 ** (pk1 - ph), 10.0 ** (ph - pk2)
    return wa + 10.0 ** (ph - 14.0) - 10.0 ** (-ph) + wb * (1 + 2 * r2) / (1 + r1 + r2)


def _ode(x, u, p):
    flows = ((p.q1, p.Wa1, p.Wb1), (p.q2, p.Wa2, p.Wb2), (u.q3, p.Wa3, p.Wb3))
    volume = p.A * x.h
    dwa = sum(q * (wa - x.Wa4) for q, wa, _ in flows) / volume
    dwb = sum(q * (wb - x.Wb4) for q, _, wb in flows) / volume
    g = titration(x.Wa4, x.Wb4, x.pH, p.pK1, p.pK2)
    dg = ca.jacobian(g, ca.vertcat(x.Wa4, x.Wb4, x.pH))  # g_Wa, g_Wb, g_pH
    return {"Wa4": dwa, "Wb4": dwb,
            "h": (p.q1 + p.q2 + u.q3 - p.Cv * ca.sqrt(ca.fmax(x.h, 0.0))) / p.A,
            "pH": -(dg[0] * dwa + dg[1] * dwb + KAPPA * g) / dg[2]}


def ph_neutralization(**params: float) -> Plant:
    """The pH tank with Table I's parameters (``params`` override them); measured: the pH.

    Examples
    --------
    >>> ph_neutralization().state_names
    ('Wa4', 'Wb4', 'h', 'pH')
    """
    # the base pump delivers 0..30 ml/s (about twice the nominal flow); the level stays in the tank
    return Plant(name="ph_neutralization", states=["Wa4", "Wb4", "h", "pH"], inputs=["q3"],
                 params={**PARAMS, **params}, ode=_ode, outputs=["pH"],
                 units={"time": "s", "Wa4": "M", "Wb4": "M", "h": "cm", "pH": "", "q3": "ml/s"},
                 bounds={"Wa4": (-0.03, 0.01), "Wb4": (0.0, 0.03), "h": (1.0, 50.0), "pH": (0.0, 14.0),
                         "q3": (0.0, 30.0)})


def steady_state_at(ph: float, **params: float) -> dict[str, float]:
    """The steady state whose pH is ``ph``, the base flow ``q3`` solved for.

    Examples
    --------
    >>> round(steady_state_at(8.0)["q3"], 2)
    16.52
    """
    return ph_neutralization(**params).steady_state(
        fix={"pH": ph}, guess={"Wa4": -4e-4, "Wb4": 5e-4, "h": 14.0, "q3": 15.6})


#: The published operating point at pH 7 (Table I), the exact steady state.
OPERATING_POINT = steady_state_at(7.0)

register(Benchmark(
    name="ph_neutralization",
    title="pH neutralization (Henson & Seborg)",
    reference="Henson & Seborg, IEEE TCST 2(3):169-182, 1994, Table I",
    model=ph_neutralization,
    operating_point=OPERATING_POINT,
    loops=[("pH", "q3")],  # one measured output, one input
    # into the steep, weakly buffered part of the curve and back below neutral
    setpoints={"pH": [(0.0, 7.0), (100.0, 8.0), (1000.0, 6.5)]},
    duration=2000.0, quick_duration=900.0, sample_time=1.0, control_period=10.0,
    # more buffer: the titration curve flattens under the controller (our choice of size, +45 %)
    disturbance=ParameterStep("q2", 1500.0, 0.8),
    noise_std={"pH": 0.02},  # a glass electrode's noise
    mismatch={"Wa1 -10 %": {"Wa1": 0.9}, "Wa1 +10 %": {"Wa1": 1.1}, "pK1 +3 %": {"pK1": 1.03}},
    not_flat="pH has relative degree 1 in q3 among 3 physical states: the zero dynamics of the invariants "
             "and the level make it not flat",
    what_it_tests="a static gain d pH / d q3 that grows many-fold between pH 7 and the weakly buffered "
                  "pH 8-9, under an unmeasured change of the buffer flow",
))
