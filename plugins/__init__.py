"""pickgraph.plugins."""
