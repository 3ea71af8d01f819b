"""Typed exceptions of threeview. Every error the core reports maps to one of these."""

from __future__ import annotations


class ThreeViewError(Exception):
    """Base class of all threeview errors."""


class InvalidInputError(ThreeViewError, ValueError):
    """An argument is malformed (shape, dtype, NaN/Inf, rank of F, sizes that disagree)."""

    def __init__(self, message: str, argument: str | None = None):
        super().__init__(message)
        self.argument = argument


class TooFewMatchesError(InvalidInputError):
    """A pair has fewer point matches than a step needs."""

    def __init__(self, message: str, pair=None, got: int | None = None, needed: int | None = None):
        super().__init__(message, argument=None if pair is None else f"matches{pair[0]}{pair[1]}")
        self.pair = None if pair is None else tuple(pair)
        self.got = got
        self.needed = needed


class ImaginaryFocalLengthError(ThreeViewError):
    """The fundamental matrices admit no real focal length for ``camera`` (paper Eq. 6)."""

    def __init__(self, message: str, camera: int | None = None):
        super().__init__(message)
        self.camera = camera


class DegenerateConfigurationError(ThreeViewError):
    """The geometry does not determine the result (fixating pair for two views, undetermined
    signs, pure rotation, ...)."""


class ConvergenceError(ThreeViewError):
    """An iteration reached its bound without converging."""


class OutputError(ThreeViewError):
    """An output could not be written or does not read back (disk full, a concurrent run): the
    target is left as it was."""


class InternalError(ThreeViewError):
    """A bug in threeview (a Rust panic caught at the boundary)."""


__all__ = [
    "ThreeViewError",
    "InvalidInputError",
    "TooFewMatchesError",
    "ImaginaryFocalLengthError",
    "DegenerateConfigurationError",
    "ConvergenceError",
    "InternalError",
    "OutputError",
]
