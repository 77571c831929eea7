"""pickgraph: which cube to pick, and in which goal to place it."""

__version__ = "0.1.0"
