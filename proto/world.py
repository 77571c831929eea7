"""The physical world every part of pickgraph agrees on: cube size, table height, workspace.

Positions are cube centres in the world frame, in metres; orientations are unit quaternions
(w, x, y, z). The numbers are the paper's (Section V-A).
"""

CUBE_EDGE_M = 0.02
"""Edge of every object and goal cube."""

TABLE_Z_M = 0.2
"""Height of the table top; a cube lying on it has its centre at TABLE_Z_M + CUBE_EDGE_M / 2."""

WORKSPACE_X_M = (0.3, 0.7)
WORKSPACE_Y_M = (-0.2, 0.2)
TEST_DISC_CENTRE_M = (0.5, 0.0)
TEST_DISC_RADIUS_M = 0.1
"""Training positions avoid this disc, so that test scenes can probe unseen positions."""
