"""Subcommands of the ``morphogear`` CLI, one module each."""
