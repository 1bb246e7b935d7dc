"""User-facing interface: the ``magshield`` command line and rerun logging."""
