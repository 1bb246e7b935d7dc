"""One module per ``magshield`` subcommand; each defines ``add_arguments(parser)`` and ``run(args)``."""
