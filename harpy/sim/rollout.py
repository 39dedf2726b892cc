"""Single support rolled out: many control periods of the SS controller on the rigid plant in
one kernel evaluation.

Between a walk's events (a touchdown, a push, a foot that slips or lifts, a fall), an SS
period is always the same computation: the controller's sample at the measured state
(``VlipErgController.rollout_function``), then the pinned model of eq. (1) with its torques
held over the period (``SingleSupportModel.steps_symbols``, the plant's own steps).
``SsRollout`` composes the two, ``periods`` times, into one CasADi function compiled as every
kernel is (``harpy.dynamics.kernel``), so that the Python around a period runs once a batch.
The walk (``HybridSimulator``) keeps the periods before the first one in which anything
happens and leaves that one to the per-period path, which stays the reference: the numbers
are the same (tests/test_rollout.py).
"""

from __future__ import annotations

from functools import cached_property
from typing import NamedTuple

import casadi as ca
import numpy as np

from harpy.control.vlip_erg import ROLLOUT_RECORD, VlipErgController
from harpy.dynamics.kernel import KernelSymbols
from harpy.dynamics.robot import ACTUATED_JOINT_NAMES, CANONICAL_STANCE, FEET
from harpy.sim.plant import ContactPlant


class RolledOut(NamedTuple):
    """``periods`` SS periods from one state: each period's end state (world frame, physical
    legs) and controller state, its torques (canonical and physical) and thrust, the controller's
    record (``ROLLOUT_RECORD``), and the plant's stance force at the start of each of its
    RK4 steps (tangential, normal; N) and swing-foot heights above the stance foot at the
    start and after each step (m)."""

    q: np.ndarray                 # (periods, nq)
    v: np.ndarray                 # (periods, nq)
    controller_state: np.ndarray  # (periods, 2)
    u_canonical: np.ndarray       # (periods, 4) N m
    u: np.ndarray                 # (periods, 4) N m, physical joints
    thrust: np.ndarray            # (periods,) N
    record: np.ndarray            # (periods, record size)
    forces: np.ndarray            # (periods, substeps, 2) N
    heights: np.ndarray           # (periods, substeps + 1) m


class SsRollout:
    """``periods`` control periods of ``controller`` (canonical, the stance foot's contact
    point at ``stance_x``) on ``plant``'s pinned model of the physical stance leg, the
    swing foot in the air and no push, in one evaluation. A kernel per stance leg, shared by
    every rollout of the plant's kinematics, these controller settings and substeps."""

    def __init__(self, controller: VlipErgController, plant: ContactPlant, periods: int,
                 control_period: float):
        self.controller, self.plant, self.periods = controller, plant, periods
        self.step = control_period / plant.substeps  # s, an RK4 step of the plant
        self._ahead_size = controller.ahead.phases.size  # the kernels' gait tables
        # Each period's outputs: name and size, in order.
        joints = len(ACTUATED_JOINT_NAMES)
        self._outputs = (("u_canonical", joints), ("u", joints), ("thrust", 1),
                         ("record", sum(size for _, size in ROLLOUT_RECORD)),
                         ("forces", 2 * plant.substeps), ("heights", plant.substeps + 1))
        self._splits = np.cumsum([size for _, size in self._outputs])[:-1]
        key = (controller.rollout_key(), plant.substeps, periods)
        self._kernels = {stance: plant.robot.kernel(("ss_rollout", stance, *key),
                                                    lambda stance=stance: self._symbols(stance))
                         for stance in FEET}

    def applies(self, stance: str) -> bool:
        """Whether the next periods are the rollout's: the plant's ``stance`` foot sticks
        and the other is in the air, and the controller's gait has the kernels' tables."""
        return (self.plant.sticking_alone(self.plant.state) == stance
                and self.controller.ahead.phases.size == self._ahead_size)

    def _symbols(self, stance: str) -> KernelSymbols:
        """The MX graph of ``periods`` periods, each a call of the period's SX function."""
        period = self._period_function(stance)
        inputs = [ca.MX.sym(period.name_in(i), period.sparsity_in(i))
                  for i in range(period.n_in())]
        state, states, outputs = inputs[0], [], []
        for _ in range(self.periods):
            state, output = period(state, *inputs[1:])
            states.append(state)
            outputs.append(output)
        return KernelSymbols(inputs, [ca.horzcat(*states).T, ca.horzcat(*outputs).T],
                             period.name_in(), ["states", "outputs"])

    @cached_property
    def _controller_function(self) -> ca.Function:
        """The controller's sample in CasADi, made once for both stances' kernels (where the
        cache has neither)."""
        return self.controller.rollout_function()

    def _period_function(self, stance: str) -> ca.Function:
        """One period: [q, v, controller state] -> the next, and the period's outputs."""
        controller = self._controller_function
        robot = self.plant.robot
        steps = robot.single_support(stance).steps_symbols(self.plant.substeps)
        plant = ca.Function("pinned_steps", steps.inputs, steps.outputs)
        nq = robot.nq
        swapped = stance != CANONICAL_STANCE
        joints = robot.swap_permutation.tolist() if swapped else list(range(nq))
        torques = (robot.input_swap_permutation.tolist() if swapped
                   else list(range(len(ACTUATED_JOINT_NAMES))))
        state = ca.SX.sym("state", 2 * nq + 2)
        q, v, controller_state = state[:nq], state[nq:2 * nq], state[2 * nq:]
        stance_x, anchor, h = ca.SX.sym("stance_x"), ca.SX.sym("anchor", 2), ca.SX.sym("h")
        # The controller's inputs after its state, then the plant body's inertias.
        given_names = controller.name_in()[controller.index_in("state") + 1:]
        given = [ca.SX.sym(name, controller.sparsity_in(name)) for name in given_names]
        plant_inertia = ca.SX.sym("plant_inertia",
                                  plant.sparsity_in(steps.input_names.index("inertia")))
        # The measurement as the controller sees it (Supervisor.canonical).
        q_c, v_c = q[joints], v[joints]
        q_c[0] = q_c[0] - stance_x
        u_c, thrust, controller_next, record = controller(q_c, v_c, controller_state, *given)
        u = u_c[torques]
        # The pinned model's coordinates are the 7-DOF ones but the hip's position.
        _, _, forces, heights, q_e, v_e = plant(q[2:], v[2:], u, ca.DM.zeros(2), thrust, h,
                                                plant_inertia)
        next_state = ca.vertcat(q_e[:2] + anchor, q_e[2:], v_e, controller_next)
        outputs = dict(u_canonical=u_c, u=u, thrust=thrust, record=record,
                       forces=ca.vec(forces.T), heights=heights)
        outputs = ca.vertcat(*(outputs[name] for name, _ in self._outputs))
        # The controller's terms and the plant's first RK4 stage share the kinematics of
        # the state: merged (ca.cse), a period evaluates a fifth faster.
        size = next_state.numel()
        next_state, outputs = ca.vertsplit(ca.cse(ca.vertcat(next_state, outputs)),
                                           [0, size, size + outputs.numel()])
        return ca.Function("ss_period", [state, stance_x, anchor, *given, plant_inertia, h],
                           [next_state, outputs],
                           ["state", "stance_x", "anchor", *given_names, "plant_inertia",
                            "h"], ["next", "outputs"])

    def __call__(self, stance: str, stance_x: float, anchor: np.ndarray, q: np.ndarray,
                 v: np.ndarray) -> RolledOut:
        """The periods from (q, v) with the controller's state now, the physical ``stance``
        foot sticking at ``anchor`` (world x, z), the canonical origin at ``stance_x``."""
        controller = self.controller
        start = np.concatenate([q, v, controller.rollout_state()])
        states, outputs = self._kernels[stance](start, stance_x, anchor,
                                                *controller.rollout_inputs(),
                                                self.plant.robot.inertia, self.step)
        parts = dict(zip((name for name, _ in self._outputs),
                         np.split(outputs, self._splits, axis=1), strict=True))
        nq, substeps = q.size, self.plant.substeps
        return RolledOut(states[:, :nq], states[:, nq:2 * nq], states[:, 2 * nq:],
                         parts["u_canonical"], parts["u"], parts["thrust"].ravel(),
                         parts["record"], parts["forces"].reshape(self.periods, substeps, 2),
                         parts["heights"])

    def wait(self) -> SsRollout:
        """This rollout once its kernels' compiles have ended."""
        for kernel in self._kernels.values():
            kernel.wait()
        return self
