"""Why identification stopped, as exception classes (the CLI maps them to exit code 1). No
imports beyond the standard library, so that the CLI can catch them without loading the fit."""
from __future__ import annotations

from collections.abc import Sequence


class IdentificationError(RuntimeError):
    """Identification cannot go on; the message (one line) says why."""


class MissingData(IdentificationError):
    """A recording lacks what the fit needs (a topic, enough samples)."""


class NotIdentifiable(IdentificationError):
    """The data do not determine some of the freed parameters; ``names`` says which."""

    def __init__(self, message: str, names: Sequence[str]) -> None:
        super().__init__(message)
        self.names = tuple(names)
