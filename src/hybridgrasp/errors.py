"""The one exception type that the CLI turns into a one-line message and exit status 2."""


class UserError(ValueError):
    """Bad input from the user: a wrong path, a malformed file, an out-of-range value."""
