"""Flat outputs of a symbolic plant: relative degrees, decoupling matrix, flat maps, homeostat alpha.

Everything is derived from the plant's CasADi right-hand side, so a plant written once gets its
flatness maps and HEOL homeostat coefficients with no hand derivation:

- the Lie derivatives ``y_i, dy_i/dt, ...`` of each flat output are differentiated until an
  input appears, at order ``r_i`` (its *relative degree*). An input "appears" when the
  derivative's Jacobian in ``u`` is not identically zero, not merely when the expression graph
  mentions ``u``: an input that cancels (e.g. the dilution rate ``D`` in ``d/dt X / (S_in - S)``
  of a chemostat) is recognised at a few generic points within the plant's bounds;
- the *decoupling matrix* ``D[i, j] = d y_i^(r_i) / d u_j`` must be invertible and the relative
  degrees must add up to the number of states: then ``x -> (y_i^(j), j < r_i)`` is invertible and
  ``(y, ..., y^(r))`` determines the states and the inputs (the outputs are *linearizing*, hence
  flat, outputs);
- the flat maps invert ``y_i^(j)(x) = z_ij`` (``j < r_i``) for the states and
  ``y_i^(r_i)(x, u) = z_i,r_i`` for the inputs: explicitly where an equation is affine in a single
  remaining unknown (or the user gives the inverse), otherwise with a CasADi Newton
  ``rootfinder`` whose Jacobian comes from the symbols; every result is checked by substitution;
- the HEOL homeostat coefficient ``alpha_i = -(dA_i/du_i) / (dA_i/dy_i^(nu_i))`` of the
  tangent linear system is the decoupling matrix's diagonal ``d y_i^(r_i) / d u_i``.

Flat outputs must be linearizing outputs (a flat output needing a dynamic extension is reported
as "singular decoupling matrix"). Time derivatives are in the plant's time unit.
"""

from __future__ import annotations

import itertools
import math
from typing import Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from mfpc_casadi.core.checks import check_alpha
from mfpc_casadi.core.plant import Plant

#: Newton settings of the flat maps' rootfinders (a failed solve is caught by the residual check).
_NEWTON_OPTIONS = {"error_on_fail": False, "abstol": 1e-13, "max_iter": 60, "show_eval_warnings": False}

#: Largest accepted relative residual of a flat map, ``|equation| / max(1, |value|)``.
DEFAULT_TOLERANCE = 1e-8

#: Generic points (states and inputs, fixed seed) where FlatSystem checks whether an input that
#: the expression graph mentions really enters a derivative, and whether the decoupling matrix is
#: singular everywhere.
_GENERIC_POINTS = 8
_GENERIC_SEED = 20250
#: ``d y^(k)/d u_j`` counts as zero where it is at most this times the size of the terms that
#: cancel in it, ``sum_i |d y^(k-1)/d x_i| |d f_i/d u_j|``.
_CANCEL_RTOL = 1e-9
#: The (row- and column-equilibrated) decoupling matrix is singular at a point where its
#: smallest singular value is at most this times its largest.
_SINGULAR_RTOL = 1e-10


class FlatnessError(ValueError):
    """A choice of flat outputs, or a value given to a flat map, is not usable (reason in the message)."""


def _is_symbolic(value) -> bool:
    return isinstance(value, (ca.SX, ca.MX, ca.DM))


class FlatSystem:
    """Flat outputs of a :class:`~mfpc_casadi.core.plant.Plant`, with maps and homeostat coefficients.

    Parameters
    ----------
    plant : Plant
        The model (its nominal parameters, or ``params``, are used).
    flat_outputs : sequence or mapping
        One per input. Each a state name or a CasADi ``SX`` expression of the plant's state
        symbols ``plant.x`` (and parameters ``plant.p``). A mapping names them; otherwise an
        expression is named ``y1, y2, ...`` by its position.
    alpha : float or mapping, optional
        User homeostat coefficients replacing the derived ones: ``{output: value}`` with a
        number or an ``SX`` expression of ``plant.x``, ``plant.u``, ``plant.p`` (a number alone
        for a single output). E.g. the paper's two-tank ``alpha = 1/s2``.
    inputs : sequence of str, optional
        The input paired with each flat output (its HEOL loop). Default: the plant's input
        order if every pair appears in the decoupling matrix, else the first pairing that does.
    params : mapping, optional
        Parameter values overriding the plant's nominal ones.
    guess : mapping, optional
        Default starting point (states, inputs) of the Newton solves, e.g. an operating point.
        Default: mid-points of finite bounds, else 1. Unbounded variables are also sampled
        around it (else around 1) to decide whether an input cancels; finite bounds are sampled
        uniformly.
    explicit : mapping, optional
        User inverses ``{state: f(z, p) -> SX}`` where ``z = {output: [y, y', ...]}`` holds SX
        symbols and ``p`` is ``plant.p``; used instead of solving for that state.
    tol : float
        Largest accepted relative residual when a flat map is substituted back.

    Attributes
    ----------
    outputs : tuple of str
        Flat output names.
    inputs : tuple of str
        The paired input of each flat output.
    relative_degrees : dict
        ``{output: r}``.
    explicit_states : tuple of str
        States the flat map gives in closed form (the others come from a Newton solve).

    Raises
    ------
    FlatnessError
        When the outputs are not as many as the inputs, an output is neither a state name nor an
        expression of the states, an input never reaches an output, the decoupling matrix is
        structurally singular or singular at every generic point (e.g. two inputs entering only
        as their sum), or the outputs and their derivatives cannot determine every state.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> flat = mc.FlatSystem(plants.cstr(), ["c", "h"])
    >>> flat.relative_degrees
    {'c': 2, 'h': 1}
    >>> op = plants.cstr_operating_point()
    >>> round(flat.homeostat_alpha(op, op)["h"], 4)
    -6.6368
    >>> x, u = flat.states_inputs({"c": [op["c"], 0.0, 0.0], "h": [op["h"], 0.0]}, guess=op)
    >>> round(x["T"], 4), round(u["Tc"], 6)
    (324.4966, 300.0)
    """

    def __init__(
        self,
        plant: Plant,
        flat_outputs,
        alpha=None,
        inputs: Sequence[str] | None = None,
        params: Mapping[str, float] | None = None,
        guess: Mapping[str, float] | None = None,
        explicit: Mapping[str, Callable] | None = None,
        tol: float = DEFAULT_TOLERANCE,
    ):
        if not isinstance(plant, Plant):
            raise FlatnessError(f"FlatSystem needs a Plant, got {type(plant).__name__}")
        self.plant = plant
        self.tol = float(tol)
        self._p = plant.param_vector(params)
        self._x, self._u, self._psym = plant.x_sym, plant.u_sym, plant.p_sym
        n, m = len(plant.state_names), len(plant.input_names)
        self.outputs, exprs = self._parse_outputs(flat_outputs)
        if len(self.outputs) != m:
            raise FlatnessError(
                f"plant {plant.name!r} has {m} input(s) {list(plant.input_names)} but {len(self.outputs)} flat "
                f"output(s) {list(self.outputs)} were given: a flat output set has exactly one output per input"
            )
        self._exprs = exprs
        self._sample_x, self._sample_u = self._generic_points(guess)
        self._derivs, degrees, present, scales = self._lie_chains(exprs)
        self.relative_degrees: dict[str, int] = degrees
        top = ca.vertcat(*[c[-1] for c in self._derivs])
        self._top = top
        self._D = ca.jacobian(top, self._u)
        self._D_present = np.array(present, dtype=bool).reshape(m, m)
        self._D_scale = ca.vertcat(*scales)
        self._check_decoupling_structure()
        self.inputs = self._pair_inputs(inputs)
        self._pair_cols = [plant.input_names.index(u) for u in self.inputs]
        self._check_state_recovery()
        self._build_functions(alpha)
        self._default_guess = self._make_default_guess(guess)
        self._build_flat_map(explicit or {})
        self.last_residual: float | None = None

    # ------------------------------------------------------------------ construction
    def _lie_chains(self, exprs) -> tuple[list, dict, list, list]:
        """Per flat output, its Lie derivatives until an input appears: ``d y^(k)/d u`` not
        identically zero (the graph mentioning ``u`` is not enough, the input may cancel).

        Returns the chains ``[y, y', ..., y^(r)]``, the relative degrees, and per output the
        inputs present in ``y^(r)`` and the roundoff scale of its Jacobian in ``u``."""
        plant, n = self.plant, len(self.plant.state_names)
        derivs, degrees, present, scales = [], {}, [], []
        for name, h in zip(self.outputs, exprs):
            chain = [h]
            for order in range(1, n + 1):
                d = ca.jtimes(chain[-1], self._x, plant.xdot_sym)
                if ca.depends_on(d, self._u):
                    J = ca.jacobian(d, self._u)
                    # roundoff scale of J = dh/dx . df/du (h is free of u): the size of the terms that cancel
                    scale = ca.mtimes(ca.fabs(ca.jacobian(chain[-1], self._x)), ca.fabs(ca.jacobian(plant.xdot_sym, self._u)))
                    nonzero = ~self._identically_zero(J, scale)[0]
                    if nonzero.any():
                        chain.append(d)
                        degrees[name] = order
                        present.append(nonzero)
                        scales.append(scale)
                        break
                    d = self._drop_cancelled_inputs(d)
                chain.append(d)
            else:
                raise FlatnessError(
                    f"flat output {name!r}: no input appears in its first {n} time derivatives, so no input "
                    f"can steer it (it is not a flat output of plant {plant.name!r})"
                )
            derivs.append(chain)
        return derivs, degrees, present, scales

    def _parse_outputs(self, flat_outputs) -> tuple[tuple[str, ...], list[ca.SX]]:
        plant = self.plant
        if isinstance(flat_outputs, (str, ca.SX, ca.MX)):
            flat_outputs = [flat_outputs]
        items = list(flat_outputs.items()) if isinstance(flat_outputs, Mapping) else [
            (o if isinstance(o, str) else f"y{i + 1}", o) for i, o in enumerate(flat_outputs)
        ]
        names, exprs = [], []
        allowed = [self._x[i] for i in range(self._x.numel())] + [self._psym[i] for i in range(self._psym.numel())]
        for name, value in items:
            if isinstance(value, str):
                if value not in plant.state_names:
                    kind = "an input" if value in plant.input_names else (
                        "a parameter" if value in plant.param_names else "an unknown name")
                    raise FlatnessError(
                        f"flat output {value!r} is {kind}, not a state of plant {plant.name!r}; a flat output is a "
                        f"state name {list(plant.state_names)} or an SX expression of the state symbols plant.x"
                    )
                expr = plant.x[value]
            elif isinstance(value, ca.SX):
                expr = value
            elif isinstance(value, (int, float)) and not isinstance(value, bool):
                raise FlatnessError(f"flat output {name!r} = {value!r} is a constant, not an expression of the states")
            else:
                raise FlatnessError(
                    f"flat output {name!r} = {value!r} ({type(value).__name__}) is neither a state name nor a CasADi "
                    f"SX expression of plant.x"
                )
            if expr.numel() != 1:
                raise FlatnessError(f"flat output {name!r} must be a scalar expression, got shape {expr.shape}")
            if ca.depends_on(expr, self._u):
                raise FlatnessError(f"flat output {name!r} = {expr} depends on the inputs; it must be a function of the states")
            for s in ca.symvar(expr):
                if not any(ca.is_equal(s, a) for a in allowed):
                    raise FlatnessError(
                        f"flat output {name!r} = {expr} uses the symbol {s}, which is not one of "
                        f"the state or parameter symbols of plant {plant.name!r} (build it from plant.x and plant.p)"
                    )
            if not ca.depends_on(expr, self._x):
                raise FlatnessError(f"flat output {name!r} = {expr} does not depend on the states")
            names.append(str(name))
            exprs.append(expr)
        if len(set(names)) != len(names):
            raise FlatnessError(f"flat output names must be distinct, got {names}")
        return tuple(names), exprs

    def _generic_points(self, guess) -> tuple[np.ndarray, np.ndarray]:
        """States and inputs at ``_GENERIC_POINTS`` random points (fixed seed), shapes ``(K, n)``, ``(K, m)``.

        Uniform inside finite bounds (away from their ends); otherwise within +-50 % of the
        guess (else of 1, or of 1 inside a one-sided bound), reflected into a one-sided bound.
        """
        plant = self.plant
        rng = np.random.default_rng(_GENERIC_SEED)
        guess = guess if isinstance(guess, Mapping) else {}
        K = _GENERIC_POINTS
        blocks = []
        for names in (plant.state_names, plant.input_names):
            block = np.empty((K, len(names)))
            for j, name in enumerate(names):
                b = plant.bounds.get(name)
                lo, hi = (b.lower, b.upper) if b is not None else (-math.inf, math.inf)
                draw = rng.uniform(-0.5, 0.5, K)
                if math.isfinite(lo) and math.isfinite(hi):
                    block[:, j] = lo + (hi - lo) * (0.5 + 0.9 * draw)
                    continue
                try:
                    c = float(guess[name]) if name in guess else math.nan
                except (TypeError, ValueError):
                    c = math.nan
                if not math.isfinite(c):
                    c = lo + 1.0 if math.isfinite(lo) else (hi - 1.0 if math.isfinite(hi) else 1.0)
                v = c + max(abs(c), 1.0) * draw
                if math.isfinite(lo):
                    v = np.where(v > lo, v, 2 * lo - v)
                if math.isfinite(hi):
                    v = np.where(v < hi, v, 2 * hi - v)
                block[:, j] = v
            blocks.append(block)
        return blocks[0], blocks[1]

    def _at_generic_points(self, *exprs) -> list[np.ndarray]:
        """Each ``(rows, cols)`` SX of ``x, u, p`` evaluated at the generic points: shape ``(K, rows, cols)``."""
        fn = ca.Function("at_generic_points", [self._x, self._u, self._psym], list(exprs))
        points = [fn.call([xk, uk, self._p]) for xk, uk in zip(self._sample_x, self._sample_u)]
        return [np.array([np.asarray(pt[i], dtype=float) for pt in points]).reshape(len(points), *e.shape)
                for i, e in enumerate(exprs)]

    def _identically_zero(self, J: ca.SX, scale: ca.SX) -> np.ndarray:
        """Entry-wise, whether ``J`` (an SX of ``x, u, p``) is identically zero.

        Structurally zero entries are; otherwise an entry is zero when it is at most
        ``_CANCEL_RTOL * scale`` at every generic point where it is finite, ``scale`` (the size of
        the terms that cancel in it) being positive at one of them at least. Points where
        ``scale`` vanishes (e.g. an underflowing exponential) say nothing; when every point is
        like that, ``ca.simplify`` decides, else the entry is taken as non-zero.
        """
        rows, cols = J.shape
        zero = np.array([[ca.SX(J[i, j]).is_zero() for j in range(cols)] for i in range(rows)], dtype=bool)
        if zero.all():
            return zero
        Jv, Sv = self._at_generic_points(J, ca.SX(scale))
        with np.errstate(invalid="ignore", over="ignore"):
            finite = np.isfinite(Jv) & np.isfinite(Sv)
            nonzero_somewhere = (finite & (np.abs(Jv) > _CANCEL_RTOL * Sv)).any(axis=0)
            informative = (finite & (Sv > 0)).any(axis=0)
        for i in range(rows):
            for j in range(cols):
                if zero[i, j] or nonzero_somewhere[i, j]:
                    continue
                zero[i, j] = bool(informative[i, j]) or ca.simplify(J[i, j]).is_zero()
        return zero

    def _drop_cancelled_inputs(self, d: ca.SX) -> ca.SX:
        """``d`` with the inputs it does not really depend on (they cancel) removed from its graph."""
        simple = ca.simplify(d)
        if not ca.depends_on(simple, self._u):
            return simple
        # identically independent of u: any value gives the same function; take a generic one
        return ca.substitute(d, self._u, ca.DM(self._sample_u[0]))

    def _reach(self) -> list[list[str]]:
        """Per output, the inputs present in its r-th derivative (the decoupling matrix's structure)."""
        return [[u for u, present in zip(self.plant.input_names, row) if present] for row in self._D_present]

    def _check_decoupling_structure(self) -> None:
        reach = self._reach()
        pattern = ca.Sparsity.triplet(
            len(self.outputs), len(self.plant.input_names),
            [i for i, r in enumerate(reach) for _ in r],
            [self.plant.input_names.index(u) for r in reach for u in r],
        )
        rank = ca.sprank(pattern)
        if rank < len(self.outputs):
            detail = "; ".join(f"{o!r} (relative degree {self.relative_degrees[o]}) is driven by {r}"
                               for o, r in zip(self.outputs, reach))
            raise FlatnessError(
                f"the decoupling matrix d y^(r)/d u of flat outputs {list(self.outputs)} is singular (structural rank "
                f"{rank} < {len(self.outputs)}): {detail}. These outputs do not determine the inputs"
            )
        # Numerically singular at every generic point (e.g. inputs entering only as u1 + u2)?
        Dv, Sv = self._at_generic_points(self._D, self._D_scale)
        ratios = []
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            for Dk, Sk in zip(Dv, Sv):
                # generic: finite, and every entry that is not identically zero is non-zero here
                if not np.all(np.isfinite(Dk)) or np.any(self._D_present & ~(np.abs(Dk) > _CANCEL_RTOL * Sk)):
                    continue
                A = np.where(self._D_present, Dk, 0.0)
                A = A / np.max(np.abs(A), axis=1, keepdims=True)
                A = A / np.max(np.abs(A), axis=0, keepdims=True)
                sv = np.linalg.svd(A, compute_uv=False)
                ratios.append(sv[-1] / sv[0])
        if ratios and max(ratios) <= _SINGULAR_RTOL:
            degrees = ", ".join(f"{o}: {r}" for o, r in self.relative_degrees.items())
            raise FlatnessError(
                f"the decoupling matrix d y^(r)/d u of flat outputs {list(self.outputs)} (relative degrees {degrees}) "
                f"with respect to inputs {list(self.plant.input_names)} is singular at every one of the {len(ratios)} "
                f"generic points tried (smallest/largest singular value at most {max(ratios):.1e}), although every "
                f"input appears: the inputs reach these derivatives only in fewer combinations than there are "
                f"outputs (e.g. as a sum), so the outputs do not determine the inputs; choose other flat outputs"
            )

    def _pair_inputs(self, inputs) -> tuple[str, ...]:
        reach = self._reach()
        names = self.plant.input_names
        if inputs is not None:
            inputs = tuple(inputs)
            if sorted(inputs) != sorted(names):
                raise FlatnessError(f"inputs must list each input of plant {self.plant.name!r} once {list(names)}, got {list(inputs)}")
            for o, u, r in zip(self.outputs, inputs, reach):
                if u not in r:
                    raise FlatnessError(
                        f"flat output {o!r} is paired with input {u!r}, which does not appear in its derivative of order "
                        f"{self.relative_degrees[o]} (it is driven by {r}): its homeostat coefficient would be 0"
                    )
            return inputs
        if all(u in r for u, r in zip(names, reach)):
            return tuple(names)
        for perm in itertools.permutations(names):
            if all(u in r for u, r in zip(perm, reach)):
                return tuple(perm)
        raise FlatnessError(f"no pairing of outputs {list(self.outputs)} with inputs {list(names)}")  # pragma: no cover

    def _check_state_recovery(self) -> None:
        plant = self.plant
        n = len(plant.state_names)
        lower = [d for chain in self._derivs for d in chain[:-1]]
        Z = ca.vertcat(*lower)
        total = sum(self.relative_degrees.values())
        missing = [s for i, s in enumerate(plant.state_names) if not ca.depends_on(Z, self._x[i])]
        degrees = ", ".join(f"{o}: {r}" for o, r in self.relative_degrees.items())
        if total != n or missing or ca.sprank(ca.jacobian(Z, self._x).sparsity()) < n:
            if missing:
                why = f"state(s) {missing} do not appear in them and cannot be recovered"
            elif total > n:
                why = f"they give {total} equations for {n} states, more than the states can satisfy independently"
            else:
                why = f"they give {total} equation(s) for {n} states, of structural rank below {n}"
            raise FlatnessError(
                f"{list(self.outputs)} are not flat outputs of plant {plant.name!r}: their relative degrees ({degrees}) "
                f"add up to {total}, so the outputs and their derivatives below those orders do not determine the "
                f"{n} states ({why})"
            )
        self._Z = Z

    def _build_functions(self, alpha) -> None:
        x, u, p = self._x, self._u, self._psym
        self._D_fn = ca.Function("decoupling_matrix", [x, u, p], [self._D])
        diag = [self._D[i, j] for i, j in enumerate(self._pair_cols)]
        overrides = self._parse_alpha(alpha)
        self.alpha_override = tuple(o for o in self.outputs if o in overrides)
        chosen = [overrides.get(o, d) for o, d in zip(self.outputs, diag)]
        self._alpha_fn = ca.Function("homeostat_alpha", [x, u, p], [ca.vertcat(*chosen)])
        self._alpha_derived_fn = ca.Function("derived_alpha", [x, u, p], [ca.vertcat(*diag)])
        self._derivs_fn = ca.Function("output_derivatives", [x, u, p], [ca.vertcat(*[d for c in self._derivs for d in c])])

    def _parse_alpha(self, alpha) -> dict[str, ca.SX]:
        if alpha is None:
            return {}
        if not isinstance(alpha, Mapping):
            if len(self.outputs) != 1:
                raise FlatnessError(f"alpha for {len(self.outputs)} outputs must be a mapping {{output: value}}")
            alpha = {self.outputs[0]: alpha}
        out = {}
        allowed = ca.vertcat(self._x, self._u, self._psym)
        for name, value in alpha.items():
            if name not in self.outputs:
                raise FlatnessError(f"alpha given for {name!r}, which is not a flat output {list(self.outputs)}")
            if isinstance(value, ca.SX):
                for s in ca.symvar(value):
                    if not any(ca.is_equal(s, allowed[i]) for i in range(allowed.numel())):
                        raise FlatnessError(f"alpha for {name!r} uses the symbol {s}, not a state, input or parameter of the plant")
                out[name] = value
            else:
                out[name] = ca.SX(check_alpha(value, f"FlatSystem output {name!r}", FlatnessError))
        return out

    def _make_default_guess(self, guess) -> tuple[np.ndarray, np.ndarray]:
        plant = self.plant
        guess = dict(guess or {})
        unknown = [k for k in guess if k not in plant.state_names and k not in plant.input_names]
        if unknown:
            raise FlatnessError(f"guess given for unknown name(s) {unknown}")
        out = []
        for names in (plant.state_names, plant.input_names):
            vals = []
            for name in names:
                b = plant.bounds.get(name)
                if name in guess:
                    vals.append(float(guess[name]))
                elif b is not None and math.isfinite(b.lower) and math.isfinite(b.upper):
                    vals.append(0.5 * (b.lower + b.upper))
                else:
                    vals.append(1.0)
            out.append(np.array(vals))
        return out[0], out[1]

    def _build_flat_map(self, explicit: Mapping[str, Callable]) -> None:
        plant = self.plant
        n = len(plant.state_names)
        x, p = self._x, self._psym
        # z: the flat outputs' derivatives, output by output, orders 0..r_i.
        zsyms = {o: [ca.SX.sym(f"{o}_d{j}") for j in range(self.relative_degrees[o] + 1)] for o in self.outputs}
        z = ca.vertcat(*[s for o in self.outputs for s in zsyms[o]])
        z_low = ca.vertcat(*[s for o in self.outputs for s in zsyms[o][:-1]])
        z_top = ca.vertcat(*[zsyms[o][-1] for o in self.outputs])
        eqs = [self._Z[i] - z_low[i] for i in range(n)]
        known = self._explicit_states(explicit, zsyms)
        used = self._eliminate_affine_states(eqs, known)
        remaining = [i for i in range(n) if i not in known]
        self.explicit_states = tuple(plant.state_names[i] for i in sorted(known))
        self.solved_states = tuple(plant.state_names[i] for i in remaining)
        Z_, P_ = ca.MX.sym("z", z.numel()), ca.MX.sym("p", p.numel())
        XG, UG = ca.MX.sym("x_guess", n), ca.MX.sym("u_guess", len(plant.input_names))
        known_fn = ca.Function("known_states", [z, p], [ca.vertcat(*[known.get(i, ca.SX(0)) for i in range(n)])])
        X = known_fn(Z_, P_)
        if remaining:
            cand = [self._substitute_known(eqs[e], known) for e in range(n) if e not in used]
            xr = ca.vertcat(*[x[i] for i in remaining])
            sel = self._select_equations(cand, xr, len(remaining))
            rf = ca.rootfinder("flat_states", "newton", {"x": xr, "p": ca.vertcat(z, p), "g": ca.vertcat(*sel)},
                               _NEWTON_OPTIONS)
            sol = rf(XG[remaining], ca.vertcat(Z_, P_))
            X = ca.vertcat(*[sol[remaining.index(i)] if i in remaining else X[i] for i in range(n)])
        U = self._input_map(X, z, z_top, Z_, P_, UG)
        # Substitution check: every defining equation, relative to the size of its value.
        res_sym = ca.vertcat(self._Z - z_low, self._top - z_top)
        res_fn = ca.Function("flat_residual", [x, self._u, z, p], [res_sym])
        scale_fn = ca.Function("flat_scale", [z], [ca.fmax(1.0, ca.fabs(ca.vertcat(z_low, z_top)))])
        R = ca.mmax(ca.fabs(res_fn(X, U, Z_, P_)) / scale_fn(Z_))
        self._flat_map = ca.Function("flat_map", [Z_, P_, XG, UG], [X, U, R], ["z", "p", "x_guess", "u_guess"], ["x", "u", "residual"])
        self._uses_newton = bool(remaining) or not self.explicit_inputs
        self._zsyms = zsyms

    def _explicit_states(self, explicit: Mapping[str, Callable], zsyms: dict) -> dict[int, ca.SX]:
        """``{state index: SX of z, p}`` from the user's inverses, checked."""
        plant = self.plant
        known: dict[int, ca.SX] = {}
        for state, fn in explicit.items():
            if state not in plant.state_names:
                raise FlatnessError(f"explicit inverse given for {state!r}, which is not a state {list(plant.state_names)}")
            expr = ca.SX(fn(zsyms, plant.p))
            if ca.depends_on(expr, self._x) or ca.depends_on(expr, self._u):
                raise FlatnessError(f"the explicit inverse of {state!r} must depend on the flat outputs and parameters only")
            known[plant.state_names.index(state)] = expr
        return known

    def _eliminate_affine_states(self, eqs: list, known: dict[int, ca.SX]) -> set[int]:
        """Eliminate, one at a time, states that an equation gives affinely as its only unknown
        (added to ``known``); the indices of the equations used."""
        x, n = self._x, len(eqs)
        used: set[int] = set()
        progress = True
        while progress:
            progress = False
            for e_idx, eq in enumerate(eqs):
                if e_idx in used:
                    continue
                eq_sub = self._substitute_known(eq, known)
                unknowns = [i for i in range(n) if i not in known and ca.depends_on(eq_sub, x[i])]
                if not unknowns:
                    used.add(e_idx)  # fully determined: only checked by the residual
                    continue
                if len(unknowns) == 1:
                    i = unknowns[0]
                    coef = ca.jacobian(eq_sub, x[i])
                    if not ca.depends_on(coef, x[i]) and not coef.is_zero():
                        rest = ca.substitute(eq_sub, x[i], ca.SX(0))
                        known[i] = ca.simplify(-rest / coef)
                        used.add(e_idx)
                        progress = True
        return used

    def _input_map(self, X, z, z_top, Z_, P_, UG):
        """The inputs from the top derivatives (MX of ``Z_, P_, UG``): explicit when affine in ``u``
        (always for control-affine plants), else a Newton solve from ``UG``."""
        x, u, p = self._x, self._u, self._psym
        m = len(self.plant.input_names)
        top_eq = self._top - z_top
        Dsym = ca.jacobian(top_eq, u)
        if not ca.depends_on(Dsym, u):
            u_expr = ca.solve(Dsym, -ca.substitute(top_eq, u, ca.SX.zeros(m)))
            u_fn = ca.Function("flat_inputs", [x, z, p], [u_expr])
            self.explicit_inputs = True
            return u_fn(X, Z_, P_)
        rf_u = ca.rootfinder("flat_inputs", "newton", {"x": u, "p": ca.vertcat(x, ca.vertcat(z, p)), "g": top_eq},
                             _NEWTON_OPTIONS)
        self.explicit_inputs = False
        return rf_u(UG, ca.vertcat(X, Z_, P_))

    @staticmethod
    def _select_equations(cand: list, xr: ca.SX, k: int) -> list:
        """``k`` equations whose Jacobian in the unknowns has full structural rank (greedy)."""
        chosen: list = []
        for eq in cand:
            trial = chosen + [eq]
            if ca.sprank(ca.jacobian(ca.vertcat(*trial), xr).sparsity()) == len(trial):
                chosen = trial
            if len(chosen) == k:
                return chosen
        raise FlatnessError("the flat map's equations do not determine the remaining states")  # pragma: no cover

    def _substitute_known(self, expr, known: dict[int, ca.SX]):
        if not known:
            return expr
        idx = sorted(known)
        return ca.substitute(expr, ca.vertcat(*[self._x[i] for i in idx]), ca.vertcat(*[known[i] for i in idx]))

    # ------------------------------------------------------------------ symbolic views
    @property
    def symbolic_derivatives(self) -> dict:
        """``{output: [y, y', ..., y^(r)]}`` as CasADi ``SX`` of ``plant.x``, ``plant.u``, ``plant.p``."""
        return {o: list(chain) for o, chain in zip(self.outputs, self._derivs)}

    @property
    def symbolic_decoupling_matrix(self) -> ca.SX:
        """``d y^(r) / d u`` as a CasADi ``SX`` matrix (rows: flat outputs; columns: inputs)."""
        return self._D

    # ------------------------------------------------------------------ numerics
    def _xu_arrays(self, x, u):
        """States and inputs as arrays of shape (N, n), (N, m) plus whether they were scalar points."""
        plant = self.plant

        def to_array(value, names, kind):
            if isinstance(value, Mapping):
                missing = [k for k in names if k not in value]
                if missing:
                    raise FlatnessError(f"missing {kind} value(s) for {missing}")
                cols = [np.atleast_1d(np.asarray(value[k], dtype=float)) for k in names]
                length = max(c.size for c in cols)
                return np.column_stack([np.broadcast_to(c, (length,)) for c in cols]), np.ndim(value[names[0]]) == 0
            arr = np.asarray(value, dtype=float)
            single = arr.ndim == 1
            arr = np.atleast_2d(arr)
            if arr.shape[1] != len(names):
                raise FlatnessError(f"expected {len(names)} {kind} values {list(names)} per point, got shape {arr.shape}")
            return arr, single

        X, sx = to_array(x, plant.state_names, "state")
        U, su = to_array(u, plant.input_names, "input")
        if X.shape[0] != U.shape[0]:
            if U.shape[0] == 1:
                U = np.repeat(U, X.shape[0], axis=0)
            elif X.shape[0] == 1:
                X = np.repeat(X, U.shape[0], axis=0)
            else:
                raise FlatnessError(f"{X.shape[0]} state points but {U.shape[0]} input points")
        return X, U, sx and su

    def _eval(self, fn: ca.Function, x, u):
        X, U, single = self._xu_arrays(x, u)
        N = X.shape[0]
        f = fn if N == 1 else fn.map(N)
        outs = f(X.T, U.T, np.tile(self._p[:, None], (1, N)) if N > 1 else self._p)
        return outs, N, single

    def decoupling_matrix(self, x, u, check: bool = True) -> np.ndarray:
        """``D[i, j] = d y_i^(r_i) / d u_j`` (rows: flat outputs; columns: the plant's inputs).

        ``x``, ``u``: dicts or arrays, one point or a series (then shape ``(N, m, m)``).
        With ``check``, a numerically singular ``D`` raises :class:`FlatnessError`.
        """
        D, N, single = self._eval(self._D_fn, x, u)
        m = len(self.outputs)
        D = np.asarray(D, dtype=float).reshape(m, N, m, order="F").transpose(1, 0, 2) if N > 1 else np.asarray(D, dtype=float)[None]
        if check:
            for k, Dk in enumerate(D):
                if np.linalg.matrix_rank(Dk) < m or not np.all(np.isfinite(Dk)):
                    raise FlatnessError(f"the decoupling matrix is singular at point {k}: {Dk.tolist()}")
        return D[0] if (single or N == 1) else D

    def homeostat_alpha(self, x, u, derived: bool = False) -> dict:
        """``{output: alpha}``: the user's alpha where given, else ``d y_i^(r_i) / d u_i``.

        The derived value equals ``-(dA_i/du_i) / (dA_i/dy_i^(r_i))`` of the tangent linear system
        (paper Sect. 3.2). ``derived=True`` ignores the user's values. Floats for one point,
        arrays for a series of points.
        """
        fn = self._alpha_derived_fn if derived else self._alpha_fn
        out, N, single = self._eval(fn, x, u)
        out = np.asarray(out, dtype=float).reshape(len(self.outputs), N)
        return {o: (float(out[i, 0]) if single or N == 1 else out[i]) for i, o in enumerate(self.outputs)}

    def output_derivatives(self, x, u) -> dict:
        """``{output: [y, y', ..., y^(r)]}`` at states and inputs ``x``, ``u`` (points or series).

        These are the exact time derivatives along any trajectory of the plant (``y^(j)`` for
        ``j < r`` depends on ``x`` only, ``y^(r)`` on ``(x, u)``).
        """
        out, N, single = self._eval(self._derivs_fn, x, u)
        out = np.asarray(out, dtype=float).reshape(-1, N)
        res, row = {}, 0
        for o in self.outputs:
            r = self.relative_degrees[o]
            res[o] = [float(out[row + j, 0]) if single or N == 1 else out[row + j] for j in range(r + 1)]
            row += r + 1
        return res

    def tangent_linear_system(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B) = (df/dx, df/du)`` along a trajectory: shapes ``(N, n, n)``, ``(N, n, m)``."""
        X, U, _ = self._xu_arrays(x, u)
        A, B = [], []
        for xk, uk in zip(X, U):
            a, b = self.plant.jacobians(xk, uk, self._p)
            A.append(a)
            B.append(b)
        return np.array(A), np.array(B)

    def _z_array(self, derivs: Mapping) -> tuple[np.ndarray, bool]:
        if not isinstance(derivs, Mapping):
            raise FlatnessError("derivs must be a mapping {flat output: [y, y', ..., y^(r)]}")
        unknown = [k for k in derivs if k not in self.outputs]
        if unknown:
            raise FlatnessError(f"derivatives given for {unknown}, which are not flat outputs {list(self.outputs)}")
        cols, scalar = [], True
        for o in self.outputs:
            r = self.relative_degrees[o]
            if o not in derivs:
                raise FlatnessError(f"no derivatives given for flat output {o!r} (needs y, ..., y^({r}))")
            values = list(derivs[o])
            if len(values) < r + 1:
                raise FlatnessError(
                    f"flat output {o!r} has relative degree {r}: its map needs {r + 1} values (y up to y^({r})), got {len(values)}"
                )
            for v in values[: r + 1]:
                scalar = scalar and np.ndim(v) == 0
                cols.append(np.atleast_1d(np.asarray(v, dtype=float)))
        length = max(c.size for c in cols)
        try:
            Z = np.column_stack([np.broadcast_to(c, (length,)) for c in cols])
        except ValueError:
            raise FlatnessError(f"flat output derivatives have inconsistent lengths {[c.size for c in cols]}") from None
        if not np.all(np.isfinite(Z)):
            raise FlatnessError("flat output derivatives must be finite")
        return Z, scalar

    def states_inputs(self, derivs: Mapping, guess=None, check: bool = True):
        """States and inputs from the flat outputs and their derivatives.

        Parameters
        ----------
        derivs : mapping
            ``{output: [y, y', ..., y^(r)]}``, each entry a scalar or an array over time (extra
            higher derivatives are ignored).
        guess : mapping or array, optional
            Starting point of the Newton solves (states and inputs by name, or an ``(N, n)``
            state array). For a time series each point is solved from the guess and, where that
            fails, again from the previous point's solution.
        check : bool
            Raise :class:`FlatnessError` when the substituted equations leave a relative
            residual above ``tol`` (the largest is kept in ``last_residual`` either way).

        Returns
        -------
        (dict, dict)
            States and inputs by name: floats for scalar input, arrays for a series.
        """
        Z, scalar = self._z_array(derivs)
        N = Z.shape[0]
        xg, ug = self._guess_arrays(guess, N)
        P = np.tile(self._p[:, None], (1, N))
        fmap = self._flat_map if N == 1 else self._flat_map.map(N)
        X, U, R = (np.asarray(v, dtype=float).reshape(-1, N) for v in fmap(Z.T, P, xg.T, ug.T))
        R = np.where(np.all(np.isfinite(X), axis=0) & np.all(np.isfinite(U), axis=0), R.reshape(-1), np.inf)
        bad = ~(R <= self.tol)
        if self._uses_newton and np.any(bad):
            # Re-solve failed points sequentially, each from its predecessor's solution.
            for k in np.flatnonzero(bad):
                if k == 0 or not R[k - 1] <= self.tol:
                    continue
                x_k, u_k, r_k = self._flat_map(Z[k], self._p, X[:, k - 1], U[:, k - 1])
                X[:, k], U[:, k] = np.asarray(x_k, dtype=float).ravel(), np.asarray(u_k, dtype=float).ravel()
                ok = np.all(np.isfinite(X[:, k])) and np.all(np.isfinite(U[:, k]))
                R[k] = float(r_k) if ok else np.inf
        self.last_residual = float(np.nanmax(np.where(np.isfinite(R), R, np.inf)))
        if check and not self.last_residual <= self.tol:
            k = int(np.argmax(~(R <= self.tol)))
            point = {o: float(Z[k, i]) for i, o in enumerate(self._z_names())}
            raise FlatnessError(
                f"the flat map failed at point {k} (relative residual {R[k]:.3g} > tol {self.tol:g}) for {point}: "
                f"the point may be infeasible for the model, or the Newton solve of {list(self.solved_states)} needs a better guess (guess=...)"
            )
        states = {s: (float(X[i, 0]) if scalar else X[i]) for i, s in enumerate(self.plant.state_names)}
        inputs = {s: (float(U[i, 0]) if scalar else U[i]) for i, s in enumerate(self.plant.input_names)}
        return states, inputs

    def _z_names(self) -> list[str]:
        return [f"{o}^({j})" for o in self.outputs for j in range(self.relative_degrees[o] + 1)]

    def _guess_arrays(self, guess, N: int) -> tuple[np.ndarray, np.ndarray]:
        xg, ug = self._default_guess
        xg = np.tile(xg, (N, 1))
        ug = np.tile(ug, (N, 1))
        if guess is None:
            return xg, ug
        if isinstance(guess, Mapping):
            unknown = [k for k in guess if k not in self.plant.state_names and k not in self.plant.input_names]
            if unknown:
                raise FlatnessError(f"guess given for unknown name(s) {unknown}")
            for i, s in enumerate(self.plant.state_names):
                if s in guess:
                    xg[:, i] = np.asarray(guess[s], dtype=float)
            for i, s in enumerate(self.plant.input_names):
                if s in guess:
                    ug[:, i] = np.asarray(guess[s], dtype=float)
            return xg, ug
        arr = np.atleast_2d(np.asarray(guess, dtype=float))
        if arr.shape[1] != len(self.plant.state_names):
            raise FlatnessError(f"a guess array needs one column per state {list(self.plant.state_names)}")
        return np.broadcast_to(arr, (N, arr.shape[1])).copy(), ug

    # ------------------------------------------------------------------ pickling
    #: Attributes holding CasADi expressions: they pickle as one serialization with the plant's
    #: symbols (:meth:`Plant.serialize_expressions`), and come back as expressions of the
    #: unpickled plant's symbols. The CasADi functions pickle as their own serialization.
    _EXPRESSIONS = ("_x", "_u", "_psym", "_exprs", "_derivs", "_top", "_D", "_D_scale", "_Z", "_zsyms")

    def __getstate__(self) -> dict:
        state = {k: v for k, v in self.__dict__.items() if k not in self._EXPRESSIONS}
        chains = [list(chain) for chain in self._derivs]
        zsyms = [list(self._zsyms[o]) for o in self.outputs]
        exprs = [*self._exprs, *[e for c in chains for e in c], *[z for c in zsyms for z in c],
                 self._top, self._D, self._D_scale, self._Z]
        state["expressions"] = self.plant.serialize_expressions(exprs)
        state["chain_lengths"] = ([len(c) for c in chains], [len(c) for c in zsyms])
        return state

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        text, (chain_lengths, zsym_lengths) = state.pop("expressions"), state.pop("chain_lengths")
        self.__dict__.update(state)
        plant = self.plant
        exprs = iter(plant.deserialize_expressions(text))
        self._x, self._u, self._psym = plant.x_sym, plant.u_sym, plant.p_sym
        self._exprs = [next(exprs) for _ in self.outputs]
        self._derivs = [[next(exprs) for _ in range(n)] for n in chain_lengths]
        self._zsyms = {o: [next(exprs) for _ in range(n)] for o, n in zip(self.outputs, zsym_lengths)}
        self._top, self._D, self._D_scale, self._Z = (next(exprs) for _ in range(4))

    def __repr__(self) -> str:
        return (f"FlatSystem({self.plant.name!r}, outputs={list(self.outputs)}, inputs={list(self.inputs)}, "
                f"relative_degrees={self.relative_degrees})")
