"""Median microseconds per call of the dynamics API next to the raw Pinocchio calls under it.

    python benchmarks/dynamics.py [--rounds 31] [--number 2000]

The speed of this machine drifts by up to 2x within a minute, so each row alternates rounds
of the harpy call and of the raw call: the ratio is the median of the per-round ratios, and
the times are the medians of the rounds.

Targets (issue 2): within 1.5x of raw Pinocchio for mass_matrix, bias and foot_jacobian;
double_support plus its derivatives under 50 us. The raw call of a planar quantity includes
the same (x, z) row selection. Every harpy call checks its inputs (size, NaN and inf).
"""

from __future__ import annotations

import argparse
import statistics
import timeit

import numpy as np
import pinocchio as pin

import harpy

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
PLANE_ROWS = slice(0, 3, 2)  # the raw calls select the same (x, z) rows as the API


def paired_medians(ours, raw, rounds: int, number: int) -> tuple[float, float, float]:
    """Median us per call of ``ours`` and of ``raw``, and the median of their round ratios."""
    ours_s, raw_s = [], []
    for _ in range(rounds):
        ours_s.append(timeit.timeit(ours, number=number))
        raw_s.append(timeit.timeit(raw, number=number))
    ratio = statistics.median(a / b for a, b in zip(ours_s, raw_s, strict=True))
    return (statistics.median(ours_s) / number * 1e6, statistics.median(raw_s) / number * 1e6,
            ratio)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=31)
    parser.add_argument("--number", type=int, default=2000)
    args = parser.parse_args()

    robot = harpy.load()
    model = robot.model
    contacts = robot.double_support_contacts
    # Each raw call works on the Data its harpy call uses: the robot's, and for the contact
    # calls the one the contacts own (initialised for them).
    data, contact_data = robot.data, contacts.data
    rng = np.random.default_rng(0)
    q = robot.neutral()
    v = rng.normal(size=7)
    u = rng.normal(size=4)
    thrust = 2.0
    zero = np.zeros(7)
    foot = model.getFrameId("left_foot")
    thruster = model.getFrameId("thruster")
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
        pin.computeJointJacobians(model, contact_data, q)
        return pin.impulseDynamics(model, contact_data, q, v, jacobian, 0.0, 0.0)

    def raw_ds():
        return pin.constraintDynamics(model, contact_data, q, v, tau, cm, cd, settings)

    def raw_ds_derivatives():
        pin.constraintDynamics(model, contact_data, q, v, tau, cm, cd, settings)
        return pin.computeConstraintDynamicsDerivatives(model, contact_data, cm, cd, settings)

    def ds_and_derivatives():
        return robot.double_support_derivatives(q, v, u, thrust)

    rows = [
        ("mass_matrix", lambda: robot.mass_matrix(q), lambda: pin.crba(model, data, q), 1.5),
        ("bias", lambda: robot.bias(q, v), lambda: pin.nonLinearEffects(model, data, q, v), 1.5),
        ("foot_jacobian", lambda: robot.foot_jacobian(q, "left"),
         lambda: pin.computeFrameJacobian(model, data, q, foot, LWA)[PLANE_ROWS], 1.5),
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
        ours_us, raw_us, ratio = paired_medians(ours, raw, args.rounds, args.number)
        if target is not None:
            verdict = f"<= {target}x: {'met' if ratio <= target else 'MISSED'}"
        elif name == "double_support + derivatives":
            verdict = f"< 50 us: {'met' if ours_us < 50 else 'MISSED'}"
        else:
            verdict = ""
        print(f"{name:<30}{ours_us:>10.2f}{raw_us:>12.2f}{ratio:>8.2f}  {verdict}")


if __name__ == "__main__":
    main()
