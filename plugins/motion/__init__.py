"""Motion backends: turn a pick-and-place request into a timed joint trajectory.

``PandaPickAndPlace`` plans for a Franka Panda (kinematics in ``kinematics``, the primitive's building
blocks in ``primitive``); it refuses with ``MotionError``, whose ``code`` is a stable string.
"""

from pickgraph.plugins.motion.kinematics import MotionError
from pickgraph.plugins.motion.panda import PandaPickAndPlace, SampledTrajectory, check_trajectory

__all__ = ["MotionError", "PandaPickAndPlace", "SampledTrajectory", "check_trajectory"]
