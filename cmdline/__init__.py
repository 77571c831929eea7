"""pickgraph.cmdline: what every command layer shares to build its flags (pydantic only)."""
