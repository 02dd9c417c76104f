"""`plant-sim` subcommands: one module each, every module has ``add_subparser(subparsers)``."""
