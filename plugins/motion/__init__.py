"""Motion backends: turn a pick-and-place request into a timed joint trajectory.

``PickAndPlace`` (``pick_and_place``) plans top-down pick-and-places for any ``arm.Arm``;
``PandaPickAndPlace`` (``panda``, entry point ``panda``) is it for a Franka Panda (kinematics in
``kinematics``), ``urdf.UrdfPickAndPlace`` (entry point ``urdf``, the ``urdf`` extra) for an arm read
from its URDF. The primitive's building blocks are in ``primitive``, its straight lines' joint paths
in ``candidates``, its paths through the via points in ``via_points``, what it keeps clear of in
``keeping_clear``, its TOPP-RA timing in ``timing`` and the timing glue in ``schedule``; the planned
trajectory is ``trajectory.SampledTrajectory``. They refuse with ``MotionError``,
whose ``code`` is a stable string.
"""

from pickgraph.plugins.motion.kinematics import MotionError
from pickgraph.plugins.motion.panda import PandaPickAndPlace
from pickgraph.plugins.motion.pick_and_place import PickAndPlace
from pickgraph.plugins.motion.trajectory import SampledTrajectory, check_trajectory

__all__ = ["MotionError", "PandaPickAndPlace", "PickAndPlace", "SampledTrajectory", "check_trajectory"]
