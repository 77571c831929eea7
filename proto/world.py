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
"""Where stacks are built and goals lie (and set-aside cubes go)."""
TABLE_X_M = (0.15, 1.05)
TABLE_Y_M = (-0.55, 0.55)
"""The table top's extent, around the workspace: a cube knocked or dropped anywhere on it stays in
the scene (whether the arm reaches it is the motion plugin's to say)."""
TEST_DISC_CENTRE_M = (0.5, 0.0)
TEST_DISC_RADIUS_M = 0.1
"""Training positions avoid this disc, so that test scenes can probe unseen positions."""

TYPE_COLOURS_RGB: tuple[tuple[int, int, int], ...] = (
    (220, 30, 30),  # 0 red       (hue   0°)
    (30, 170, 40),  # 1 green     (hue 125°)
    (30, 60, 220),  # 2 blue      (hue 230°)
    (235, 200, 20),  # 3 yellow   (hue  50°)
    (200, 30, 200),  # 4 magenta  (hue 300°)
    (20, 190, 200),  # 5 cyan     (hue 183°)
    (240, 120, 20),  # 6 orange   (hue  26°)
    (120, 40, 210),  # 7 violet   (hue 267°)
)
"""The colour of each cube type (sRGB): what a camera sees and what perception looks for. Hues
are at least 23° apart and saturation high, so that hue alone tells the types apart."""

TABLE_RGB: tuple[int, int, int] = (150, 150, 145)
"""The table top's colour (sRGB) under the light the type colours are given for: perception
white-balances each picture so that the table shows this colour."""
