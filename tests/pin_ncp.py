"""Frictional-contact NCP (Coulomb cone, de Saxce / "true" NCP) solved with Pinocchio 4.x's
own constraint solvers (pin.ADMMConstraintSolver, pin.PGSConstraintSolver).

Meant as an independent cross-check for a hand-written exact mode-enumeration solver.

Problem solved (per contact k, 3 rows, Pinocchio ordering (t1, t2, n) = normal LAST):
    sigma = G lambda + g
    lambda_k in K_mu_k = {||lambda_T|| <= mu_k lambda_N}
    sticking  : sigma_k = 0
    sliding   : ||lambda_T|| = mu lambda_N > 0, sigma_N = 0, sigma_T = -alpha lambda_T, alpha >= 0
    separating: lambda_k = 0, sigma_N >= 0
equivalently K ∋ lambda ⊥ sigma + [0, 0, mu ||sigma_T||] ∈ K* (de Saxce form), which is what
Pinocchio solves when settings.solve_ncp = True (the default).

Tested with pinocchio 4.1.0 (PyPI / cmeel wheel).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

# A universe-only model is enough: the solvers only use the constraint models for their
# residual size (3) and their constraint set (CoulombFrictionCone with the friction set by
# setFriction).  No kinematics (calc / jacobian) is ever evaluated by solve().
_DUMMY_MODEL = pin.Model()

# Settings that reach ~1e-12 on the unit tests (see test_pin_ncp.py).
# rel_tol = 0 for ADMM: its relative stop (small dx, dy, dz) can fire while the primal residual is
# still ~1e-9; with only the absolute test it reaches ~1e-12 in ~100-400 iterations.
ADMM_DEFAULTS = dict(abs_tol=1e-12, rel_tol=0.0, max_iterations=20_000, mu_prox=1e-6,
                     max_restarts=0, restart_tol=0.0)
# abs_tol = 0 for PGS: its absolute residuals are stale (see solve_coulomb_ncp); stop on the
# relative step test and re-run warm-started until the independent residual is met.
PGS_DEFAULTS = dict(abs_tol=0.0, rel_tol=1e-14, max_iterations=100_000,
                    max_restarts=1000, restart_tol=1e-13)


def _constraints(mu):
    cmodels = pin.StdVec_ConstraintModel()
    cdatas = pin.StdVec_ConstraintData()
    for m in mu:
        m = float(m)
        if not m >= 0.0:
            raise ValueError(f"friction coefficient must be >= 0, got {m}")
        cm = pin.PointContactConstraintModel(_DUMMY_MODEL, 0)
        cm.setFriction(m)
        cmodels.append(cm)  # implicit conversion to the pin.ConstraintModel variant (copy)
        cdatas.append(cm.createData())
    return cmodels, cdatas


def ncp_residual(G, g, mu, lam, rho=None):
    """Pinocchio-independent residual of the de Saxce NCP: max_k ||lam_k - P_K(lam_k - rho s_k)||
    with s = G lam + g + [0, 0, mu||sigma_T||].  Zero iff lam solves the Coulomb NCP.
    rho defaults to 1 / mean(diag G) to make it roughly scale invariant (units of lambda)."""
    G = np.asarray(G, float)
    g = np.asarray(g, float)
    lam = np.asarray(lam, float)
    if rho is None:
        d = np.mean(np.abs(np.diag(G)))
        rho = 1.0 / d if d > 0 else 1.0
    sig = G @ lam + g
    res = 0.0
    for k, m in enumerate(mu):
        lk = lam[3 * k:3 * k + 3]
        sk = sig[3 * k:3 * k + 3].copy()
        sk[2] += m * np.linalg.norm(sk[:2])
        y = lk - rho * sk
        res = max(res, np.linalg.norm(lk - _project_cone(y, m)))
    return res


def _project_cone(y, mu):
    """Euclidean projection onto {||y_T|| <= mu y_N} (normal last)."""
    t = np.linalg.norm(y[:2])
    n = y[2]
    if t <= mu * n:
        return y.copy()
    if mu * t <= -n:
        return np.zeros(3)
    a = (mu * t + n) / (1.0 + mu * mu)  # normal component of projection
    out = np.empty(3)
    out[2] = a
    out[:2] = (mu * a / t) * y[:2] if t > 0 else 0.0
    return out


def solve_coulomb_ncp(
    G: np.ndarray,
    g: np.ndarray,
    mu: list[float],
    solver: str = "admm",
    abs_tol: float | None = None,
    rel_tol: float | None = None,
    max_iterations: int | None = None,
    mu_prox: float | None = None,
    max_restarts: int | None = None,
    restart_tol: float | None = None,
    accept_tol: float = 1e-9,
    raise_if_not_converged: bool = True,
    return_info: bool = False,
):
    """Solve the 3-D Coulomb-friction NCP with Pinocchio's ADMM (default) or PGS solver.

    G: (3n x 3n) symmetric PSD Delassus matrix, g: (3n,) drift, mu: n friction coefficients.
    Ordering, per contact k: rows 3k, 3k+1 = tangential-1, tangential-2, row 3k+2 = NORMAL
    (Pinocchio's CoulombFrictionCone convention: ||lambda[0:2]|| <= mu lambda[2]).

    Returns lambda (3n,) such that lambda_k in K_mu_k, sigma = G lambda + g, and the Coulomb NCP
    complementarity holds (sticking: sigma_k = 0; sliding: tangential sigma opposite to
    tangential lambda, lambda on the cone boundary, sigma_N = 0; separating: lambda_k = 0,
    sigma_N >= 0).

    abs_tol / rel_tol: Pinocchio's absolute_{feasibility,complementarity}_tol and
    relative_{feasibility,complementarity}_tol (defaults in ADMM_DEFAULTS / PGS_DEFAULTS).
    All tolerances apply to the internally normalised problem (G / max|diag G|, g / max|g|),
    i.e. they are relative.  PGS only: while the Pinocchio-free residual ncp_residual() >
    restart_tol * max(1,|lambda|_inf), PGS is re-run warm-started from its last iterate (at most
    max_restarts times).  converged iff the final ncp_residual <= accept_tol * max(1,|lambda|_inf)
    (normalised); otherwise RuntimeError (if raise_if_not_converged).
    With return_info=True returns (lambda, info dict: converged, iterations, restarts, residual,
    sigma = G lambda + g in original units, Pinocchio's own residuals, scale = b/a).
    """
    G = np.ascontiguousarray(G, dtype=float)
    g = np.ascontiguousarray(g, dtype=float).reshape(-1)
    n = len(mu)
    if G.shape != (3 * n, 3 * n) or g.shape != (3 * n,):
        raise ValueError(f"shape mismatch: G {G.shape}, g {g.shape}, {n} contacts")
    if not np.allclose(G, G.T, rtol=0, atol=1e-12 * max(1.0, np.abs(G).max())):
        raise ValueError("G must be symmetric")
    G = 0.5 * (G + G.T)

    # Normalise: G = a Gh, g = b gh.  The Coulomb NCP is invariant under separate positive
    # scalings of lambda and sigma (cones, complementarity and the de Saxce term are positively
    # homogeneous), so lambda = (b / a) lambh with lambh solving (Gh, gh).  This makes the
    # solvers' *absolute* tolerances relative (without it ADMM never reaches 1e-12 on problems
    # with |g| ~ 1e3 and runs to max_iterations).
    a = float(np.max(np.abs(np.diag(G)))) if n else 1.0
    b = float(np.max(np.abs(g))) if n else 0.0
    if n == 0 or b == 0.0:
        lam = np.zeros(3 * n)  # g = 0: lambda = 0, sigma = 0 is a solution
        info = dict(converged=True, pin_converged=True, iterations=0, restarts=0,
                    sigma=G @ lam + g, residual=0.0, scale=0.0)
        return (lam, info) if return_info else lam
    if not a > 0.0:
        raise ValueError("G has an all-zero diagonal")
    scale = b / a
    G_orig, g_orig = G, g
    G, g = G / a, g / b

    cmodels, cdatas = _constraints(mu)
    solver = solver.lower()
    if solver == "admm":
        d = ADMM_DEFAULTS
        s = pin.ADMMSolverSettings()
        s.mu_prox = float(d["mu_prox"] if mu_prox is None else mu_prox)
        # defaults kept: admm_update_rule=OSQP, admm_proximal_rule=MANUAL, rho_init=None
        # (spectral guess), tau=0.5, tau_prox=1, ratio_primal_dual=10, anderson_capacity=0.
        sol = pin.ADMMConstraintSolver(3 * n)
        res = pin.ADMMSolverResult()
    elif solver == "pgs":
        d = PGS_DEFAULTS
        s = pin.PGSSolverSettings()
        s.over_relaxation = 1.0
        sol = pin.PGSConstraintSolver(3 * n)
        res = pin.PGSSolverResult()
    else:
        raise ValueError("solver must be 'admm' or 'pgs'")
    abs_tol = float(d["abs_tol"] if abs_tol is None else abs_tol)
    rel_tol = float(d["rel_tol"] if rel_tol is None else rel_tol)
    max_restarts = int(d["max_restarts"] if max_restarts is None else max_restarts)
    restart_tol = float(d["restart_tol"] if restart_tol is None else restart_tol)
    s.absolute_feasibility_tol = abs_tol
    s.absolute_complementarity_tol = abs_tol
    s.relative_feasibility_tol = rel_tol
    s.relative_complementarity_tol = rel_tol
    s.max_iterations = int(d["max_iterations"] if max_iterations is None else max_iterations)
    s.solve_ncp = True  # de Saxce correction -> true Coulomb NCP (False = CCP/"Anitescu")

    # Fresh operator for every solve(): ADMM calls updateDamping() on it in place (mu_prox + rho
    # end up on its diagonal, and matrix() then returns G + damping), and PGS reads the matrix
    # *with* damping, so re-using an operator silently changes the problem.
    pin_converged = sol.solve(pin.DelassusOperatorDense(G), g, cmodels, cdatas, s, res)
    lam = np.array(res.retrieveConstraintImpulses())
    iterations = int(res.iterations)
    # PGS only: Pinocchio's PGS stopping residuals are computed per contact right after that
    # contact's own block update, i.e. before the other contacts move, so they are stale; when
    # the block update is exact (no in-block coupling, e.g. a flat rod) they are exactly 0 and
    # PGS "converges" after ONE Gauss-Seidel sweep with a wrong answer.  So: check with an
    # independent residual and continue warm-started.  (Not done for ADMM: warm-starting ADMM
    # from an accurate iterate makes it *worse*, rho collapses to rho_min and it stops early.)
    restarts = 0
    while (restarts < max_restarts
           and ncp_residual(G, g, mu, lam) > restart_tol * max(1.0, np.abs(lam).max())):
        restarts += 1
        res.setConstraintImpulseGuess(lam)
        pin_converged = sol.solve(pin.DelassusOperatorDense(G), g, cmodels, cdatas, s, res)
        lam = np.array(res.retrieveConstraintImpulses())
        iterations += int(res.iterations)
    residual = ncp_residual(G, g, mu, lam)  # of the normalised problem, i.e. relative to b/a
    converged = residual <= accept_tol * max(1.0, np.abs(lam).max())
    lam = scale * lam
    info = dict(
        converged=bool(converged),
        pin_converged=bool(pin_converged),
        iterations=iterations,
        restarts=restarts,
        pin_complementarity=float(res.complementarity),
        pin_primal_feasibility=float(res.primal_feasibility),
        pin_dual_feasibility=float(res.dual_feasibility),
        sigma=G_orig @ lam + g_orig,
        residual=residual,
        scale=scale,
    )
    if raise_if_not_converged and not converged:
        raise RuntimeError(f"Pinocchio {solver} did not converge: {info}")
    return (lam, info) if return_info else lam


def embed_planar(G2: np.ndarray, g2: np.ndarray, y_diag: np.ndarray | None = None):
    """Embed a planar (x, z) problem into 3-D cones, per contact (t1=x, t2=y, n=z).

    The y rows/columns get zero coupling, zero drift and a positive diagonal d_k (default: the
    contact's own tangential diagonal G2[2k, 2k], which keeps the conditioning unchanged and
    makes PGS's tangential step 1/min(Gxx, Gyy) exactly 1/Gxx).  Then sigma_y = d lambda_y, and
    every 3-D solution has lambda_y = 0: sticking needs sigma_y = 0; sliding needs
    (sigma_x, d lambda_y) = -alpha (lambda_x, lambda_y), alpha >= 0, so (d + alpha) lambda_y = 0;
    separating gives lambda = 0.  Dropping y then leaves exactly the planar Coulomb NCP
    (|lambda_x| <= mu lambda_z), so 3-D and planar solution sets coincide.  (With d = 0, i.e. the
    raw singular J M^-1 J^T, lambda_y would be undetermined when sticking.)"""
    G2 = np.asarray(G2, float)
    g2 = np.asarray(g2, float).reshape(-1)
    n = g2.size // 2
    if G2.shape != (2 * n, 2 * n) or g2.size != 2 * n:
        raise ValueError(f"shape mismatch: G2 {G2.shape}, g2 {g2.shape}")
    idx = np.array([[3 * k, 3 * k + 2] for k in range(n)]).reshape(-1)  # x, z rows in 3-D
    G3 = np.zeros((3 * n, 3 * n))
    G3[np.ix_(idx, idx)] = G2
    g3 = np.zeros(3 * n)
    g3[idx] = g2
    if y_diag is None:
        scale = np.max(np.abs(np.diag(G2))) if G2.size else 1.0
        scale = scale if scale > 0 else 1.0
        y_diag = np.array([G2[2 * k, 2 * k] if G2[2 * k, 2 * k] > 0 else scale for k in range(n)])
    y_diag = np.broadcast_to(np.asarray(y_diag, float), (n,))
    if np.any(y_diag <= 0):
        raise ValueError("y diagonal must be > 0")
    for k in range(n):
        G3[3 * k + 1, 3 * k + 1] = y_diag[k]
    return G3, g3, idx


def solve_planar_coulomb_ncp(G2: np.ndarray, g2: np.ndarray, mu: list[float],
                             **kwargs) -> np.ndarray:
    """G2 (2n x 2n) and g2 (2n) in per-contact (tangential x, normal z) order; returns lambda (2n)
    in the same order.  Planar cone: |lambda_x| <= mu lambda_z.  kwargs go to solve_coulomb_ncp
    (solver='admm'|'pgs', abs_tol, rel_tol, max_iterations, mu_prox, return_info, ...)."""
    G3, g3, idx = embed_planar(G2, g2)
    if len(mu) != g3.size // 3:
        raise ValueError("len(mu) must equal the number of contacts")
    out = solve_coulomb_ncp(G3, g3, mu, **kwargs)
    if kwargs.get("return_info"):
        lam3, info = out
        info["lambda_y"] = lam3[1::3].copy()
        return lam3[idx], info
    return out[idx]
