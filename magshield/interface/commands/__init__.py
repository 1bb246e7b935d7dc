"""One module per ``magshield`` subcommand: ``add_arguments(parser)`` and ``run(args)``."""
