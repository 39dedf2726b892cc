"""Harpy's dynamics: the Pinocchio model, its single-support reduction, contacts and VLIP."""

from harpy.dynamics.contact import (
    ConstrainedDynamics,
    ConstrainedDynamicsDerivatives,
    ContactDynamics,
    ImpactResult,
    PointContacts,
)
from harpy.dynamics.coulomb import Friction
from harpy.dynamics.robot import (
    ACTUATED_JOINT_NAMES,
    COORDINATE_NAMES,
    FEET,
    DoubleSupportDerivatives,
    Energy,
    Robot,
    load,
)
from harpy.dynamics.single_support import SingleSupportModel, SingleSupportTerms
from harpy.dynamics.vlip import VlipTerms, vlip_joint_torques, vlip_terms

__all__ = [
    "ACTUATED_JOINT_NAMES", "COORDINATE_NAMES", "FEET", "ConstrainedDynamics",
    "ConstrainedDynamicsDerivatives", "ContactDynamics", "DoubleSupportDerivatives", "Energy",
    "Friction", "ImpactResult",
    "PointContacts", "Robot", "SingleSupportModel", "SingleSupportTerms", "VlipTerms", "load",
    "vlip_joint_torques", "vlip_terms",
]
