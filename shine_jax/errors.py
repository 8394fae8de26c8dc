"""User-facing errors: their str() is one line, printed by the CLI without a traceback.

This module imports nothing, so the flax-free runtime (shine_jax.runtime) can raise the same
classes as the rest of the package.
"""


class ShineError(Exception):
    """Base of every error a user can fix (bad data, bad checkpoint, bad arguments)."""


class CheckpointError(ShineError):
    """A checkpoint or exported step artifact that cannot be used (missing, foreign, corrupt,
    wrong version or shapes)."""


class UserError(ShineError):
    """Bad arguments or inputs (a flag, a leaf's shape or dtype, a missing file)."""


class DataError(ShineError):
    """ETH/UCY data that cannot be used (missing file, wrong checksum, malformed line)."""


def check_choice(value, valid, *, name: str) -> None:
    """ValueError (one line) unless value is one of valid: the config fields with a closed set
    of string options check themselves with it at construction."""
    if value not in valid:
        raise ValueError(f"unknown {name} {value!r}; expected one of {tuple(valid)}")
