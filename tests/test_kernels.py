"""The CasADi kernels of the SS plant and controllers (harpy.dynamics.kernel) against the
slow obvious references they replace: Pinocchio's pinned dynamics stepped by ``rk4_step``,
the SS terms of ``SingleSupportModel.terms`` with numpy's Bezier, the VLIP terms of
``vlip_terms``; and the compiled kernels against CasADi's virtual machine, bit for bit."""

import dataclasses
import multiprocessing
from concurrent.futures import Future
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import harpy
from harpy.control.gait import load_gait
from harpy.control.hzd import HzdController
from harpy.control.vlip_erg import VlipErgController
from harpy.dynamics import kernel
from harpy.dynamics.integration import rk4_step
from harpy.dynamics.robot import CANONICAL_STANCE, FEET
from harpy.dynamics.vlip import vlip_terms
from harpy.errors import InputError


@pytest.fixture(scope="module")
def gait():
    return load_gait()


def near_gait(gait, rng, count=6):
    """SS states near the gait's (canonical labels), seeded."""
    for index in rng.choice(len(gait.ss_q), count, replace=False):
        yield (gait.ss_q[index][2:] + rng.normal(0, 0.03, 5),
               gait.ss_v[index][2:] + rng.normal(0, 0.3, 5))


@pytest.mark.parametrize("stance", FEET)
def test_pinned_steps_are_pinocchios_pinned_dynamics_stepped_by_rk4(robot, gait, rng, stance):
    """q_s, v_s after each step, the stance force at each step's start, the swing heights
    and the final 7-DOF state, against forward_dynamics (one constraintDynamics per
    stage)."""
    pinned = robot.single_support(stance)
    steps, h = 3, 4e-4
    run = pinned.steps_kernel(steps)
    for q_s0, v_s0 in near_gait(gait, rng):
        u, push, thrust = rng.normal(0, 0.5, 4), rng.normal(0, 2.0, 2), rng.normal(0, 2.0)
        q_s, v_s, forces, heights, q_e, v_e = run(q_s0, v_s0, u, push, thrust, h, robot.inertia)

        def held(q, v, u=u, push=push, thrust=thrust):
            return pinned.forward_dynamics(q, v, u, push, thrust=thrust)

        q, v = q_s0, v_s0
        assert heights[0] == pytest.approx(pinned.swing_foot_position(q)[1], abs=1e-14)
        for k in range(steps):
            a, force = held(q, v)
            np.testing.assert_allclose(forces[k], force, rtol=0, atol=1e-12)
            q, v = rk4_step(q, v, h, lambda q, v, held=held: held(q, v)[0], a0=a)
            np.testing.assert_allclose(q_s[k], q, rtol=0, atol=1e-13)
            np.testing.assert_allclose(v_s[k], v, rtol=0, atol=1e-13)
            assert heights[k + 1] == pytest.approx(pinned.swing_foot_position(q)[1],
                                                   abs=1e-13)
        embedded = pinned.embed(q_s[-1], v_s[-1])
        np.testing.assert_allclose(q_e, embedded[0], rtol=0, atol=1e-14)
        np.testing.assert_allclose(v_e, embedded[1], rtol=0, atol=1e-14)


def reference_output_terms(controller, q_s, v_s):
    """The HZD outputs from Pinocchio's SS terms and numpy's Bezier (the transcription the
    kernel replaced)."""
    ss, gait = controller.ss.terms(q_s, v_s), controller.gait
    width = gait.theta_range
    s, ds = gait.phase(ss.q_e[0]), ss.v_e[0] / width
    h, dh, ddh = gait.bezier.value(s), gait.bezier.first(s), gait.bezier.second(s)
    jh = np.eye(5)[1:] - np.outer(dh, ss.Phi[0]) / width
    inverse_d = np.linalg.solve(ss.D_s, np.column_stack([ss.B_s, ss.H_s]))
    return {"y": q_s[1:] - h, "dy": v_s[1:] - dh * ds, "s": s, "theta": ss.q_e[0],
            "dtheta": ss.v_e[0], "LgLfh": jh @ inverse_d[:, :4],
            "Lf2h": -jh @ inverse_d[:, 4] + dh * ss.drift[0] / width - ddh * ds**2,
            "inverse_d": inverse_d, "theta_row": ss.Phi[0], "theta_drift": ss.drift[0]}


def test_output_terms_are_the_pinocchio_terms(robot, gait, rng):
    controller = HzdController(robot, gait)
    for q_s, v_s in near_gait(gait, rng):
        terms = controller.output_terms(*controller.ss.embed(q_s, v_s))
        for name, value in reference_output_terms(controller, q_s, v_s).items():
            scale = max(1.0, float(np.abs(value).max()))
            np.testing.assert_allclose(getattr(terms, name), value, rtol=0,
                                       atol=1e-12 * scale, err_msg=name)


def test_vlip_terms_are_the_pinocchio_vlip_terms(robot, gait, rng):
    """The VLIP quantities, the replaced row's r(s), and the torques linear in the offset
    e against the I/O linearisation solved with numpy."""
    controller = VlipErgController(robot, gait)
    i, kp, kd = controller.length_row, controller.gains.kp, controller.gains.kd
    states = [controller.ss.embed(q_s, v_s) for q_s, v_s in near_gait(gait, rng)]
    # Outside [0, 1] r(s) continues along its tangent: states before and after the SS.
    states += [controller.lift(theta, 0.4) for theta in
               (gait.theta_start - 0.02, gait.theta_end + 0.02)]
    phases = []
    for q_e, v_e in states:
        terms = controller.vlip_terms(q_e, v_e)
        vlip = vlip_terms(robot, q_e, v_e, CANONICAL_STANCE)
        s = terms.outputs.s
        phases.append(s)
        r, r_s, _ = controller.nominal(s)
        assert terms.length == pytest.approx(vlip.length, abs=1e-14)
        assert terms.length_rate == pytest.approx(vlip.length_rate, abs=1e-13)
        np.testing.assert_allclose(terms.dl_dq_b, vlip.dl_dq_b, rtol=0, atol=1e-14)
        # r(s) in the Bernstein form, as nominal() evaluates it: round-off apart.
        assert terms.nominal_length == pytest.approx(r, abs=1e-14)
        assert terms.r_s == pytest.approx(r_s, abs=1e-14)
        outputs = terms.outputs
        assert outputs.y[i] == pytest.approx(vlip.length - r, abs=1e-14)
        for offset in (0.0, 0.004):
            y = outputs.y.copy()
            y[i] -= offset
            u = np.linalg.solve(outputs.LgLfh, -kp * y - kd * outputs.dy - outputs.Lf2h)
            np.testing.assert_allclose(terms.u_standard + offset * terms.u_per_offset, u,
                                       rtol=1e-13, atol=1e-13)
    assert min(phases) < 0.0 and max(phases) > 1.0


def test_compiled_kernels_give_the_virtual_machines_numbers(robot, gait, rng, monkeypatch,
                                                           tmp_path):
    """Bit for bit, every kernel of the walk: the C compiler must round every operation as
    CasADi's VM does."""
    from harpy.control.ds_mpc import DsLinearisation

    assert kernel.compiler() is not None, "CI has a C compiler: the compiled path is tested"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))

    def kernels():
        """The walk's kernels, of a robot of their own (a robot keeps those it made)."""
        fresh = harpy.load()
        controller = VlipErgController(fresh, gait)
        gait_inputs.update(ss_controller=controller._gait_values,
                           vlip_controller=controller._vlip_values,
                           governor=controller._governor_numbers)
        return {"pinned_steps": [fresh.single_support(foot).steps_kernel(2) for foot in FEET],
                "ss_controller": [controller._kernel],
                "vlip_controller": [controller._vlip_kernel],
                "ds_linearisation": [DsLinearisation(fresh).kernel],
                "double_support_step": [fresh.double_support_step_kernel()]}

    gait_inputs = {}
    compiled = {name: [made.wait() for made in kernels] for name, kernels in kernels().items()}
    monkeypatch.setenv("HARPY_KERNELS", "vm")
    interpreted = kernels()
    libraries = (tmp_path / "harpy" / "kernels").glob("*.so")
    assert {path.name.rsplit("_", 1)[0] for path in libraries} == set(compiled)
    # Many states: an operation rounded differently shows in a fifth of them or fewer.
    for q_s, v_s in near_gait(gait, rng, count=40):
        q, v = gait.q0 + rng.normal(0, 0.02, 7), gait.v0 + rng.normal(0, 0.2, 7)
        q_e, v_e = robot.single_support(CANONICAL_STANCE).embed(q_s, v_s)
        inputs = {"pinned_steps": (q_s, v_s, rng.normal(0, 0.5, 4), rng.normal(0, 2.0, 2),
                                   rng.normal(0, 2.0), 5e-4, robot.inertia),
                  "ss_controller": (q_e, v_e, gait_inputs["ss_controller"], robot.inertia),
                  # The ERG's offset, the last s'' and f_0's rise and fall ahead, then its
                  # settings.
                  "vlip_controller": (q_e, v_e, gait_inputs["vlip_controller"],
                                      (rng.normal(0, 0.01), rng.normal(0, 5.0),
                                       *np.abs(rng.normal(0, 1.0, 2))),
                                      gait_inputs["governor"], robot.inertia),
                  "ds_linearisation": (q, v, rng.normal(0, 0.5, 4), 1.5, robot.inertia),
                  "double_support_step": (q, v, rng.normal(0, 0.5, 4), 1.5,
                                          rng.normal(0, 0.1, 4), 1e-3, robot.inertia)}
        for name, values in inputs.items():
            for fast, slow in zip(compiled[name], interpreted[name], strict=True):
                assert fast.compiled and not slow.compiled
                for a, b in zip(fast(*values), slow(*values), strict=True):
                    np.testing.assert_array_equal(a, b, err_msg=name)


def test_a_function_compiled_with_its_derivatives_is_differentiated_in_compiled_code(
        rng, monkeypatch, tmp_path):
    """The Jacobian and Hessian of an NLP through the loaded function (mapped, as the gait
    design's nodes) are its library's, with the numbers of CasADi's VM differentiating the
    function without forward mode (the seeds multiplied by the same Jacobians)."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    x, y = ca.SX.sym("x", 2), ca.SX.sym("y")
    function = ca.Function(
        "node", [x, y], [ca.vertcat(ca.sin(x[0]) * y, x[1] ** 2 * ca.cos(x[0] * y)), x[1] / y],
        {"enable_forward": False, "reverse_options": {"enable_forward": False}})
    loaded = kernel.compiled(function, derivatives=True)
    assert [path.name.rsplit("_", 1)[0] for path in
            (tmp_path / "harpy" / "kernels").glob("*.so")] == ["node"]
    assert {f.class_name() for f in (loaded.jacobian(), loaded.reverse(1).jacobian())} == {
        "External"}
    nodes = ca.MX.sym("x", 2, 5), ca.MX.sym("y", 1, 5)
    z = ca.vertcat(*(ca.vec(v) for v in nodes))
    point, weights = rng.normal(1.0, 0.2, 15), rng.normal(0.0, 1.0, 15)
    derivatives = []
    for candidate in (function, loaded):
        g = ca.vertcat(*(ca.vec(out) for out in candidate.map(5)(*nodes)))
        multipliers = ca.MX.sym("lam", g.shape[0])
        derivatives.append(ca.Function("d", [z, multipliers], [
            ca.jacobian(g, z), ca.hessian(ca.dot(multipliers, g), z)[0]])(point, weights))
    for fast, slow in zip(*derivatives, strict=True):
        assert fast.sparsity() == slow.sparsity()
        np.testing.assert_array_equal(fast.nonzeros(), slow.nonzeros())


def test_functions_compiled_side_by_side_come_back_in_order(monkeypatch, tmp_path):
    """compiled_all (the gait design's nodes): each function its own library, in the order
    given, with the virtual machine's numbers."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    x = ca.SX.sym("x", 3)
    functions = [ca.Function(f"f{k}", [x], [ca.sin(k * x) + x.T @ x]) for k in range(1, 4)]
    loaded = kernel.compiled_all(functions)
    assert [f.name() for f in loaded] == ["f1", "f2", "f3"]
    assert all(f.class_name() == "External" for f in loaded)
    point = np.array([0.3, -1.2, 2.0])
    for fast, slow in zip(loaded, functions, strict=True):
        np.testing.assert_array_equal(np.array(fast(point)), np.array(slow(point)))


def test_a_kernel_runs_on_the_virtual_machine_until_its_compile_ends(gait, monkeypatch,
                                                                     tmp_path):
    """A kernel not in the cache is usable at once, and its numbers do not change when its
    compiled code takes over."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    made = harpy.load().single_support(CANONICAL_STANCE).steps_kernel(1)
    assert not made.compiled
    inputs = (gait.ss_q[10][2:], gait.ss_v[10][2:], np.full(4, 0.3), np.zeros(2), 0.0, 5e-4,
              harpy.load().inertia)
    before = made(*inputs)
    assert made.wait().compiled
    for a, b in zip(before, made(*inputs), strict=True):
        np.testing.assert_array_equal(a, b)


def test_held_compiles_start_as_the_block_ends_or_once_one_is_waited_for(monkeypatch,
                                                                         tmp_path):
    """``compiles_held``: no compile job runs inside (the kernels evaluate on the virtual
    machine), every one starts as it ends; waiting for a kernel inside starts them."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    x = ca.SX.sym("x")
    started = []
    monkeypatch.setattr(kernel, "_start_job", lambda job, start=kernel._start_job: (
        started.append(Path(job["library"]).name) or start(job)))

    def make(name):
        return kernel.make_kernel(name, lambda: kernel.KernelSymbols([x], [ca.sin(x)], ["x"],
                                                                     ["y"]), content=name)

    with kernel.compiles_held():
        first, second = make("held_a"), make("held_b")
        assert first(0.5)[0] == np.sin(0.5) and not started
    assert [name.split("_")[1] for name in started] == ["a", "b"]
    assert first.wait().compiled and second.wait().compiled
    with kernel.compiles_held():
        third = make("held_c")
        assert not started[2:]
        assert third.wait().compiled  # waiting inside starts it
        fourth = make("held_d")  # and holds no more
        assert len(started) == 4
    fourth.wait()
    with pytest.raises(KeyboardInterrupt), kernel.compiles_held():
        fifth = make("held_e")
        raise KeyboardInterrupt  # a Ctrl-C inside: the job still starts
    assert len(started) == 5 and fifth.wait().compiled


def test_a_compile_that_raises_leaves_the_kernel_on_the_virtual_machine(gait, monkeypatch,
                                                                        tmp_path):
    """Once, with a warning; the walk's calls go on."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))

    def broken(*args, **options):
        raise ValueError("a bug in the compile thread")

    monkeypatch.setattr(kernel, "_build", broken)
    made = harpy.load().single_support(CANONICAL_STANCE).steps_kernel(1)
    inputs = (gait.ss_q[10][2:], gait.ss_v[10][2:], np.zeros(4), np.zeros(2), 0.0, 5e-4,
              harpy.load().inertia)
    with pytest.warns(RuntimeWarning, match="a bug in the compile thread"):
        made.wait()
    assert not made.compiled
    made(*inputs)  # no warning, no exception


def test_a_forked_child_compiles_in_threads_of_its_own(monkeypatch, tmp_path):
    """A fork inherits no compile threads: a compile pending in the parent leaves the
    child's kernel on the virtual machine (wait returns), and the child's new kernels
    compile."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    x = ca.SX.sym("x")
    parents = kernel.Kernel(ca.Function("f", [x], [ca.sin(x)]), [(1, 1)], ["x"], ["y"],
                            pending=Future())  # a compile that never ends

    def child():
        assert not parents.wait().compiled
        assert harpy.load().single_support(CANONICAL_STANCE).steps_kernel(1).wait().compiled

    kernel.wait_for_compiles()
    process = multiprocessing.get_context("fork").Process(target=child)
    process.start()
    process.join(timeout=120)
    assert process.exitcode == 0


def test_a_failed_compile_warns_and_falls_back_to_the_virtual_machine(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setenv("CC", "false")  # a "compiler" that always fails
    with pytest.warns(RuntimeWarning, match="could not compile the pinned_steps kernel"):
        fallback = harpy.load().single_support(CANONICAL_STANCE).steps_kernel(1).wait()
    assert not fallback.compiled
    assert not list((tmp_path / "harpy" / "kernels").glob("*.so"))


def test_a_cached_kernel_is_loaded_without_building_and_serves_every_body(
        gait, rng, monkeypatch, tmp_path):
    """A new process loads a compiled kernel from the disk cache without building its
    symbols; a body of other masses takes the same kernel (its inertias are an input) and
    moves differently; other kinematics are another kernel, built."""
    from harpy.dynamics import robot as robot_module
    from harpy.dynamics.single_support import SingleSupportModel
    from harpy.params import Parameters

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    nominal = harpy.load()
    inputs = (gait.ss_q[10][2:], gait.ss_v[10][2:], rng.normal(0, 0.5, 4), np.zeros(2), 0.0,
              5e-4)
    made = nominal.single_support(CANONICAL_STANCE).steps_kernel(2).wait()
    built = []
    symbols = SingleSupportModel.steps_symbols
    monkeypatch.setattr(SingleSupportModel, "steps_symbols",
                        lambda self, steps: built.append(steps) or symbols(self, steps))
    monkeypatch.setattr(robot_module, "_PROCESS_KERNELS", {})  # as a new process
    loaded = harpy.load().single_support(CANONICAL_STANCE).steps_kernel(2)
    assert built == [] and loaded.compiled and loaded is not made
    for a, b in zip(made(*inputs, nominal.inertia), loaded(*inputs, nominal.inertia),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    heavy = harpy.load(params=Parameters.from_dict({"body": {"m_T": 0.33}}))
    assert heavy.single_support(CANONICAL_STANCE).steps_kernel(2) is loaded and built == []
    assert not np.array_equal(loaded(*inputs, heavy.inertia)[1],
                              loaded(*inputs, nominal.inertia)[1])
    longer = harpy.load(params=Parameters.from_dict({"body": {"l_1": 0.19}}))
    longer.single_support(CANONICAL_STANCE).steps_kernel(2)
    assert built == [2]


def test_the_mpcs_linearisation_is_pinocchios_double_support_derivatives(robot, gait, rng):
    """[a; forces] of eq. (6) and their Jacobian in (q, v, u, thrust): the kernel's KKT
    solve against Pinocchio's constraint dynamics and its analytical derivatives (whose
    proximal solver is accurate to 1e-12 relative)."""
    from harpy.control.ds_mpc import DsLinearisation

    linearisation = DsLinearisation(robot)
    for _ in range(6):
        q, v = gait.q0 + rng.normal(0, 0.02, 7), gait.v0 + rng.normal(0, 0.2, 7)
        eta = np.concatenate([rng.normal(0, 0.5, 4), [rng.uniform(0, 3)]])
        result, derivatives = robot.double_support_derivatives(q, v, eta[:4], eta[4])
        z, jacobian = linearisation(q, v, eta)
        reference = np.concatenate((result.a, result.forces["left"], result.forces["right"]))
        np.testing.assert_allclose(z, reference, rtol=0, atol=1e-13 * np.abs(reference).max())
        np.testing.assert_allclose(jacobian, derivatives.jacobian, rtol=0,
                                   atol=1e-13 * np.abs(derivatives.jacobian).max())


def test_the_double_support_step_is_pinocchios(robot, gait, rng):
    """The plant's DS period (RK4 on eq. 6, projected on the anchors), the forces and the
    Delassus matrix at its start, against Robot.double_support_step, Robot.double_support
    and the contact problem's G (Pinocchio's
    constraint dynamics, proximal to 1e-12), with the feet held where they start and
    where they were a little before."""
    step = robot.double_support_step_kernel()
    contacts = robot.double_support_contacts
    for _ in range(6):
        q, v = gait.q0 + rng.normal(0, 0.02, 7), gait.v0 + rng.normal(0, 0.2, 7)
        u, thrust = rng.normal(0, 0.5, 4), rng.uniform(0, 3)
        here = contacts.positions(q)
        for anchors in (here, {foot: p + rng.normal(0, 1e-7, 2) for foot, p in here.items()}):
            forces, q_next, v_next, delassus = step(
                q, v, u, thrust, np.concatenate([anchors[f] for f in FEET]), 1e-3,
                robot.inertia)
            problem = contacts.contact_problem(q, v, robot.generalized_force(q, u, thrust))
            np.testing.assert_allclose(delassus, problem.G, rtol=0,
                                       atol=1e-13 * np.abs(problem.G).max())
            q_ref, v_ref = robot.double_support_step(q, v, u, thrust, 1e-3, anchors)
            np.testing.assert_allclose(q_next, q_ref, rtol=0, atol=1e-13)
            np.testing.assert_allclose(v_next, v_ref, rtol=0, atol=1e-12)
            reference = robot.double_support(q, v, u, thrust).forces
            np.testing.assert_allclose(forces, np.concatenate([reference[f] for f in FEET]),
                                       rtol=0, atol=1e-13)
            # On the anchors and at rest, as the projection promises.
            np.testing.assert_allclose(np.concatenate(list(contacts.positions(q_next).values())),
                                       np.concatenate([anchors[f] for f in FEET]),
                                       rtol=0, atol=1e-15)
            np.testing.assert_allclose(contacts.jacobian(q_next) @ v_next, 0.0, atol=1e-13)


def test_a_damaged_cache_entry_is_compiled_again(gait, monkeypatch, tmp_path):
    """An entry another process wrote and something damaged (it is never rewritten in
    place: a loaded library is mapped memory)."""
    import os
    import subprocess
    import sys

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    # .wait(): a process does not wait for its compiles when it ends.
    subprocess.run([sys.executable, "-c", "import harpy; harpy.load().single_support("
                    f"{CANONICAL_STANCE!r}).steps_kernel(2).wait()"], check=True,
                   env=os.environ)
    (library,) = (tmp_path / "harpy" / "kernels").glob("pinned_steps_*.so")
    damaged = library.with_suffix(".damaged")
    damaged.write_bytes(b"not a shared library")
    os.replace(damaged, library)
    again = harpy.load().single_support(CANONICAL_STANCE).steps_kernel(2).wait()
    assert again.compiled and library.stat().st_size > 100
    monkeypatch.setenv("HARPY_KERNELS", "vm")
    interpreted = harpy.load().single_support(CANONICAL_STANCE).steps_kernel(2)
    inputs = (gait.ss_q[10][2:], gait.ss_v[10][2:], np.zeros(4), np.zeros(2), 0.0, 5e-4,
              harpy.load().inertia)
    for a, b in zip(again(*inputs), interpreted(*inputs), strict=True):
        np.testing.assert_array_equal(a, b)


def test_controllers_of_other_gains_or_classes_get_kernels_of_their_own(robot, gait):
    from harpy.control.hzd import Gains

    default, stiffer = (HzdController(robot, gait, gains) for gains in
                        (None, Gains.critically_damped(60.0)))

    class Mine(HzdController):
        """A user's controller: its symbols may differ, so nothing is shared or cached."""

    mine = Mine(robot, gait)
    assert len({id(c._kernel) for c in (default, stiffer, mine)}) == 3
    assert HzdController(robot, gait)._kernel is default._kernel


def test_the_walk_runs_with_one_plant_step_a_period(robot, gait):
    """A single RK4 step per control period: the plant's kernel then returns its one step's
    rows as matrices too."""
    from harpy.control.ds_mpc import LinearizedMpc
    from harpy.sim.hybrid import HybridSimulator, SimulationSettings

    simulator = HybridSimulator(robot, gait, VlipErgController(robot, gait),
                                LinearizedMpc(robot, gait), SimulationSettings(substeps=1))
    log = simulator.run(1)
    assert not log.fell and len(log.steps) == 1


def test_unknown_harpy_kernels_values_are_refused(monkeypatch):
    from harpy.errors import InputError

    monkeypatch.setenv("HARPY_KERNELS", "fast")
    with pytest.raises(InputError, match="HARPY_KERNELS='fast'"):
        kernel.compiler()


def test_the_vlip_rows_are_the_pinocchio_quantities(robot, gait, rng):
    """The kernel's VLIP state x, gravity force and the effect of torques (u_v and s'')
    against Pinocchio's VLIP terms and pinned dynamics."""
    controller = VlipErgController(robot, gait)
    m, g, width = controller.mass, controller.gravity, gait.theta_range
    for q_s, v_s in near_gait(gait, rng):
        terms = controller.vlip_terms(*controller.ss.embed(q_s, v_s))
        ss = controller.ss.terms(q_s, v_s)
        vlip = vlip_terms(robot, ss.q_e, ss.v_e, CANONICAL_STANCE)
        s, ds = gait.phase(ss.q_e[0]), ss.v_e[0] / width
        r, r_s, r_ss = controller.nominal(s)
        np.testing.assert_allclose(terms.x, [vlip.length - r, vlip.length_rate - r_s * ds],
                                   rtol=0, atol=1e-14)
        gravity = m * (g * np.cos(vlip.angle) - vlip.length * vlip.angle_rate**2)
        assert terms.gravity_force == pytest.approx(gravity, abs=1e-11)
        assert terms.known_force == pytest.approx(gravity + m * r_ss * ds**2, abs=1e-13)
        u = rng.normal(0, 0.5, 4)
        a_s, _ = controller.ss.forward_dynamics(q_s, v_s, u)
        phase_acceleration = (ss.Phi[0] @ a_s - ss.drift[0]) / width
        assert controller._effect(terms, u)[1] == pytest.approx(phase_acceleration,
                                                                rel=1e-9, abs=1e-9)


def test_rise_and_fall_interpolates_as_numpy(robot, gait):
    ahead = VlipErgController(robot, gait).ahead
    for s in np.r_[np.linspace(-0.3, 1.3, 401), ahead.phases]:
        now = np.interp(s, ahead.phases, ahead.force)
        expected = (np.interp(s, ahead.phases, ahead.force_max) - now,
                    now - np.interp(s, ahead.phases, ahead.force_min))
        np.testing.assert_allclose(ahead.rise_and_fall(s), expected, rtol=0, atol=1e-12)


def test_one_kernel_serves_every_body_with_its_own_numbers(robot, gait, rng):
    """A campaign sample's plant (masses and the torso COM off the nominal) steps with the
    nominal robot's compiled kernels and its own inertias: the same numbers as its own
    model's Pinocchio dynamics (pinned SS, RK4) and double support step, to 1e-12."""
    from harpy.campaign.sample import SampleSetup
    from harpy.campaign.spec import load_spec

    setup = SampleSetup.draw(load_spec(), 3)
    inputs = {**setup.inputs, "torso_mass_error": 0.08, "hip_mass_error": -0.07,
              "leg_mass_error": 0.09, "torso_com_x": 0.004, "torso_com_z": -0.008}
    body = dataclasses.replace(setup, inputs=inputs).plant_robot(robot.params)
    assert not np.allclose(body.inertia, robot.inertia)
    pinned = body.single_support(CANONICAL_STANCE)
    steps = pinned.steps_kernel(2)
    assert steps is robot.single_support(CANONICAL_STANCE).steps_kernel(2)
    for q_s0, v_s0 in near_gait(gait, rng, count=3):
        u, h = rng.normal(0, 0.5, 4), 5e-4
        q_s, v_s = steps(q_s0, v_s0, u, np.zeros(2), 0.0, h, body.inertia)[:2]
        q, v = q_s0, v_s0
        for k in range(2):
            q, v = rk4_step(q, v, h, lambda q, v, u=u: pinned.forward_dynamics(q, v, u)[0])
            np.testing.assert_allclose(q_s[k], q, rtol=0, atol=1e-12)
            np.testing.assert_allclose(v_s[k], v, rtol=0, atol=1e-12)
    ds_step = body.double_support_step_kernel()
    q, v = gait.q0, gait.v0
    anchors = body.double_support_contacts.positions(q)
    _, q_next, v_next, _ = ds_step(q, v, np.full(4, 0.2), 1.0,
                                   np.concatenate([anchors[f] for f in FEET]), 1e-3,
                                   body.inertia)
    q_ref, v_ref = body.double_support_step(q, v, np.full(4, 0.2), 1.0, 1e-3, anchors)
    np.testing.assert_allclose(q_next, q_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v_next, v_ref, rtol=0, atol=1e-12)


def test_a_held_input_is_one_that_cannot_change_and_every_other_is_read_anew():
    """A kernel copies a read-only array it holds in its buffer already only once; a
    writable array, changed in place, and another array are read at every call."""
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p", 2)
    f = kernel.Kernel(ca.Function("f", [x, p], [ca.dot(x, p)]), [(1, 1)], ["x", "p"], ["y"])
    held = np.array([1.0, 2.0])
    held.flags.writeable = False
    x_value = np.array([1.0, 1.0])
    assert f(x_value, held) == (3.0,)
    x_value[1] = 3.0  # writable: read again
    assert f(x_value, held) == (7.0,)
    assert f(x_value, np.array([0.0, 1.0])) == (3.0,)  # another array: copied
    assert f(x_value, held) == (7.0,)  # the held one again: copied back in
    view = np.array([5.0, 5.0, 5.0])[:2]
    view.flags.writeable = False  # read-only, but its owner can change it
    assert f(x_value, view) == (20.0,)
    view.base[0] = 0.0
    assert f(x_value, view) == (15.0,)
    with pytest.raises(InputError, match=r"the f kernel takes 2 inputs \(x, p\), not 1"):
        f(x_value)
