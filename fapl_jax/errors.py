"""User-facing errors: one line that names the input and the fix."""


class UserError(Exception):
    """Bad input from the user (a file, a flag, a shape). The CLIs print it as one line."""
