"""Unilateral Coulomb contacts: closed forms (a point mass on a slope, a rod landing flat),
the exact mode enumeration against Pinocchio's own NCP solver, energy at impacts, and the
contact-faithful plant against the pinned SS and DS models it must reproduce."""

import numpy as np
import pinocchio as pin
import pytest
from conftest import ss_measurement
from scipy.optimize import brentq

from harpy.control.gait import load_gait
from harpy.control.hzd import HzdController
from harpy.dynamics.contact import PointContacts
from harpy.dynamics.contact_model import initial_ground
from harpy.dynamics.coulomb import SEPARATE, SLIDE, STICK, Friction, solve_contacts
from harpy.dynamics.integration import rk4_step
from harpy.dynamics.ncp import solve_coulomb_ncp
from harpy.dynamics.touchdown import touchdown_reset
from harpy.errors import InputError
from harpy.sim.hybrid import HybridSimulator
from harpy.sim.plant import ContactPlant, PlantState

G = 9.81


def planar_body(mass: float, inertia: float, points: dict[str, float],
                gravity: np.ndarray) -> pin.Model:
    """A rigid body in the x-z plane (prismatic x, prismatic z, revolute y) with contact
    frames at x offsets ``points`` along its axis."""
    model = pin.Model()
    joint = 0
    for name, joint_model in (("x", pin.JointModelPX()), ("z", pin.JointModelPZ()),
                              ("pitch", pin.JointModelRY())):
        joint = model.addJoint(joint, joint_model, pin.SE3.Identity(), name)
    model.appendBodyToJoint(joint, pin.Inertia(mass, np.zeros(3),
                                               np.diag([inertia, inertia, inertia])),
                            pin.SE3.Identity())
    for name, offset in points.items():
        placement = pin.SE3(np.eye(3), np.array([offset, 0.0, 0.0]))
        model.addFrame(pin.Frame(name, joint, 0, placement, pin.FrameType.OP_FRAME))
    model.gravity.linear = gravity
    return model


# ----------------------------------------------------------------- a point mass on a slope
@pytest.mark.parametrize("alpha_deg", [10.0, 25.0, 30.0, 35.0, 50.0])
def test_point_on_a_slope_sticks_below_atan_mu_s_and_slides_above(alpha_deg):
    """In the slope's frame gravity has a component g sin(alpha) down the slope (-x)."""
    friction = Friction(mu_s=0.6, mu_k=0.4)
    alpha = np.radians(alpha_deg)
    model = planar_body(2.0, 1e-3, {"point": 0.0},
                        G * np.array([-np.sin(alpha), 0.0, -np.cos(alpha)]))
    contacts = PointContacts(model, ["point"], axes="xz", friction=friction)
    q, v = pin.neutral(model), np.zeros(3)
    result = contacts.complementarity_dynamics(q, v, np.zeros(3))
    if np.tan(alpha) <= friction.mu_s:
        assert result.modes["point"] == STICK
        np.testing.assert_allclose(result.a, 0.0, atol=1e-9)
        np.testing.assert_allclose(result.forces["point"],
                                   2.0 * G * np.array([np.sin(alpha), np.cos(alpha)]),
                                   rtol=1e-12)
    else:
        assert result.modes["point"] == SLIDE
        expected = -G * (np.sin(alpha) - friction.mu_k * np.cos(alpha))
        assert result.a[0] == pytest.approx(expected, abs=1e-9)
        assert result.a[1] == pytest.approx(0.0, abs=1e-9)
        # Friction opposes the slip (down the slope, -x): it points up the slope.
        tangential, normal = result.forces["point"]
        assert tangential == pytest.approx(friction.mu_k * normal, rel=1e-12) and tangential > 0


def test_a_sliding_point_keeps_kinetic_friction_against_its_slip():
    friction = Friction(mu_s=0.6, mu_k=0.4)
    model = planar_body(1.0, 1e-3, {"point": 0.0}, np.array([0.0, 0.0, -G]))
    contacts = PointContacts(model, ["point"], axes="xz", friction=friction)
    for speed in (0.3, -0.3):
        result = contacts.complementarity_dynamics(pin.neutral(model),
                                                   np.array([speed, 0.0, 0.0]), np.zeros(3))
        assert result.modes["point"] == SLIDE
        assert result.a[0] == pytest.approx(-np.sign(speed) * friction.mu_k * G, abs=1e-9)


def test_a_point_pulled_up_separates():
    model = planar_body(1.0, 1e-3, {"point": 0.0}, np.array([0.0, 0.0, -G]))
    contacts = PointContacts(model, ["point"], axes="xz", friction=Friction(0.6, 0.5))
    result = contacts.complementarity_dynamics(pin.neutral(model), np.zeros(3),
                                               np.array([0.0, 2.0 * G, 0.0]))
    assert result.modes["point"] == SEPARATE
    np.testing.assert_allclose(result.forces["point"], 0.0)
    assert result.a[1] == pytest.approx(G, rel=1e-12)


def test_the_complementarity_solve_needs_a_planar_friction_law():
    model = planar_body(1.0, 1e-3, {"point": 0.0}, np.array([0.0, 0.0, -G]))
    with pytest.raises(InputError, match="friction"):
        PointContacts(model, ["point"], axes="xz").complementarity_dynamics(
            pin.neutral(model), np.zeros(3), np.zeros(3))
    with pytest.raises(InputError, match="mu_k"):
        Friction(mu_s=0.5, mu_k=0.6)


# ----------------------------------------------------------------- a rod landing on two ends
@pytest.mark.parametrize("vx", [0.05, 2.0])
def test_a_rod_landing_flat_against_the_hand_solved_impact(vx):
    """A horizontal rod (m, L, I = m L^2 / 12) lands on both ends with (vx, vz, omega).
    Both ends end at zero normal velocity, so vz+ = omega+ = 0; the normal impulses follow
    from momentum and angular momentum; then both ends stick (if the tangential impulse
    -m vx fits in mu_s times the normal impulses) or both slide (vx+ = vx - mu_k (-vz))."""
    m, L, friction = 1.5, 0.4, Friction(mu_s=0.5, mu_k=0.3)
    inertia = m * L**2 / 12
    model = planar_body(m, inertia, {"back": -L / 2, "front": L / 2},
                        np.array([0.0, 0.0, -G]))
    contacts = PointContacts(model, ["back", "front"], axes="xz", friction=friction)
    vz, omega = -1.0, 0.8  # rotation about +y lowers the front end (x forward, z up)
    v_minus = np.array([vx, vz, omega])
    result = contacts.complementarity_impact(pin.neutral(model), v_minus)
    # Angular momentum about the COM: I (0 - omega) = (L/2) (P_back - P_front) (the normal
    # impulse at x = -L/2 turns the rod about +y positively), momentum: P_b + P_f = -m vz.
    total = -m * vz
    difference = -inertia * omega / (L / 2)
    p_back, p_front = (total + difference) / 2, (total - difference) / 2
    normals = np.array([result.impulses["back"][1], result.impulses["front"][1]])
    np.testing.assert_allclose(normals, [p_back, p_front], rtol=1e-10)
    tangential = result.impulses["back"][0] + result.impulses["front"][0]
    if m * abs(vx) <= friction.mu_s * total:
        assert set(result.modes.values()) == {STICK}
        np.testing.assert_allclose(result.v_plus, 0.0, atol=1e-12)
        assert tangential == pytest.approx(-m * vx, rel=1e-10)
    else:
        assert set(result.modes.values()) == {SLIDE}
        expected = vx - friction.mu_k * total / m
        np.testing.assert_allclose(result.v_plus, [expected, 0.0, 0.0], atol=1e-12)
        assert tangential == pytest.approx(-friction.mu_k * total, rel=1e-10)


# ----------------------------------------------------------------- against Pinocchio's NCP
def solve_planar_with_pinocchio(G2: np.ndarray, b2: np.ndarray, mu: float) -> np.ndarray:
    """The planar problem in Pinocchio's 3-D cones: each contact's y row decoupled, with its
    x row's diagonal and no drift, so that its y force is zero in every mode (sticking needs
    sigma_y = 0; sliding needs (d + alpha) lambda_y = 0) and the 3-D solutions are the
    planar ones."""
    n = len(b2) // 2
    planar_rows = np.array([[3 * k, 3 * k + 2] for k in range(n)]).ravel()
    G3, b3 = np.zeros((3 * n, 3 * n)), np.zeros(3 * n)
    G3[np.ix_(planar_rows, planar_rows)] = G2
    b3[planar_rows] = b2
    for k in range(n):
        G3[3 * k + 1, 3 * k + 1] = G2[2 * k, 2 * k]
    return solve_coulomb_ncp(G3, b3, [mu] * n)[planar_rows]


def test_mode_enumeration_matches_pinocchios_admm_ncp_on_harpy(robot, rng):
    """Seeded random standing states and pushes of Harpy's two feet: the enumeration's
    forces equal those of Pinocchio's ADMM constraint solver on the same Delassus problem
    (one coefficient, as Pinocchio's cone has)."""
    mu = 0.6
    friction = Friction(mu_s=mu, mu_k=mu)
    contacts = PointContacts(robot.model, [robot.foot_frames[f] for f in robot.feet],
                             axes="xz", labels=robot.feet, friction=friction)
    modes_seen = set()
    for _ in range(12):
        q = robot.configuration_from_feet(
            hip=(rng.uniform(-0.05, 0.05), rng.uniform(0.32, 0.44)),
            torso_pitch=rng.uniform(-0.3, 0.3),
            feet={"left": (rng.uniform(0.05, 0.15), 0.0),
                  "right": (rng.uniform(-0.15, -0.05), 0.0)})
        push = rng.normal(scale=[8.0, 8.0])
        tau = robot.torso_force_map(q) @ push + robot.actuation_matrix() @ rng.normal(
            scale=0.3, size=4)
        problem = contacts.contact_problem(q, np.zeros(7), tau)
        ours = solve_contacts(problem.G, problem.b, friction)
        pinocchio = solve_planar_with_pinocchio(problem.G, problem.b, mu)
        np.testing.assert_allclose(ours.forces, pinocchio, atol=1e-7 * (1 + abs(pinocchio).max()))
        modes_seen.update(m.mode for m in ours.modes)
    assert modes_seen == {STICK, SLIDE, SEPARATE}  # the sample exercises every mode


def test_harpy_pushed_beyond_the_cone_slides_and_lifted_separates(robot):
    q, v = robot.neutral(), np.zeros(7)
    contacts = robot.contacts(robot.feet)
    mu_s, mu_k = robot.friction.mu_s, robot.friction.mu_k
    pushed = contacts.complementarity_dynamics(q, v, robot.torso_force_map(q) @ [30.0, 0.0])
    slip_acceleration = (contacts.jacobian(q) @ pushed.a + contacts.drift(q, v))[0::2]
    assert SLIDE in pushed.modes.values()
    for k, foot in enumerate(robot.feet):
        tangential, normal = pushed.forces[foot]
        if pushed.modes[foot] == SLIDE:
            # Kinetic friction on the cone's edge, against the way the foot starts to slip.
            assert abs(slip_acceleration[k]) > 1.0
            assert tangential == pytest.approx(-np.sign(slip_acceleration[k]) * mu_k * normal,
                                               rel=1e-12)
        else:
            assert abs(slip_acceleration[k]) < 1e-9 and abs(tangential) <= mu_s * normal
    # 5 N pulling the left foot itself up (its weight share is under 1 N).
    pull = robot.foot_jacobian(q, "left").T @ [0.0, 5.0]
    lifted = contacts.complementarity_dynamics(q, v, pull)
    assert lifted.modes["left"] == SEPARATE and lifted.modes["right"] != SEPARATE
    np.testing.assert_allclose(lifted.forces["left"], 0.0)
    assert (contacts.jacobian(q) @ lifted.a + contacts.drift(q, v))[1] > 0.0


# ----------------------------------------------------------------- impacts
def test_kinetic_energy_never_increases_at_a_complementarity_impact(robot, rng):
    for _ in range(40):
        q = robot.configuration_from_feet(
            hip=(rng.uniform(-0.08, 0.08), rng.uniform(0.3, 0.42)),
            torso_pitch=rng.uniform(-0.3, 0.3),
            feet={"left": (rng.uniform(0.0, 0.2), 0.0), "right": (rng.uniform(-0.2, 0.0), 0.0)})
        v = rng.normal(scale=[0.5, 0.5, 1.0, 3.0, 3.0, 3.0, 3.0])
        impact = robot.impact(q, v, model="complementarity")
        before = robot.energy(q, v).kinetic
        after = robot.energy(q, impact.v_plus).kinetic
        assert after <= before * (1 + 1e-12)
        velocity = {f: robot.foot_velocity(q, impact.v_plus, f) for f in robot.feet}
        for foot, mode in impact.modes.items():
            tangential, normal = impact.impulses[foot]
            if mode == STICK:
                np.testing.assert_allclose(velocity[foot], 0.0, atol=1e-9)
                assert normal >= -1e-12 and abs(tangential) <= robot.friction.mu_s * normal + 1e-12
            elif mode == SLIDE:
                assert abs(velocity[foot][1]) < 1e-9
                assert tangential * velocity[foot][0] <= 0
            else:
                np.testing.assert_allclose(impact.impulses[foot], 0.0)
                assert velocity[foot][1] >= -1e-9


def test_the_paper_impact_says_whether_it_is_admissible(robot):
    gait = load_gait()
    paper = robot.impact(gait.ss_q[-1], gait.ss_v[-1])
    impulses = np.concatenate([paper.impulses[f] for f in robot.feet]).reshape(-1, 2)
    expected = bool(np.all(impulses[:, 1] >= 0)
                    and np.all(np.abs(impulses[:, 0]) <= robot.friction.mu_s * impulses[:, 1]))
    assert paper.admissible is expected
    physical = robot.impact(gait.ss_q[-1], gait.ss_v[-1], model="complementarity")
    if expected:
        np.testing.assert_allclose(physical.v_plus, paper.v_plus, atol=1e-12)
    else:
        assert "separate" in physical.modes.values() or "slide" in physical.modes.values()


def test_contact_calls_refuse_a_foot_off_the_ground(robot):
    q = robot.neutral()
    q[robot.index("hip_z")] += 0.05
    with pytest.raises(InputError, match="from the ground"):
        robot.impact(q, np.zeros(7))
    with pytest.raises(InputError, match="from the ground"):
        robot.contact_dynamics(q, np.zeros(7), np.zeros(4), 0.0)
    # Eq. (6) holds the feet wherever they are; it says when that is not on the ground.
    assert robot.double_support(q, np.zeros(7), np.zeros(4), 0.0).off_ground == robot.feet
    assert robot.double_support(robot.neutral(), np.zeros(7), np.zeros(4),
                                0.0).off_ground == ()


# ----------------------------------------------------------------- the plant, all sticking
def test_the_plant_with_every_foot_sticking_is_the_pinned_ss_and_ds_model(robot):
    """Single support: the pinned 5-DOF model of eq. (1) integrated by RK4 (the slow obvious
    reference); double support: eq. (6) stepped by ``double_support_step``. To 1e-12."""
    gait = load_gait()
    controller = HzdController(robot, gait)
    plant = ContactPlant(robot, substeps=2)
    period = 1e-3
    state = PlantState(gait.q0.copy(), gait.v0.copy(), initial_ground(robot, gait.q0,
                                                                      robot.feet))
    ss = robot.single_support("right")
    q_s, v_s = gait.q0[2:].copy(), gait.v0[2:].copy()
    for _ in range(150):
        u = controller.control(0.0, ss_measurement(state.q, state.v)).u
        result = plant.period(state, u, 0.0, period)
        assert result.modes == {"right": STICK}
        state = result.state

        def acceleration(q, v, u=u):
            return ss.forward_dynamics(q, v, u)[0]

        for _ in range(2):
            q_s, v_s = rk4_step(q_s, v_s, period / 2, acceleration)
        np.testing.assert_allclose(state.q, ss.embed(q_s, v_s)[0], atol=1e-12, rtol=0)
        np.testing.assert_allclose(state.v, ss.embed(q_s, v_s)[1], atol=1e-12, rtol=0)

    q, v = robot.neutral(), np.zeros(7)
    anchors = robot.double_support_contacts.positions(q)
    state = PlantState(q.copy(), v.copy(), initial_ground(robot, q, robot.feet))
    u = np.array([0.05, -0.1, 0.05, -0.1])
    for _ in range(10):
        result = plant.period(state, u, 0.5, period)
        assert result.modes == {"left": STICK, "right": STICK}
        state = result.state
        q, v = robot.double_support_step(q, v, u, 0.5, period, anchors)
        np.testing.assert_allclose(state.q, q, atol=1e-12, rtol=0)
        np.testing.assert_allclose(state.v, v, atol=1e-12, rtol=0)


def test_a_ds_period_refuses_the_forces_of_a_rank_deficient_contact_jacobian(robot):
    """The DS period's kernel gives forces whatever the contact Jacobian; where J M^-1 J^T
    has lost rank they are not determined, and the plant says so as its mode decision does,
    rather than step with them."""
    from harpy.dynamics.contact_model import ContactError

    plant = ContactPlant(robot, substeps=2)
    q = robot.neutral()
    state = PlantState(q.copy(), np.zeros(7), initial_ground(robot, q, robot.feet))
    assert plant.period(state, np.zeros(4), 0.5, 1e-3).modes == {"left": STICK,
                                                                "right": STICK}
    step = plant._double_support_step

    def rank_one(*inputs):
        forces, q_next, v_next, _ = step(*inputs)
        return forces, q_next, v_next, np.ones((4, 4))

    plant._double_support_step = rank_one
    with pytest.raises(ContactError, match="lost rank"):
        plant.period(state, np.zeros(4), 0.5, 1e-3)


def test_the_plant_drops_a_robot_onto_the_ground_losing_energy_only_at_contacts(robot):
    """Inputs off, 2 cm above the ground: energy is conserved in flight (to RK4 error) and
    never grows; the feet land by impacts, then stay inside their cones."""
    plant = ContactPlant(robot, substeps=4)
    q = robot.neutral()
    q[robot.index("hip_z")] += 0.02
    state = PlantState(q, np.zeros(7), {})
    energies, landed = [robot.energy(q, state.v).total], []
    for _ in range(120):
        result = plant.period(state, np.zeros(4), 0.0, 1e-3)
        state = result.state
        landed += result.impacts
        energies.append(robot.energy(state.q, state.v).total)
        for foot, mode in result.modes.items():
            tangential, normal = result.forces[foot]
            assert normal >= -1e-9
            if mode == STICK:
                assert abs(tangential) <= robot.friction.mu_s * normal + 1e-9
    assert landed, "the feet never reached the ground"
    first = next(k for k in range(1, len(energies)) if energies[k] < energies[0] - 1e-6)
    np.testing.assert_allclose(energies[:first - 1], energies[0], rtol=1e-7)
    assert np.all(np.diff(energies) <= 1e-7)


def pinned_walk(robot, gait, controller, steps: int, period: float = 1e-3, substeps: int = 2):
    """The paper's plant the obvious way: SS pinned at the stance foot (eq. 1, RK4), the
    touchdown found by root-finding, eq. (3) with both feet held, R_s^d, DS with both feet
    held (eq. 6) under the gait's nominal inputs. The end-of-DS state of every step."""
    ss = robot.single_support("right")
    q, v = gait.q0.copy(), gait.v0.copy()
    ends = []
    for _ in range(steps):
        q_s, v_s = q[2:], v[2:]
        while True:
            output = controller.control(0.0, ss_measurement(*ss.embed(q_s, v_s))).diagnostics.output

            def advance(duration, q_s=q_s, v_s=v_s, u=output.u):
                def acceleration(a, b):
                    return ss.forward_dynamics(a, b, u)[0]

                for _ in range(substeps):
                    q_s, v_s = rk4_step(q_s, v_s, duration / substeps, acceleration)
                return q_s, v_s

            q_next, v_next = advance(period)
            if output.terms.s > 0.5 and ss.swing_foot_position(q_next)[1] <= 0.0:
                tau = brentq(lambda t, advance=advance: ss.swing_foot_position(advance(t)[0])[1],
                             1e-9, period, xtol=1e-12)
                q_s, v_s = advance(tau)
                break
            q_s, v_s = q_next, v_next
        touchdown = touchdown_reset(robot, *ss.embed(q_s, v_s))
        q, v = touchdown.q, touchdown.v
        anchors = robot.double_support_contacts.positions(q)
        for k in range(round(gait.ds_duration / period)):
            u, thrust = gait.nominal_ds_input(k * period)
            q, v = robot.double_support_step(q, v, u, thrust, period, anchors)
        ends.append((q, v))
    return ends


def test_a_walk_whose_feet_all_stick_is_the_paper_s_pinned_walk(robot):
    """Two steps of the HZD controller with the nominal DS inputs on the faithful plant
    equal the pinned walk (to 1e-12) when every contact sticks, as on the default gait."""
    gait = load_gait()
    log = HybridSimulator(robot, gait, HzdController(robot, gait)).run(2)
    assert not log.fell, log.fall_reason
    assert np.all(log.arrays()["modes"][np.array(log.phase) == 1] == 1)  # both stick in DS
    for (q, v), (q_ref, v_ref) in zip(log.section_states[1:],
                                      pinned_walk(robot, gait, HzdController(robot, gait), 2),
                                      strict=True):
        np.testing.assert_allclose(q, q_ref, atol=1e-12, rtol=0)
        np.testing.assert_allclose(v, v_ref, atol=1e-12, rtol=0)


def test_a_joint_at_its_range_is_a_stop_named_in_the_fall(robot):
    """Joint ranges are mechanical stops: a knee range narrower than the gait's knee bend
    ends the walk with the joint, its angle and the stop, never a contact artefact."""
    import dataclasses

    import harpy
    from harpy.params import Parameters

    gait = load_gait()
    knee = max(gait.ss_q[:, robot.index("left_knee")].max(),
               gait.ss_q[:, robot.index("right_knee")].max())
    params = Parameters()
    narrow = harpy.load(params=dataclasses.replace(
        params, limits=dataclasses.replace(params.limits, knee_max=0.9 * knee)))
    with pytest.warns(UserWarning, match="limits.knee_max"):  # on purpose
        log = HybridSimulator(narrow, gait, HzdController(narrow, gait)).run(1)
    assert log.fell and "knee joint at" in log.fall_reason and "mechanical stop" in log.fall_reason
    event = log.steps[0].joint_limit_events[0]
    assert event.value > event.limit == pytest.approx(0.9 * knee)


def test_a_foot_at_its_cones_edge_with_mu_k_equal_to_mu_s_does_not_stall_the_plant():
    """With mu_k = mu_s a foot at its cone's edge can neither stick nor slide consistently:
    put to rest, the next decision slid it again at once, 1e-12 s at a time, and the walk
    never ended (a two-plant campaign's sample 132 with the rigid plant's mu_k = mu_s).
    A velocity-level step settles such a foot; the walk ends, whichever way."""
    import re
    import signal

    from harpy.campaign.sample import SampleSetup
    from harpy.campaign.spec import DEFAULT_SPEC, parse_spec

    text = re.sub(r"mu_k_ratio = .*", "mu_k_ratio = 1.0", DEFAULT_SPEC.read_text())
    spec = parse_spec(text, "the default campaign with mu_k = mu_s")
    variant = next(v for v in spec.variants if v.name == "thrust")

    def hung(signum, frame):
        raise TimeoutError("the walk did not end within 60 s")

    previous = signal.signal(signal.SIGALRM, hung)
    signal.alarm(60)
    try:
        result = SampleSetup.draw(spec, 132).walk(variant)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    assert result.summary["steps_completed"] >= 1
