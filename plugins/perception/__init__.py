"""pickgraph.plugins.perception."""
