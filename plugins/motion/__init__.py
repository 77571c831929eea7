"""Motion backends: turn a pick-and-place request into a timed joint trajectory.

``PickAndPlace`` plans top-down pick-and-places for any ``arm.Arm``; ``PandaPickAndPlace`` (entry
point ``panda``) is it for a Franka Panda (kinematics in ``kinematics``), ``urdf.UrdfPickAndPlace``
(entry point ``urdf``, the ``urdf`` extra) for an arm read from its URDF. The primitive's building
blocks are in ``primitive``, its TOPP-RA timing in ``timing``. They refuse with ``MotionError``,
whose ``code`` is a stable string.
"""

from pickgraph.plugins.motion.kinematics import MotionError
from pickgraph.plugins.motion.panda import (
    PandaPickAndPlace,
    PickAndPlace,
    SampledTrajectory,
    check_trajectory,
)

__all__ = ["MotionError", "PandaPickAndPlace", "PickAndPlace", "SampledTrajectory", "check_trajectory"]
