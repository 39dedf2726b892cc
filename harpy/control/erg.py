"""The explicit reference governor (ERG) of Garone & Nicotra (2016), paper section II-E.

For a system whose closed loop tracks a constant reference w with the Lyapunov function
``V = (x - x_w)^T P (x - x_w)`` (non-increasing while w is held), and linear constraints

    c_x,i x + c_w,i w + c_lim,i >= 0,                                         (eq. 7)

the sublevel set ``V <= Gamma(w)``, ``Gamma = min_i Gamma_i``,

    Gamma_i(w) = max(0, c_x,i x_w + c_w,i w + c_lim,i)^2 / (c_x,i P^-1 c_x,i^T),  (eq. 10)

lies inside every constraint, so a state in it stays feasible while w is held. The ERG
moves w toward the desired reference r along the navigation field
``(r - w) / max(|r - w|, eta)`` at the rate ``kappa (Gamma - V)`` (eq. 12).

Discrete time: each update is checked and halved until ``V(x, w+) <= Gamma(w+)``, so the
state stays in the new invariant set whatever the step (halving ends at ``w+ = w``, which
satisfies it because the previous update did). Without the halving, the invariance holds
when ``kappa dt (L_Gamma + L_V) <= 1`` with L the Lipschitz constants in w of sqrt(Gamma)
and sqrt(V) over the operating range; the halving makes the guarantee hold for any kappa.
"""

from __future__ import annotations

from typing import NamedTuple

import casadi as ca
import numpy as np

from harpy.dynamics.kernel import Kernel, KernelSymbols, make_kernel
from harpy.errors import InputError

# An update halved this many times without reaching V <= Gamma leaves w where it was.
MAX_HALVINGS = 50


class LinearConstraints(NamedTuple):
    """Rows of ``c_x x + c_w w + c_lim >= 0`` (scalar reference w)."""

    c_x: np.ndarray    # (n_c, n_x)
    c_w: np.ndarray    # (n_c,)
    c_lim: np.ndarray  # (n_c,)
    names: tuple[str, ...] = ()

    def margins(self, x: np.ndarray, w: float) -> np.ndarray:
        """Each constraint's value (>= 0 when satisfied)."""
        return self.c_x @ x + self.c_w * w + self.c_lim


class ErgStep(NamedTuple):
    w: float
    gamma: float
    lyapunov: float
    active: bool        # the governor held w away from r this step
    halvings: int

    @classmethod
    def of_numbers(cls, w: float, gamma: float, lyapunov: float, active: float,
                   halvings: float) -> ErgStep:
        """From ``governed_step`` evaluated by a kernel, whose outputs are all floats."""
        return cls(w, gamma, lyapunov, bool(active), int(halvings))


class ExplicitReferenceGovernor:
    """ERG for a scalar reference whose steady state is x_w = G w (``steady_state`` G,
    default [1, 0, ...]: the first state tracks w)."""

    def __init__(self, P: np.ndarray, kappa: float, eta: float, dt: float,
                 steady_state: np.ndarray | None = None):
        P = np.array(P, dtype=float)  # a copy: it is made read-only below
        if P.ndim != 2 or P.shape[0] != P.shape[1] or np.linalg.eigvalsh(P).min() <= 0:
            raise InputError("P must be a symmetric positive definite matrix")
        if kappa <= 0 or eta <= 0 or dt <= 0:
            raise InputError("kappa, eta and dt must be positive")
        self.P, self.P_inv = P, np.linalg.inv(P)
        self.kappa, self.eta, self.dt = float(kappa), float(eta), float(dt)
        try:
            self.G = (np.eye(P.shape[0])[0] if steady_state is None
                      else np.array(steady_state, dtype=float))
        except (TypeError, ValueError):
            self.G = None
        if self.G is None or self.G.shape != (P.shape[0],):
            raise InputError(f"steady_state must be a vector G of {P.shape[0]} numbers, the"
                             f" steady state x_w = G w; got {steady_state!r}")
        # P and G are fixed (read-only): ``update``'s kernels are made of them.
        self.P.flags.writeable = self.G.flags.writeable = False
        self.w: float | None = None  # the governed reference, set by ``reset``
        # ``update`` evaluates ``governed_step`` as a kernel, one per number of constraint
        # rows.
        self._updates: dict[int, Kernel] = {}

    def steady_state(self, w: float) -> np.ndarray:
        """x_w = G w."""
        return self.G * w

    def lyapunov(self, x: np.ndarray, w: float) -> float:
        error = x - self.G * w
        return float(error @ self.P @ error)

    def gamma(self, constraints: LinearConstraints, w: float) -> np.ndarray:
        """Gamma_i(w), eq. (10): squared P-distance from x_w to each constraint boundary."""
        c_x = constraints.c_x
        denominator = np.einsum("ij,jk,ik->i", c_x, self.P_inv, c_x)
        slope = c_x @ self.G + constraints.c_w  # the margins at x_w: c_x G w + c_w w + c_lim
        return np.maximum(slope * w + constraints.c_lim, 0.0) ** 2 / denominator

    def reset(self, w: float) -> None:
        self.w = float(w)

    def update(self, x: np.ndarray, r: float, constraints: LinearConstraints) -> ErgStep:
        """One sample: move w toward r as far as invariance allows (eq. 12)."""
        if self.w is None:
            raise InputError("call reset(w) before the first update")
        rows, columns = np.shape(constraints.c_x)
        if columns != self.G.size:
            raise InputError(f"the constraints' c_x has {columns} columns; this governor's"
                             f" state has {self.G.size}")
        if rows not in self._updates:
            self._updates[rows] = make_kernel("erg_update", lambda: self._symbols(rows),
                                              compile=False)
        # CasADi holds a matrix column by column.
        step = ErgStep.of_numbers(*self._updates[rows](
            x, r, self.w, np.ravel(constraints.c_x, order="F"), constraints.c_w,
            constraints.c_lim))
        self.w = step.w
        return step

    def _symbols(self, rows: int) -> KernelSymbols:
        """``update``'s step for ``rows`` constraints, on CasADi's virtual machine (a
        governor's numbers are its own: not worth a compile)."""
        columns = self.G.size
        x, r, w = ca.SX.sym("x", columns), ca.SX.sym("r"), ca.SX.sym("w")
        c_x, c_w, c_lim = (ca.SX.sym("c_x", rows, columns), ca.SX.sym("c_w", rows),
                           ca.SX.sym("c_lim", rows))
        step = governed_step(self.P, self.G, self.kappa, self.eta, self.dt, x, r, w,
                             LinearConstraints(c_x, c_w, c_lim))
        return KernelSymbols([x, r, w, c_x, c_w, c_lim], list(step),
                             ["x", "r", "w", "c_x", "c_w", "c_lim"], list(ErgStep._fields))


def governed_step(P, G, kappa: float, eta: float, dt: float, x, r, w,
                  constraints: LinearConstraints) -> ErgStep:
    """One ERG sample from w in CasADi symbols (any argument but the steady state G may be
    a symbol): w moves toward r along the navigation field
    at the rate kappa (Gamma - V), eq. (12), never past r, and the move is halved until
    V(x, w+) <= Gamma(w+), at most MAX_HALVINGS times (then w stays). Gamma is eq. (10);
    V is expanded about w, exact there: V = e'Pe - 2 d G'Pe + d^2 G'PG, e = x - G w, d the
    move. ``active`` and ``halvings`` are 1/0 and a count, as numbers."""
    P, G = ca.SX(P), ca.DM(G)
    c_x, c_w, c_lim = (ca.SX(part) for part in constraints[:3])
    # Each row's c_i P^-1 c_i^T and its margin's slope in w at x_w = G w, c_x G + c_w.
    denominators = ca.sum2(ca.solve(P, c_x.T).T * c_x)
    slopes = c_x @ G + c_w
    error = x - G * w
    Pe = P @ error
    ePe, GPe, GPG = error.T @ Pe, G.T @ Pe, G.T @ P @ G

    def gamma_at(candidate):
        return ca.mmin(ca.fmax(slopes * candidate + c_lim, 0.0) ** 2 / denominators)

    def lyapunov_at(candidate):
        d = candidate - w
        return ca.fmax(ePe - 2.0 * d * GPe + d * d * GPG, 0.0)

    gamma, lyapunov = gamma_at(w), lyapunov_at(w)
    distance = r - w
    field = distance / ca.fmax(ca.fabs(distance), eta)
    step = dt * kappa * ca.fmax(gamma - lyapunov, 0.0) * field
    step = ca.if_else(ca.fabs(step) > ca.fabs(distance), distance, step)
    # The first of step, step / 2, step / 4, ... that keeps V <= Gamma, from the last back.
    move, halvings = ca.SX(0.0), ca.SX(MAX_HALVINGS + 1)
    for k in reversed(range(MAX_HALVINGS + 1)):
        candidate_move = step * 0.5**k
        gamma_k, lyapunov_k = gamma_at(w + candidate_move), lyapunov_at(w + candidate_move)
        keeps = lyapunov_k <= gamma_k
        move = ca.if_else(keeps, candidate_move, move)
        halvings = ca.if_else(keeps, k, halvings)
        gamma = ca.if_else(keeps, gamma_k, gamma)
        lyapunov = ca.if_else(keeps, lyapunov_k, lyapunov)
    halvings = ca.if_else(step == 0.0, 0.0, halvings)  # no move to halve
    governed = w + move
    return ErgStep(w=governed, gamma=gamma, lyapunov=lyapunov,
                   active=ca.fabs(r - governed) > 1e-9, halvings=halvings)
