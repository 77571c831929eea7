"""pickgraph.policy."""
