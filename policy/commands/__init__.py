"""Subcommands of the policy core."""
