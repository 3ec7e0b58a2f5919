"""Error types. Every message names the case-file key and the fix, on one line."""

from ._core import DivergenceError, PeripointError


class CaseError(PeripointError):
    """A case file (or an override) is malformed or physically meaningless."""


__all__ = ["CaseError", "DivergenceError", "PeripointError"]
