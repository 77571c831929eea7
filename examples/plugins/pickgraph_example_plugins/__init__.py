"""Template pickgraph plugins: ``blobs`` (perception), ``gantry`` (motion) and ``gantry`` (cell).

Copy this folder, rename the package and the entry points in ``pyproject.toml``, and change what
the comments marked CHANGE say. docs/plugins.md in the pickgraph repository walks through them.
"""
