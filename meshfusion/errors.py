"""Errors a user can fix. The CLI prints them as one line on stderr and exits with code 2."""


class UserError(Exception):
    """Bad usage or bad input: one-line message, exit code 2, nothing written."""
