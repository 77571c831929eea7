"""pickgraph.service.commands: the ``pickgraph serve`` subcommand."""
