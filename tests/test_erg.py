"""The explicit reference governor: invariance, convergence and Gamma_i, property-based on
the VLIP radial closed loop m l'' = -m Kp (l - w) - m Kd l' (u_v = u_g + that)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from harpy.control.erg import ExplicitReferenceGovernor, LinearConstraints

MASS, KP, KD, DT = 0.7, 1600.0, 80.0, 1e-3
GRAVITY_TERM = 6.6          # N, held
FORCE = (1.0, 12.0)         # N
LENGTH = (0.30, 0.50)       # m
P = np.diag([MASS * KP, MASS])
CONSTRAINTS = LinearConstraints(
    c_x=np.array([[MASS * KP, MASS * KD], [-MASS * KP, -MASS * KD], [-1.0, 0.0], [1.0, 0.0]]),
    c_w=np.array([-MASS * KP, MASS * KP, 0.0, 0.0]),
    c_lim=np.array([FORCE[1] - GRAVITY_TERM, GRAVITY_TERM - FORCE[0], LENGTH[1], -LENGTH[0]]))
AUGMENTED = np.zeros((3, 3))
AUGMENTED[:2, :2] = [[0.0, 1.0], [-KP, -KD]]
AUGMENTED[1, 2] = KP
TRANSITION = expm(AUGMENTED * DT)


def governor(kappa=2000.0):
    return ExplicitReferenceGovernor(P, kappa=kappa, eta=0.002, dt=DT)


def run(x0, w0, r, steps=400, kappa=2000.0):
    erg = governor(kappa)
    erg.reset(w0)
    x, history = np.array(x0, dtype=float), []
    for _ in range(steps):
        step = erg.update(x, r, CONSTRAINTS)
        history.append((x.copy(), step))
        x = (TRANSITION @ np.array([x[0], x[1], step.w]))[:2]
    return history


def inside_start(data, w0):
    """A state in the invariant set {V <= Gamma(w0)}, drawn on its ellipse's interior."""
    erg = governor()
    gamma = float(erg.gamma(CONSTRAINTS, w0).min())
    radius = data.draw(st.floats(0.0, 0.999))
    angle = data.draw(st.floats(0.0, 2 * np.pi))
    scale = np.sqrt(radius * gamma)
    return np.array([w0 + scale * np.cos(angle) / np.sqrt(P[0, 0]),
                     scale * np.sin(angle) / np.sqrt(P[1, 1])])


@settings(max_examples=25, deadline=None)
@given(data=st.data(), w0=st.floats(0.33, 0.47), r=st.floats(0.25, 0.60),
       kappa=st.sampled_from([50.0, 2000.0, 1e6]))
def test_no_constraint_is_ever_violated(data, w0, r, kappa):
    x0 = inside_start(data, w0)
    for x, step in run(x0, w0, r, steps=200, kappa=kappa):
        assert np.all(CONSTRAINTS.margins(x, step.w) >= -1e-9)
        # The discretised update never leaves the invariant set.
        assert step.lyapunov <= step.gamma * (1 + 1e-9) + 1e-15


@settings(max_examples=15, deadline=None)
@given(data=st.data(), w0=st.floats(0.34, 0.46), r=st.floats(0.34, 0.46))
def test_w_converges_to_a_feasible_constant_reference(data, w0, r):
    # The stiff force constraint (m Kp = 1120 N/m) lets w move about 4 mm per 0.1 s: the
    # longest move (0.12 m) takes 3.1 s.
    history = run(inside_start(data, w0), w0, r, steps=4000, kappa=1e5)
    assert history[-1][1].w == pytest.approx(r, abs=1e-6)


def test_w_stops_at_the_boundary_for_an_infeasible_reference():
    history = run(np.array([0.45, 0.0]), 0.45, 0.70, steps=3000, kappa=1e5)
    assert history[-1][1].w <= LENGTH[1] + 1e-12
    assert history[-1][1].w > LENGTH[1] - 0.01


@settings(max_examples=15, deadline=None)
@given(w=st.floats(0.31, 0.49))
def test_gamma_is_the_p_distance_to_each_constraint_boundary(w):
    """Brute force: the least V on each boundary line c_x x + c_w w + c_lim = 0."""
    erg = governor()
    gamma = erg.gamma(CONSTRAINTS, w)
    x_w = np.array([w, 0.0])
    for i in range(4):
        c = CONSTRAINTS.c_x[i]
        offset = CONSTRAINTS.c_w[i] * w + CONSTRAINTS.c_lim[i]
        # Points on the line: x = x0 + t * d, c . x0 = -offset, d perpendicular to c.
        x0 = -offset * c / (c @ c)
        d = np.array([-c[1], c[0]])
        t = np.linspace(-2.0, 2.0, 200_001) * (1.0 + abs(x0 @ d)) / np.linalg.norm(d)
        points = x0 + np.outer(t, d)
        errors = points - x_w
        brute = np.min(np.einsum("ij,jk,ik->i", errors, P, errors))
        assert gamma[i] == pytest.approx(brute, rel=1e-4, abs=1e-12)


def test_erg_rejects_bad_settings():
    from harpy.errors import InputError

    with pytest.raises(InputError):
        ExplicitReferenceGovernor(-P, kappa=1.0, eta=0.1, dt=DT)
    with pytest.raises(InputError):
        governor().update(np.zeros(2), 0.4, CONSTRAINTS)


def test_each_step_reports_gamma_and_v_of_the_public_formulas():
    """The update's fast per-sample functions against gamma() and lyapunov(), with a
    steady state other than the default [w, 0]."""
    rng = np.random.default_rng(3)
    for G in (None, np.array([1.0, 0.2])):
        erg = ExplicitReferenceGovernor(P, kappa=2000.0, eta=0.002, dt=DT, steady_state=G)
        erg.reset(0.40)
        for _ in range(50):
            x = np.array([rng.uniform(0.35, 0.45), rng.normal(0, 0.05)])
            step = erg.update(x, rng.uniform(0.3, 0.5), CONSTRAINTS)
            assert step.lyapunov == pytest.approx(erg.lyapunov(x, step.w), rel=1e-12,
                                                  abs=1e-18)
            assert step.gamma == pytest.approx(float(erg.gamma(CONSTRAINTS, step.w).min()),
                                               rel=1e-12, abs=1e-18)


def test_a_steady_state_that_is_not_a_vector_is_refused():
    from harpy.errors import InputError

    for bad in (lambda w: np.array([w, 0.0]), np.ones(3)):
        with pytest.raises(InputError, match="steady_state must be a vector G of 2"):
            ExplicitReferenceGovernor(P, kappa=1.0, eta=0.1, dt=DT, steady_state=bad)


def test_constraints_on_another_state_size_are_refused():
    from harpy.errors import InputError

    erg = governor()
    erg.reset(0.4)
    wide = CONSTRAINTS._replace(c_x=np.hstack([CONSTRAINTS.c_x, np.ones((4, 1))]))
    with pytest.raises(InputError, match="c_x has 3 columns; this governor's state has 2"):
        erg.update(np.zeros(2), 0.4, wide)
