"""pickgraph.clients."""
