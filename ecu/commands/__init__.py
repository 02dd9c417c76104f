"""`ecu` subcommands: one module each, with ``add_subparser(subparsers)``."""
