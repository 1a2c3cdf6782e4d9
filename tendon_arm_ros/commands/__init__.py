"""The ``tendon-arm`` subcommands, one module per area (``register(subparsers)``)."""


class CommandLineError(Exception):
    """A user-facing failure of a subcommand: printed as one line, exit status 2."""
