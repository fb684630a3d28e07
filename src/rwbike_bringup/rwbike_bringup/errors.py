"""The error type of the ``rwbike`` command (in its own module so that running
``python -m rwbike_bringup.cli`` and importing the subcommands share one class).

docs/architecture.md (rwbike_bringup: which module to open).
"""


class CommandError(Exception):
    """A failure to report as a one-line message with a non-zero exit code."""

    def __init__(self, message: str, code: int = 1):
        super().__init__(message)
        self.code = code
