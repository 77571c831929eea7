"""Motion backends: turn a pick-and-place request into a timed joint trajectory."""
