"""Subcommands of the ``rwbike`` command, one module each (see :mod:`rwbike_bringup.cli`)."""
