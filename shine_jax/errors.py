"""User-facing errors: their str() is one line, printed by the CLI without a traceback."""


class ShineError(Exception):
    """Base of every error a user can fix (bad data, bad checkpoint, bad arguments)."""
