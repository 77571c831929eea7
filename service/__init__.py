"""pickgraph.service."""
