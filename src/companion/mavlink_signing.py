"""MAVLink 2 signing for both processes' links: the key file, a stricter check, and why a frame failed.

One module for the companion (``companion.runtime.link``) and the simulator (``sim_bridge.link``), so
that the check below is the same on both sides of a signed link.

pymavlink's ``MAVLink.check_signature`` records a stream's timestamp *before* it has checked the
signature, so one forged frame (any key) with a timestamp far in the future, sent with the
(link id, system, component) of a real peer, makes every later genuine frame of that peer look
"old" and be dropped: a denial of service by anyone on the network. :func:`install` replaces the
check with one that verifies the signature first and only then the timestamp, and stores the
timestamp only for a frame that passed both (as the MAVLink signing specification requires).

A key file must not be readable by group or others (as ssh refuses an unprotected private key), and
:func:`rejection_kind` says why a frame was refused (unsigned, wrong key, old timestamp), so that the
first refused frame of each kind can be logged.

The module is pure apart from reading the key file: no sockets, no clocks (the caller passes the time).
"""

from __future__ import annotations

import hashlib
import os
import stat
import struct
from pathlib import Path
from typing import Any

from companion.config import ConfigError

#: pymavlink's MAVLINK_IFLAG_SIGNED (incompat_flags bit 0).
_IFLAG_SIGNED = 0x01
_SIGNATURE_LEN = 13
#: A new stream's first timestamp may lag ours by at most one minute (10 µs units), as pymavlink.
_NEW_STREAM_SLACK = 6000 * 1000
_TIMESTAMP = struct.Struct("<IH")
#: MAVLink's signing epoch, 2015-01-01 00:00:00 UTC, in Unix seconds.
SIGNING_EPOCH = 1420070400

#: Kinds of rejected frames, in the words the log uses.
UNSIGNED = "unsigned"
BAD_SIGNATURE = "bad signature (another key)"
OLD_TIMESTAMP = "old timestamp (a replay, or a stale stream)"


def read_key_file(path: str | Path, flag: str = "--signing-key") -> bytes:
    """The 32-byte key from a file of 64 hexadecimal characters that only its owner can read.

    Parameters
    ----------
    path : str or Path
        The key file.
    flag : str
        The flag to name in errors.

    Raises
    ------
    ConfigError
        The file cannot be read, group or others may read or write it (fix: ``chmod 600 FILE``), or
        it does not hold exactly 64 hexadecimal characters.
    """
    label = str(path)
    try:
        mode = os.stat(path).st_mode
        text = Path(path).read_text(encoding="ascii", errors="replace").strip()
    except FileNotFoundError:
        raise ConfigError(label, flag, "no such file") from None
    except OSError as exc:
        raise ConfigError(label, flag, f"cannot read: {exc.strerror or exc}") from None
    if stat.S_ISREG(mode) and mode & 0o077:
        raise ConfigError(label, flag, f"permissions {stat.S_IMODE(mode):04o} are too open: a signing key "
                          f"must be readable by its owner only (chmod 600 {label})")
    if len(text) != 64:
        raise ConfigError(label, flag, f"must hold 64 hexadecimal characters, got {len(text)}")
    try:
        return bytes.fromhex(text)
    except ValueError:
        raise ConfigError(label, flag, "must hold 64 hexadecimal characters") from None


def timestamp_from_unix(unix_seconds: float) -> int:
    """A signing timestamp (10 µs units since MAVLink's epoch, 2015-01-01) from Unix time in seconds."""
    return int((max(unix_seconds, SIGNING_EPOCH) - SIGNING_EPOCH) * 100_000)


def _signature(key: bytes, frame: bytes | bytearray) -> bytes:
    h = hashlib.sha256()
    h.update(key)
    h.update(frame[:-6])
    return h.digest()[:6]


def install(mav: Any, key: bytes, link_id: int, initial_timestamp: int) -> None:
    """Sign ``mav``'s outgoing frames with ``key`` and check incoming ones strictly.

    Parameters
    ----------
    mav : pymavlink MAVLink object
        The link's encoder/decoder.
    key : bytes
        32-byte secret key.
    link_id : int
        This link's signing link id (0..255).
    initial_timestamp : int
        Signing timestamp to start from, 10 µs units since 2015-01-01 (MAVLink's epoch).
    """
    signing = mav.signing
    signing.secret_key = key
    signing.sign_outgoing = True
    signing.allow_unsigned_callback = None   # only correctly signed frames count
    signing.link_id = link_id & 0xFF
    signing.timestamp = int(initial_timestamp)

    def check_signature(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        if _signature(key, msgbuf) != bytes(msgbuf[-6:]):
            return False   # not ours: it must not touch any stream's state
        low, high = _TIMESTAMP.unpack(bytes(msgbuf[-12:-6]))
        timestamp = low + (high << 32)
        stream = (msgbuf[-13], src_system, src_component)
        known = signing.stream_timestamps.get(stream)
        if known is not None:
            if timestamp <= known:
                return False
        elif timestamp + _NEW_STREAM_SLACK < signing.timestamp:
            return False
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True

    mav.check_signature = check_signature


def rejection_kind(frame: bytes | bytearray, key: bytes) -> str:
    """Why a frame the signed link refused was refused: one of UNSIGNED, BAD_SIGNATURE, OLD_TIMESTAMP.

    ``frame`` is the whole frame as received (pymavlink's BAD_DATA ``data``). A MAVLink 1 frame, or a
    MAVLink 2 frame without the signed flag, is unsigned; a signed one whose signature does not match
    the key was signed with another key; one whose signature matches was refused for its timestamp.
    """
    if len(frame) < 10 or frame[0] != 0xFD or not frame[2] & _IFLAG_SIGNED or len(frame) < 12 + _SIGNATURE_LEN:
        return UNSIGNED
    return OLD_TIMESTAMP if _signature(key, frame) == bytes(frame[-6:]) else BAD_SIGNATURE


def frame_identity(frame: bytes | bytearray) -> tuple[int, int, int] | None:
    """(message id, source system, source component) from a frame's header, None if too short."""
    if len(frame) >= 10 and frame[0] == 0xFD:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16), frame[5], frame[6]
    if len(frame) >= 6 and frame[0] == 0xFE:
        return frame[5], frame[3], frame[4]
    return None
