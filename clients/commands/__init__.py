"""pickgraph.clients.commands: the ``decide``, ``perceive`` and ``info`` subcommands."""
