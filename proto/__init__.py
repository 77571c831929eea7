"""pickgraph.proto."""
