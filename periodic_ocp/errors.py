"""Exception types. Every error raised for bad input names the offending field and the fix."""


class PeriodicOCPError(Exception):
    """Base class of the toolbox's own errors."""


class InputError(PeriodicOCPError, ValueError):
    """A user-supplied value (problem field, option, argument, initial guess) is invalid.

    ``field`` names the offending field so callers (the CLI, notebooks) can point at it.
    """

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(f"{field}: {message}")


class ProblemNotFoundError(InputError):
    """A problem name or path does not resolve to a problem factory."""


class ResultFileError(PeriodicOCPError, ValueError):
    """A result file is unreadable, corrupt, tampered with or of an unknown format version."""

    def __init__(self, path, message: str):
        self.path = str(path)
        super().__init__(f"{path}: {message}")
