"""pickgraph.plugins.sim."""
