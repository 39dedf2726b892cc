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

import numpy as np

from harpy.errors import InputError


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
        # P and G are fixed here (read-only): what is derived from them is kept.
        self.P.flags.writeable = self.G.flags.writeable = False
        self._GPG = float(self.G @ P @ self.G)
        self._P_floats, self._G_floats = P.tolist(), self.G.tolist()
        self.w: float | None = None
        # Per read-only c_x (a controller passes the same at every sample): the rows'
        # denominators of eq. (10) and their margins' slope in w, c_x G + c_w.
        self._rows: tuple[np.ndarray, np.ndarray, list[float], list[float]] | None = None

    def steady_state(self, w: float) -> np.ndarray:
        """x_w = G w."""
        return self.G * w

    def lyapunov(self, x: np.ndarray, w: float) -> float:
        error = x - self.G * w
        return float(error @ self.P @ error)

    def gamma(self, constraints: LinearConstraints, w: float) -> np.ndarray:
        """Gamma_i(w), eq. (10): squared P-distance from x_w to each constraint boundary."""
        denominator, slope = map(np.array, self._row_terms(constraints))
        # The margins at x_w: c_x G w + c_w w + c_lim.
        return np.maximum(slope * w + constraints.c_lim, 0.0) ** 2 / denominator

    def _row_terms(self, constraints: LinearConstraints) -> tuple[list[float], list[float]]:
        """c_i P^-1 c_i^T of eq. (10) and c_x,i G + c_w,i, the same for every w (Python
        floats)."""
        c_x, c_w = constraints.c_x, constraints.c_w
        if self._rows is not None and self._rows[0] is c_x and self._rows[1] is c_w:
            return self._rows[2:]
        terms = (np.einsum("ij,jk,ik->i", c_x, self.P_inv, c_x).tolist(),
                 (c_x @ self.G + c_w).tolist())
        if not (c_x.flags.writeable or c_w.flags.writeable):
            self._rows = (c_x, c_w, *terms)
        return terms

    def reset(self, w: float) -> None:
        self.w = float(w)

    def update(self, x: np.ndarray, r: float, constraints: LinearConstraints) -> ErgStep:
        """One sample: move w toward r as far as invariance allows (eq. 12)."""
        if self.w is None:
            raise InputError("call reset(w) before the first update")
        w = self.w
        gamma_at, lyapunov_at = self._sample_functions(x, constraints, w)
        gamma, lyapunov = gamma_at(w), lyapunov_at(w)
        distance = r - w
        field = distance / max(abs(distance), self.eta)
        step = self.dt * self.kappa * max(gamma - lyapunov, 0.0) * field
        # Never overshoot r.
        if abs(step) > abs(distance):
            step = distance
        halvings = 0
        while step != 0.0:
            candidate = w + step
            at_candidate = gamma_at(candidate), lyapunov_at(candidate)
            if at_candidate[1] <= at_candidate[0]:
                gamma, lyapunov = at_candidate  # at the new w
                break
            step *= 0.5
            halvings += 1
            if halvings > 50:
                step = 0.0
        self.w = w + step
        active = abs(r - self.w) > 1e-9
        return ErgStep(w=self.w, gamma=gamma, lyapunov=lyapunov, active=active,
                       halvings=halvings)

    def _sample_functions(self, x: np.ndarray, constraints: LinearConstraints, w_0: float):
        """min_i Gamma_i(w) and V(x, w) of this sample as functions of w alone, on Python
        floats (a handful of numbers: cheaper than arrays): ``gamma``'s formula, and
        ``lyapunov``'s expanded about w_0 (exact there), V = e'Pe - 2 d G'Pe + d^2 G'PG with
        e = x - G w_0 and d = w - w_0, its terms once a sample."""
        denominator, slope = self._row_terms(constraints)
        rows = tuple(zip(slope, constraints.c_lim.tolist(), denominator, strict=True))
        x = np.asarray(x, dtype=float).tolist()
        error = [x_i - g_i * w_0 for x_i, g_i in zip(x, self._G_floats, strict=True)]
        ePe = GPe = 0.0
        for e_i, g_i, P_i in zip(error, self._G_floats, self._P_floats, strict=True):
            Pe_i = 0.0
            for p, e_j in zip(P_i, error, strict=True):
                Pe_i += p * e_j
            ePe += e_i * Pe_i
            GPe += g_i * Pe_i
        GPG = self._GPG

        def gamma_at(w: float) -> float:
            return min([max(a * w + c, 0.0) ** 2 / d for a, c, d in rows])

        def lyapunov_at(w: float) -> float:
            d = w - w_0
            return max(ePe - 2.0 * d * GPe + d * d * GPG, 0.0)

        return gamma_at, lyapunov_at
