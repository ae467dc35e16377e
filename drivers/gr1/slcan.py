"""The slcan (Lawicel) ASCII protocol, adapter side: what a USB-CAN adapter speaks on its
serial port, so that pimd-emulate can present its CAN bus on a pseudo-terminal to python-can's
``slcan`` interface. Lines end in CR; the adapter answers a command with CR (BEL for an error).

Frames: ``tIIILDD..`` (standard id, 3 hex digits; length digit; data as hex), ``TIIIIIIIILDD..``
(extended), ``rIIIL`` / ``RIIIIIIIIL`` (remote). Commands used by python-can: ``C`` close,
``O`` open, ``L`` listen-only, ``Sn`` bitrate, ``sXXYY`` bit timing, ``V`` / ``N`` version and
serial number.
"""
from __future__ import annotations

from typing import NamedTuple

from pimd.drivers.gr1.errors import ProtocolError

OK = b"\r"
ERROR = b"\a"
VERSION_REPLY = b"V1013\r"
SERIAL_REPLY = b"NPIMD\r"
_HEX = set(b"0123456789abcdefABCDEF")


class SlcanFrame(NamedTuple):
    can_id: int
    data: bytes
    extended: bool = False
    remote: bool = False


def parse_line(line: bytes) -> SlcanFrame | bytes:
    """One line without its CR: a frame, or the command letter (with its argument) as bytes."""
    if not line:
        return b""
    kind = line[:1]
    if kind in (b"t", b"r", b"T", b"R"):
        extended = kind in (b"T", b"R")
        width = 8 if extended else 3
        head = line[1:1 + width + 1]
        if len(head) != width + 1 or not set(head) <= _HEX or not head[-1:].isdigit():
            raise ProtocolError(f"slcan: bad frame header {line[:12]!r}", frame="slcan frame")
        can_id, dlc = int(head[:width], 16), int(head[-1:])
        if dlc > 8 or can_id >= (1 << (29 if extended else 11)):
            raise ProtocolError(f"slcan: id 0x{can_id:X} or length {dlc} out of range in {line[:12]!r}", frame="slcan frame")
        body = line[2 + width:]
        if kind in (b"r", b"R"):
            if body:
                raise ProtocolError(f"slcan: remote frame with data {line!r}", frame="slcan frame")
            return SlcanFrame(can_id, b"", extended, True)
        if len(body) != 2 * dlc or not set(body) <= _HEX:
            raise ProtocolError(f"slcan: frame {line[:30]!r} has {len(body)} data digits, expected {2 * dlc}",
                                frame="slcan frame", expected=2 * dlc, actual=len(body))
        return SlcanFrame(can_id, bytes.fromhex(body.decode()), extended, False)
    if not kind.isalpha():
        raise ProtocolError(f"slcan: unknown command {line[:12]!r}", frame="slcan command")
    return line


def encode_frame(can_id: int, data: bytes) -> bytes:
    """A standard-id data frame as the adapter sends it to the host."""
    if not 0 <= can_id < 0x800 or len(data) > 8:
        raise ProtocolError(f"slcan: cannot encode id 0x{can_id:X} with {len(data)} bytes", frame="slcan frame")
    return b"t%03X%d%s\r" % (can_id, len(data), data.hex().upper().encode())


def command_reply(command: bytes) -> bytes:
    """The adapter's answer to a command line (python-can ignores most of them)."""
    letter = command[:1]
    if letter == b"V":
        return VERSION_REPLY
    if letter == b"N":
        return SERIAL_REPLY
    if command == b"" or letter in (b"C", b"O", b"L", b"S", b"s", b"Z", b"M", b"m", b"F"):
        return OK
    return ERROR
