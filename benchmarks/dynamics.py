"""Median microseconds per call of the dynamics API next to the raw Pinocchio calls under it.

    python benchmarks/dynamics.py [--repeat 7] [--number 2000]

Targets (issue 2): within 1.5x of raw Pinocchio for mass_matrix, bias and foot_jacobian;
double_support plus its derivatives under 50 us.
"""

from __future__ import annotations

import argparse
import statistics
import timeit

import numpy as np
import pinocchio as pin

import harpy

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def median_us(function, repeat: int, number: int) -> float:
    times = timeit.repeat(function, repeat=repeat, number=number)
    return statistics.median(times) / number * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--number", type=int, default=2000)
    args = parser.parse_args()

    robot = harpy.load()
    model = robot.model
    # The contact calls need a Data initialised for the contacts: use the one they own.
    data = robot.double_support_contacts.data
    rng = np.random.default_rng(0)
    q = robot.neutral()
    v = rng.normal(size=7)
    u = rng.normal(size=4)
    thrust = 2.0
    zero = np.zeros(7)
    foot = model.getFrameId("left_foot")
    thruster = model.getFrameId("thruster")
    contacts = robot.double_support_contacts
    jacobian = contacts.jacobian(q)
    tau = robot.generalized_force(q, u, thrust)
    cm, cd, settings = contacts.constraint_models, contacts.constraint_datas, contacts.settings

    def raw_foot_position():
        pin.forwardKinematics(model, data, q)
        return pin.updateFramePlacement(model, data, foot).translation

    def raw_drift():
        pin.forwardKinematics(model, data, q, v, zero)
        return pin.getFrameClassicalAcceleration(model, data, foot, LWA)

    def raw_energy():
        return (pin.computeKineticEnergy(model, data, q, v),
                pin.computePotentialEnergy(model, data, q))

    def raw_impact():
        pin.computeJointJacobians(model, data, q)
        return pin.impulseDynamics(model, data, q, v, jacobian, 0.0, 0.0)

    def raw_ds():
        return pin.constraintDynamics(model, data, q, v, tau, cm, cd, settings)

    def raw_ds_derivatives():
        pin.constraintDynamics(model, data, q, v, tau, cm, cd, settings)
        return pin.computeConstraintDynamicsDerivatives(model, data, cm, cd, settings)

    def ds_and_derivatives():
        return robot.double_support_derivatives(q, v, u, thrust)

    rows = [
        ("mass_matrix", lambda: robot.mass_matrix(q), lambda: pin.crba(model, data, q), 1.5),
        ("bias", lambda: robot.bias(q, v), lambda: pin.nonLinearEffects(model, data, q, v), 1.5),
        ("foot_jacobian", lambda: robot.foot_jacobian(q, "left"),
         lambda: pin.computeFrameJacobian(model, data, q, foot, LWA), 1.5),
        ("foot_position", lambda: robot.foot_position(q, "left"), raw_foot_position, None),
        ("foot_drift", lambda: robot.foot_drift(q, v, "left"), raw_drift, None),
        ("thrust_map", lambda: robot.thrust_map(q),
         lambda: pin.computeFrameJacobian(model, data, q, thruster, pin.LOCAL), None),
        ("com", lambda: robot.com(q), lambda: pin.centerOfMass(model, data, q, False), None),
        ("energy", lambda: robot.energy(q, v), raw_energy, None),
        ("impact", lambda: robot.impact(q, v), raw_impact, None),
        ("double_support", lambda: robot.double_support(q, v, u, thrust), raw_ds, None),
        ("double_support + derivatives", ds_and_derivatives, raw_ds_derivatives, None),
    ]
    print(f"{'call':<30}{'harpy us':>10}{'raw pin us':>12}{'ratio':>8}  target")
    for name, ours, raw, target in rows:
        ours_us = median_us(ours, args.repeat, args.number)
        raw_us = median_us(raw, args.repeat, args.number)
        if target is not None:
            verdict = f"<= {target}x: {'met' if ours_us / raw_us <= target else 'MISSED'}"
        elif name == "double_support + derivatives":
            verdict = f"< 50 us: {'met' if ours_us < 50 else 'MISSED'}"
        else:
            verdict = ""
        print(f"{name:<30}{ours_us:>10.2f}{raw_us:>12.2f}{ours_us / raw_us:>8.2f}  {verdict}")


if __name__ == "__main__":
    main()
