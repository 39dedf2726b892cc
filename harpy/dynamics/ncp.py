"""The frictional-contact problem of 3-D point contacts, solved by Pinocchio's own
``ADMMConstraintSolver`` (the true Coulomb NCP, de Saxce's form).

Per contact k, three rows in the contact's ``LOCAL_WORLD_ALIGNED`` axes (x, y tangential, z
normal, as Pinocchio's cone orders them):

    sigma = G lambda + g,  lambda_k in {||lambda_T|| <= mu_k lambda_N},
    stick: sigma_k = 0; slide: lambda_k on the cone's edge, sigma_T against lambda_T,
    sigma_N = 0; separate: lambda_k = 0, sigma_N >= 0.

Measured with pin 4.1.0: ADMM writes its damping into the Delassus operator in place, so
every solve gets a fresh one; its relative stopping test can fire at a 1e-9 residual, so
only the absolute test is used, on a problem scaled to unit size (the NCP is unchanged by
scaling lambda and sigma separately); the answer is verified by a residual of its own.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from harpy.dynamics.coulomb import SEPARATE, SLIDE, STICK
from harpy.errors import SolverError

# A universe-only model: the solver reads only the constraint models' size and cone.
_MODEL = pin.Model()
TOLERANCE = 1e-12       # absolute, on the scaled problem
ACCEPT = 1e-9           # the independent residual, relative to the largest force
# ADMM meets the NCP to ~1e-12 of the problem's scale: a normal force or a contact velocity
# below this fraction of it is zero when the mode is read off.
MODE_TOLERANCE = 1e-7


def _project_cone(y: np.ndarray, mu: float) -> np.ndarray:
    """Euclidean projection onto {||y_T|| <= mu y_N} (normal last)."""
    tangential, normal = np.linalg.norm(y[:2]), y[2]
    if tangential <= mu * normal:
        return y.copy()
    if mu * tangential <= -normal:
        return np.zeros(3)
    on_edge = (mu * tangential + normal) / (1.0 + mu * mu)
    return np.concatenate([(mu * on_edge / tangential) * y[:2], [on_edge]])


def ncp_residual(G: np.ndarray, g: np.ndarray, mu: list[float], forces: np.ndarray) -> float:
    """max_k ||lambda_k - P_K(lambda_k - rho s_k)||, s = sigma + mu ||sigma_T|| e_N: zero
    exactly when ``forces`` solve the Coulomb NCP."""
    rho = 1.0 / max(float(np.mean(np.abs(np.diag(G)))), 1e-300)
    sigma = G @ forces + g
    worst = 0.0
    for k, mu_k in enumerate(mu):
        s = sigma[3 * k:3 * k + 3].copy()
        s[2] += mu_k * np.linalg.norm(s[:2])
        force = forces[3 * k:3 * k + 3]
        worst = max(worst, float(np.linalg.norm(force - _project_cone(force - rho * s, mu_k))))
    return worst


def solve_coulomb_ncp(G: np.ndarray, g: np.ndarray, mu: list[float]) -> np.ndarray:
    """lambda (3n,) of the Coulomb NCP of n contacts (rows x, y, z each), by Pinocchio's
    ADMM; ``mu[k]`` is contact k's coefficient. SolverError if it does not converge."""
    n = len(mu)
    G = 0.5 * (np.asarray(G, dtype=float) + np.asarray(G, dtype=float).T)
    g = np.asarray(g, dtype=float)
    scale_G = float(np.max(np.abs(np.diag(G))))
    scale_g = float(np.max(np.abs(g), initial=0.0))
    if scale_g == 0.0:
        return np.zeros(3 * n)
    constraint_models = pin.StdVec_ConstraintModel()
    constraint_datas = pin.StdVec_ConstraintData()
    for mu_k in mu:
        constraint = pin.PointContactConstraintModel(_MODEL, 0)
        constraint.setFriction(float(mu_k))
        constraint_models.append(constraint)
        constraint_datas.append(constraint.createData())
    settings = pin.ADMMSolverSettings()
    settings.absolute_feasibility_tol = settings.absolute_complementarity_tol = TOLERANCE
    settings.relative_feasibility_tol = settings.relative_complementarity_tol = 0.0
    settings.max_iterations = 20_000
    settings.mu_prox = 1e-6
    settings.solve_ncp = True
    solver, result = pin.ADMMConstraintSolver(3 * n), pin.ADMMSolverResult()
    solver.solve(pin.DelassusOperatorDense(G / scale_G), g / scale_g, constraint_models,
                 constraint_datas, settings, result)
    forces = np.array(result.retrieveConstraintImpulses()) * (scale_g / scale_G)
    residual = ncp_residual(G, g, mu, forces)
    if residual > ACCEPT * max(float(np.abs(forces).max()), scale_g / scale_G):
        raise SolverError(f"Pinocchio's ADMM left a contact residual of {residual:.1e}")
    return forces


def contact_modes(forces: np.ndarray, sigma: np.ndarray) -> tuple[str, ...]:
    """Each contact's mode read off an NCP solution: no normal force, it separates; no
    velocity (or acceleration), it sticks; else it slides."""
    scale = MODE_TOLERANCE * max(1.0, float(np.abs(forces).max()), float(np.abs(sigma).max()))
    modes = []
    for force, response in zip(forces.reshape(-1, 3), sigma.reshape(-1, 3), strict=True):
        modes.append(SEPARATE if force[2] <= scale else
                     STICK if np.linalg.norm(response) <= scale else SLIDE)
    return tuple(modes)

