"""Unilateral Coulomb point contacts in a plane, solved exactly by enumerating their modes.

A planar point contact on the ground is in one of three modes at every instant:

- ``stick``: it does not move, ``sigma = 0``, its force inside the static cone
  ``|lambda_T| <= mu_s lambda_N``, ``lambda_N >= 0``;
- ``slide``: it keeps the ground, ``sigma_N = 0``, with kinetic friction against its slip,
  ``lambda_T = -mu_k lambda_N sign(slip)``, ``lambda_N >= 0``;
- ``separate``: it leaves the ground, ``lambda = 0``, ``sigma_N >= 0``.

``sigma = G lambda + b`` is the contacts' response: G is the Delassus matrix
``J M^-1 J^T`` (rows tangential, normal for each contact, ``LOCAL_WORLD_ALIGNED``) and b what
the contacts do with no contact force. The same problem serves two levels:

- acceleration (a contact at rest on the ground): sigma is the contact-point acceleration,
  ``b = J a_free + dJ v (+ d J v)``, lambda a force in N;
- impulse (an impact, no restitution): sigma is the contact-point velocity after the impact,
  ``b = J v^-``, lambda an impulse in N s. Such an impact never adds kinetic energy:
  ``dK = lambda^T sigma - lambda^T G lambda / 2``, and ``lambda^T sigma <= 0`` in every mode.

With two contacts there are at most 4 x 4 candidate combinations (stick, slide either way,
separate), each a linear solve of at most 4 unknowns; the first that satisfies every sign
condition is the solution. Candidates are tried with fewer non-sticking contacts first, so
that static friction wins where both sticking and sliding would be consistent (mu_k < mu_s).
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import numpy as np

from harpy.errors import InputError, SolverError

STICK, SLIDE, SEPARATE = "stick", "slide", "separate"
MODES = (STICK, SLIDE, SEPARATE)
# Relative tolerance of the sign conditions: round-off of a 4x4 solve is ~1e-15 relative.
SIGN_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Friction:
    """Static and kinetic Coulomb coefficients (dimensionless), 0 <= mu_k <= mu_s."""

    mu_s: float
    mu_k: float

    def __post_init__(self) -> None:
        if not 0.0 <= self.mu_k <= self.mu_s:
            raise InputError(f"friction mu_k = {self.mu_k}, mu_s = {self.mu_s}: need"
                             " 0 <= mu_k <= mu_s (kinetic friction is at most static)")


@dataclass(frozen=True)
class ContactMode:
    """One contact's mode; ``direction`` is the sign of the slip (+1 along +x, -1) when
    sliding, 0 otherwise."""

    mode: str
    direction: int = 0


class NoConsistentModeError(SolverError):
    """No combination of contact modes satisfies the complementarity conditions."""


@dataclass(frozen=True)
class ContactSolution:
    """The modes, the contact forces (or impulses) ``lambda`` and the response ``sigma``,
    each (2n,) ordered tangential, normal per contact."""

    modes: tuple[ContactMode, ...]
    forces: np.ndarray
    sigma: np.ndarray


def _candidates(slip: int) -> tuple[ContactMode, ...]:
    """The modes a contact can take: at rest, any; already sliding (``slip`` = +-1), it
    slides on the same way or leaves (a slip that stops is an event of the integrator)."""
    if slip:
        return ContactMode(SLIDE, slip), ContactMode(SEPARATE)
    return (ContactMode(STICK), ContactMode(SLIDE, 1), ContactMode(SLIDE, -1),
            ContactMode(SEPARATE))


# Force bases kept (force_basis): up to two planar feet have at most 20 mode tuples (stick,
# slide either way or separate, each), times the floors (mu_k) walked lately; more would
# only hold old floors.
FORCE_BASES_KEPT = 256


@functools.lru_cache(maxsize=FORCE_BASES_KEPT)
def force_basis(modes: tuple[ContactMode, ...], mu_k: float) -> tuple[np.ndarray, np.ndarray]:
    """(E, R): lambda = E z over the free unknowns z of ``modes``, and R the rows of sigma
    held at zero (stick: both, slide: the normal one). Kept for the modes and mu_k asked
    last (the integrator asks at every stage of every step), so read-only."""
    n = len(modes)
    basis_columns, held_rows = [], []
    for k, contact in enumerate(modes):
        t, normal = 2 * k, 2 * k + 1
        if contact.mode == STICK:
            for row in (t, normal):
                column = np.zeros(2 * n)
                column[row] = 1.0
                basis_columns.append(column)
            held_rows += [t, normal]
        elif contact.mode == SLIDE:
            column = np.zeros(2 * n)
            column[normal] = 1.0
            column[t] = -mu_k * contact.direction
            basis_columns.append(column)
            held_rows.append(normal)
    E = np.array(basis_columns).T if basis_columns else np.zeros((2 * n, 0))
    R = np.array(held_rows, dtype=int)
    E.flags.writeable = R.flags.writeable = False
    return E, R


def solve_modes(G: np.ndarray, b: np.ndarray, modes: tuple[ContactMode, ...],
                friction: Friction) -> np.ndarray:
    """lambda (2n,) of the given modes: sigma = G lambda + b zero on the held rows."""
    E, R = force_basis(modes, friction.mu_k)
    if not R.size:
        return np.zeros(len(b))
    # Least squares of least norm: contacts whose rows repeat (two ends of a rigid rod on
    # the ground) make this singular, with a family of solutions; the least-norm one splits
    # the tangential force evenly. A mode with no solution leaves a residual.
    A, rhs = G[R] @ E, -b[R]
    z = np.linalg.lstsq(A, rhs, rcond=1e-12)[0]
    if np.abs(A @ z - rhs).max(initial=0.0) > 1e-9 * (1.0 + np.abs(rhs).max()):
        raise np.linalg.LinAlgError("these modes cannot hold the contacts")
    return E @ z


def _consistent(modes: tuple[ContactMode, ...], slips: tuple[int, ...], forces: np.ndarray,
                sigma: np.ndarray, friction: Friction, tolerance: float) -> bool:
    for k, (contact, slip) in enumerate(zip(modes, slips, strict=True)):
        tangential, normal = forces[2 * k], forces[2 * k + 1]
        if contact.mode == STICK:
            if normal < -tolerance or abs(tangential) > friction.mu_s * normal + tolerance:
                return False
        elif contact.mode == SLIDE:
            # Starting from rest, the contact must move the way its friction opposes.
            if normal < -tolerance or (not slip and
                                       contact.direction * sigma[2 * k] < -tolerance):
                return False
        elif sigma[2 * k + 1] < -tolerance:
            return False
    return True


def solve_contacts(G: np.ndarray, b: np.ndarray, friction: Friction,
                   slips: tuple[int, ...] | None = None) -> ContactSolution:
    """The complementarity solution of ``sigma = G lambda + b`` for n planar contacts, by
    exact enumeration of their modes. ``slips[k]`` is the sign of contact k's present slip
    (0 at rest)."""
    n = len(b) // 2
    slips = tuple(slips) if slips is not None else (0,) * n
    if G.shape != (2 * n, 2 * n) or len(slips) != n:
        raise InputError(f"contact problem of sizes G {G.shape}, b {b.shape}, slips"
                         f" {len(slips)}: need G (2n, 2n), b (2n,), n slips")
    scale = 1.0 + float(np.abs(b).max(initial=0.0))
    combinations = sorted(itertools.product(*(_candidates(s) for s in slips)),
                          key=lambda modes: sum(m.mode != STICK for m in modes))
    for modes in combinations:
        try:
            forces = solve_modes(G, b, modes, friction)
        except np.linalg.LinAlgError:
            continue
        sigma = G @ forces + b
        tolerance = SIGN_TOLERANCE * (scale + float(np.abs(forces).max(initial=0.0)))
        if _consistent(modes, slips, forces, sigma, friction, tolerance):
            return ContactSolution(modes=modes, forces=forces, sigma=sigma)
    raise NoConsistentModeError(
        f"no stick/slide/separate combination of the {n} contacts is consistent (a Painleve"
        f" configuration, or a singular Delassus matrix, condition {np.linalg.cond(G):.2e})")
