"""HSV colour + depth pose estimation of cubes: entry point ``hsv`` of ``pickgraph.perception``.

The cell description (``pickgraph.proto.cell``) gives the cube edge, the type palette and the
table's colour; nothing here keeps its own copy.

1. Each pixel's height above the world's floor comes from its depth (pinhole intrinsics,
   camera-to-world pose, OpenCV axes). The table is the most common height (or ``table_z``).
2. White balance: the table pixels' median colour is mapped onto the cell's ``table_rgb`` by one
   gain per channel, which undoes the colour and brightness of the light (a camera's sRGB values
   are a power of linear light, so a gain on linear light is a gain on them too).
3. Cube pixels are saturated, bright and above the table; each takes the palette type nearest in
   hue, if within the tolerance (at most half the hue gap to the next palette colour).
4. Cubes rest on the table or on each other, so a pixel's height tells which layer of cubes it lies
   in (a level pixel on a layer boundary is a top face, of the layer below). Pixels of one type in
   one layer are grouped by where they lie on the table; groups that fit in one cube's footprint
   together are one cube seen in pieces (a stack in front hides its middle), and a group as long
   or wide as several cubes (cubes side by side, as in a pyramid) is split into that many.
5. A cube whose top face is seen is placed at that face's centre, half an edge lower, turned by the
   face's yaw (modulo a quarter turn). A cube under another shows only side faces: its yaw is the
   one that lines them up, its centre half an edge behind them.
6. A cube with a pixel on the picture's border may lie partly outside it: its pose cannot be
   trusted, so it is left out of the scene graph and reported in ``Reading.cut``.

The estimator sees what one view shows: a cube hidden behind a taller stack is not reported
(``pickgraph.plugins.perception.fusion`` merges several views).

Bounded by construction, whatever the frame holds: depth outside ``MIN_DEPTH_M``..``MAX_DEPTH_M``
(``pickgraph.proto.frames``) is no measurement; cube pixels are read up to ``MAX_LAYERS`` layers
over the table; every array is as long as the picture's pixels (or a fixed size), none sized by
the range of the depths or of the points' heights and places (histograms are sorted counts, the
footprint grid is sparse where a dense one would outgrow the points); and the work that grows
faster than the pixels (grouping pieces, splitting groups into cubes) has fixed budgets
(``MAX_CUBES``, ``MAX_MERGE_CHECKS``, ``MAX_CUBES_PER_GROUP``, ``MAX_KMEANS_POINTS``): a frame past
them is refused with ValueError (no scene of at most ``MAX_ENTITIES`` cubes looks like it). Memory
for one frame: at most ``MEMORY_BYTES_PER_PIXEL`` bytes per pixel beyond the frame's own arrays,
plus a few MiB; time: O(P log P) in the pixels P plus the fixed budgets.

Modules: ``plugin`` (the plugin class and its reading of a frame, in the steps above), ``depth``
(1, 4: heights, the table, layers, level faces), ``colour`` (2, 3), ``grouping`` (4, with the
budgets), ``pose`` (5), ``bins`` (the histograms they share).
"""

from pickgraph.plugins.perception.hsv.plugin import (
    MEMORY_BYTES_PER_PIXEL,
    HsvDepthPerception,
    Reading,
    SeenCube,
)

__all__ = ["MEMORY_BYTES_PER_PIXEL", "HsvDepthPerception", "Reading", "SeenCube"]
