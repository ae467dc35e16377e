"""The one error the wire decoders raise."""
from __future__ import annotations


class ProtocolError(ValueError):
    """A frame that does not decode (wrong length, unknown command, non-finite value) or a
    value that cannot be encoded. Carries what was being handled so a driver can turn it
    into a Fault without parsing the message."""

    def __init__(self, message: str, *, frame: str, expected: int | None = None, actual: int | None = None):
        super().__init__(message)
        self.frame = frame  # e.g. "FSA 0x1A read position/velocity/current reply", "MIT reply"
        self.expected = expected  # expected length in bytes, when the length was wrong
        self.actual = actual
