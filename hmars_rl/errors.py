"""User-facing errors.

Every mistake a user can make (a bad map file, a config value out of range, a start cell
inside an obstacle) raises a subclass of :class:`HmarsError`. The CLI prints its message on
one line and exits with code 2; anything else is a bug and keeps its traceback.
"""


class HmarsError(Exception):
    """A user's mistake, reported as one clear line naming the file/field and the value."""


class ConfigError(HmarsError, ValueError):
    """A config has an unknown key, a wrong type or an inconsistent value."""


class MapError(HmarsError, ValueError):
    """A map file is malformed or truncated, has no free cell, or cannot be found."""


class CheckpointError(HmarsError, ValueError):
    """A checkpoint is truncated or corrupt, or was written by another version or config."""


class StorageError(HmarsError):
    """A file of the run cannot be written (a full disk, a lost mount); what was written before is kept."""


class TrainingDivergedError(HmarsError, ArithmeticError):
    """A training loss or gradient became NaN or infinite; the optimiser did not take that step."""
