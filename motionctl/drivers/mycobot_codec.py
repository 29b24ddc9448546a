"""The myCobot / mechArm serial protocol as bytes: encoders and an incremental decoder, no I/O.

Frame (``docs/mycobot-protocol.md``)::

    FE FE LEN CMD DATA... FA        LEN = len(DATA) + 2, the whole frame is LEN + 3 bytes

No checksum (``FA`` is a footer). Numbers are big-endian int16: positions in 0.1 mm, the angles
``rx, ry, rz`` in 0.01 degree; the speed (1-100) and the motion mode (0 joint path, 1 linear)
are one byte each. Every reply echoes the request's CMD.

Rounding. The vendor client (pymycobot ``DataProcessor._coord2int`` / ``_angle2int``) truncates
with ``int(v * 10)`` / ``int(v * 100)``, which loses one step whenever the float product falls
just short of an integer (``4.35 * 100 == 434.99999999999994 -> 434``) and biases every other
value towards zero. This codec rounds to the nearest step (:func:`round`, ties to even), so it
equals the vendor's bytes exactly when the value is already at the device resolution *and*
the vendor's product is exact; it differs by one step otherwise, always in favour of the value
asked for (the tests pin both cases).

Range. Values the arm cannot take are refused with :class:`ValueRangeError` naming the axis and
the value, instead of wrapping an int16: by default the myCobot 280 box of the vendor's
``robot_info.py`` (x, y within +-281.45 mm, z from -70 to 412.67 mm, angles within +-180 deg);
with ``limits=None`` only the int16 range is enforced.

The decoder takes arbitrary chunks and yields complete frames; after garbage or a torn frame it
resynchronizes on the next ``FE FE`` whose length, command and footer are plausible. With no
checksum, garbage that happens to form a plausible frame cannot be told from one; checking the
data length each command allows makes that unlikely.
"""

from __future__ import annotations

import math
import numbers
import struct
from enum import IntEnum
from typing import NamedTuple

from ..errors import MotionError

__all__ = [
    "Cmd", "HEADER", "FOOTER", "MAX_LEN", "POS_SCALE", "ANG_SCALE", "AXES",
    "MYCOBOT280_LIMITS", "ValueRangeError", "FrameError", "Frame", "Decoder",
    "frame", "coords_to_ints", "ints_to_coords",
    "send_coords", "send_coords_ints", "get_coords", "power_on", "power_off", "is_power_on", "release_all_servos",
    "focus_all_servos", "pause", "resume", "stop", "is_paused", "is_moving", "is_in_position",
    "set_fresh_mode", "get_fresh_mode",
    "reply", "status_reply", "coords_reply",
]

HEADER = 0xFE
FOOTER = 0xFA
#: The vendor client drops any frame whose LEN byte exceeds 30; so do we.
MAX_LEN = 30
POS_SCALE = 10      # device units per mm
ANG_SCALE = 100     # device units per degree
AXES = ("x", "y", "z", "rx", "ry", "rz")
_INT16 = (-32768, 32767)

#: (min, max) per axis, mm and degrees: myCobot 280, pymycobot ``robot_info.py`` (4.0.7).
MYCOBOT280_LIMITS = (
    (-281.45, 281.45), (-281.45, 281.45), (-70.0, 412.67),
    (-180.0, 180.0), (-180.0, 180.0), (-180.0, 180.0),
)


class Cmd(IntEnum):
    """Command bytes this codec speaks (pymycobot ``ProtocolCode`` names)."""

    POWER_ON = 0x10
    POWER_OFF = 0x11
    IS_POWER_ON = 0x12
    RELEASE_ALL_SERVOS = 0x13
    SET_FRESH_MODE = 0x16
    GET_FRESH_MODE = 0x17
    GET_COORDS = 0x23
    SEND_COORDS = 0x25
    PAUSE = 0x26
    IS_PAUSED = 0x27
    RESUME = 0x28
    STOP = 0x29
    IS_IN_POSITION = 0x2A
    IS_MOVING = 0x2B
    FOCUS_SERVO = 0x57


_STATUS = frozenset({Cmd.POWER_ON, Cmd.POWER_OFF, Cmd.RELEASE_ALL_SERVOS, Cmd.SET_FRESH_MODE,
                     Cmd.SEND_COORDS, Cmd.PAUSE, Cmd.RESUME, Cmd.STOP, Cmd.FOCUS_SERVO})
_FLAG = frozenset({Cmd.IS_POWER_ON, Cmd.IS_PAUSED, Cmd.IS_MOVING, Cmd.IS_IN_POSITION,
                   Cmd.GET_FRESH_MODE})

#: Allowed DATA lengths of a request (what a client sends) per command.
REQUEST_DATA = {c: frozenset({0}) for c in Cmd}
REQUEST_DATA.update({
    Cmd.SEND_COORDS: frozenset({13, 14}),      # 12-byte pose, speed[, mode]
    Cmd.IS_IN_POSITION: frozenset({13}),       # 12-byte pose, flag (1 coords, 0 angles)
    Cmd.SET_FRESH_MODE: frozenset({1}),
    Cmd.RELEASE_ALL_SERVOS: frozenset({0, 1}),  # optional 1 = undamped
    Cmd.FOCUS_SERVO: frozenset({1}),           # servo id, 0 = all
})
#: Allowed DATA lengths of a reply per command. Status replies are one byte (``FE FE 03 25 01
#: FA``); zero is accepted too, since a firmware that acknowledges without a status still acks.
REPLY_DATA = {c: frozenset({0, 1}) for c in _STATUS}
REPLY_DATA.update({c: frozenset({1}) for c in _FLAG})
REPLY_DATA[Cmd.GET_COORDS] = frozenset({0, 12})      # empty: the arm has no pose to give


class ValueRangeError(MotionError, ValueError):
    """A value the device cannot represent or the arm cannot take (named in the message)."""


class FrameError(MotionError, ValueError):
    """A frame that cannot be built (payload too long for the LEN byte)."""


# --------------------------------------------------------------------------------------------
# encoding
# --------------------------------------------------------------------------------------------
def frame(cmd: int, data: bytes = b"") -> bytes:
    """``FE FE LEN CMD DATA FA`` for command byte ``cmd``.

    Raises
    ------
    FrameError
        ``cmd`` is not a byte, or ``data`` would make LEN exceed :data:`MAX_LEN`.
    """
    if not 0 <= int(cmd) <= 0xFF:
        raise FrameError(f"command byte must be 0..255, got {cmd!r}")
    n = len(data) + 2
    if n > MAX_LEN:
        raise FrameError(f"frame data of {len(data)} bytes exceeds LEN {MAX_LEN}")
    return bytes((HEADER, HEADER, n, int(cmd))) + bytes(data) + bytes((FOOTER,))


def _check_number(v, what):
    if isinstance(v, bool) or not isinstance(v, (int, float)) and not hasattr(v, "__float__"):
        raise ValueRangeError(f"{what} must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ValueRangeError(f"{what} must be finite, got {v!r}")
    return v


def coords_to_ints(coords, limits=MYCOBOT280_LIMITS) -> tuple:
    """Six device integers for ``[x, y, z, rx, ry, rz]`` (mm, degrees), rounded to the step.

    Parameters
    ----------
    coords : sequence of 6 numbers
        Position in mm, orientation ``rx, ry, rz`` in degrees (the arm's Euler angles, see
        :mod:`motionctl.euler`).
    limits : sequence of 6 (min, max) pairs, or None
        Per-axis range, mm and degrees, checked on the value before rounding (default: the
        myCobot 280). ``None`` checks only that the value fits an int16.

    Returns
    -------
    tuple of 6 int
        ``round(v * 10)`` for x, y, z and ``round(v * 100)`` for the angles.

    Raises
    ------
    ValueRangeError
        Not six values, a non-finite value, a value outside ``limits``, or one whose device
        integer overflows an int16; the message names the axis and the value.
    """
    try:
        vals = list(coords)
    except TypeError:
        raise ValueRangeError(f"coords must be 6 numbers [x, y, z, rx, ry, rz], got {coords!r}") from None
    if len(vals) != 6:
        raise ValueRangeError(f"coords must be 6 numbers [x, y, z, rx, ry, rz], got {len(vals)}: {vals!r}")
    out = []
    for i, (name, v) in enumerate(zip(AXES, vals)):
        unit = "mm" if i < 3 else "deg"
        v = _check_number(v, name)
        if limits is not None:
            lo, hi = limits[i]
            if not lo <= v <= hi:
                raise ValueRangeError(f"{name} = {v:g} {unit} is outside the arm's range"
                                      f" [{lo:g}, {hi:g}] {unit}")
        n = round(v * (POS_SCALE if i < 3 else ANG_SCALE))
        if not _INT16[0] <= n <= _INT16[1]:
            raise ValueRangeError(f"{name} = {v:g} {unit} does not fit the protocol's int16"
                                  f" ({n} steps of {'0.1 mm' if i < 3 else '0.01 deg'})")
        out.append(n)
    return tuple(out)


def ints_to_coords(ints) -> tuple:
    """``[x, y, z, rx, ry, rz]`` (mm, degrees) of six device integers."""
    ints = tuple(int(n) for n in ints)
    if len(ints) != 6:
        raise ValueRangeError(f"need 6 device integers, got {len(ints)}")
    return tuple(n / POS_SCALE for n in ints[:3]) + tuple(n / ANG_SCALE for n in ints[3:])


def _byte(v, name, lo, hi):
    if isinstance(v, bool) or not isinstance(v, numbers.Integral) and not (
            isinstance(v, float) and v.is_integer()):
        raise ValueRangeError(f"{name} must be an integer {lo}..{hi}, got {v!r}")
    if not lo <= int(v) <= hi:
        raise ValueRangeError(f"{name} = {v!r} is outside {lo}..{hi}")
    return int(v)


def _pose_bytes(ints) -> bytes:
    return struct.pack(">6h", *ints)   # ints already range-checked


def send_coords(coords, speed: int, mode: int | None = 1, limits=MYCOBOT280_LIMITS) -> bytes:
    """SEND_COORDS (0x25): move to ``coords`` (mm, deg) at ``speed`` (1-100).

    ``mode`` 0 = joint-interpolated path, 1 = linear; ``None`` omits the byte (the vendor
    client's ``send_coords(coords, speed)``). Raises :class:`ValueRangeError` on bad values.
    """
    return send_coords_ints(coords_to_ints(coords, limits), speed, mode)


def send_coords_ints(ints, speed: int, mode: int | None = 1) -> bytes:
    """SEND_COORDS of six device integers (0.1 mm, 0.01 deg) already checked and rounded."""
    ints = tuple(ints)
    if len(ints) != 6 or not all(isinstance(n, numbers.Integral) and _INT16[0] <= n <= _INT16[1]
                                 for n in ints):
        raise ValueRangeError(f"need 6 int16 device integers, got {ints!r}")
    data = _pose_bytes([int(n) for n in ints]) + bytes((_byte(speed, "speed", 1, 100),))
    if mode is not None:
        data += bytes((_byte(mode, "mode", 0, 1),))
    return frame(Cmd.SEND_COORDS, data)


def is_in_position(coords, limits=MYCOBOT280_LIMITS) -> bytes:
    """IS_IN_POSITION (0x2A) for a Cartesian pose (mm, deg), flag 1 = coords."""
    return frame(Cmd.IS_IN_POSITION, _pose_bytes(coords_to_ints(coords, limits)) + b"\x01")


def set_fresh_mode(mode: int) -> bytes:
    """SET_FRESH_MODE (0x16): 1 = the latest command wins (streaming), 0 = queue."""
    return frame(Cmd.SET_FRESH_MODE, bytes((_byte(mode, "fresh mode", 0, 1),)))


def release_all_servos(undamped: bool | None = None) -> bytes:
    """RELEASE_ALL_SERVOS (0x13): the joints go limp (hand guiding); ``undamped`` adds 0x01."""
    return frame(Cmd.RELEASE_ALL_SERVOS, b"" if undamped is None else bytes((1 if undamped else 0,)))


def focus_all_servos() -> bytes:
    """FOCUS_SERVO (0x57) with id 0: lock every joint where it is."""
    return frame(Cmd.FOCUS_SERVO, b"\x00")


def _simple(cmd):
    def enc() -> bytes:
        return frame(cmd)
    enc.__name__ = cmd.name.lower()
    enc.__doc__ = f"{cmd.name} (0x{int(cmd):02X}), no data."
    return enc


get_coords = _simple(Cmd.GET_COORDS)
power_on = _simple(Cmd.POWER_ON)
power_off = _simple(Cmd.POWER_OFF)
is_power_on = _simple(Cmd.IS_POWER_ON)
pause = _simple(Cmd.PAUSE)
resume = _simple(Cmd.RESUME)
stop = _simple(Cmd.STOP)
is_paused = _simple(Cmd.IS_PAUSED)
is_moving = _simple(Cmd.IS_MOVING)
get_fresh_mode = _simple(Cmd.GET_FRESH_MODE)


# replies (what the arm sends; the emulator uses these)
def reply(cmd: int, data: bytes = b"") -> bytes:
    """A reply frame: the same layout as a request, echoing ``cmd``."""
    return frame(cmd, data)


def status_reply(cmd: int, value: int = 1) -> bytes:
    """One-byte status / flag reply, e.g. ``FE FE 03 25 01 FA`` acknowledging SEND_COORDS."""
    return frame(cmd, bytes((int(value) & 0xFF,)))


def coords_reply(ints) -> bytes:
    """GET_COORDS reply carrying six device integers."""
    return frame(Cmd.GET_COORDS, _pose_bytes(ints))


# --------------------------------------------------------------------------------------------
# decoding
# --------------------------------------------------------------------------------------------
class Frame(NamedTuple):
    """One decoded frame.

    Attributes
    ----------
    cmd : int
        Command byte (a :class:`Cmd` when known).
    data : bytes
        The DATA bytes.
    value : object
        ``data`` decoded for the decoder's role. Replies: ``int`` status / flag, or a tuple of
        6 floats ``(x, y, z mm, rx, ry, rz deg)`` for GET_COORDS (``None`` if it came empty). Requests: ``None`` for no data,
        a dict ``{"coords": (6 floats), "ints": (6 int), "speed", "mode"}`` for SEND_COORDS,
        ``{"coords", "ints", "flag"}`` for IS_IN_POSITION, else the first data byte.
    raw : bytes
        The whole frame as received.
    """

    cmd: int
    data: bytes
    value: object
    raw: bytes


_POSE = struct.Struct(">6h")
_CMDS = {int(c): c for c in Cmd}


def _decode_reply(cmd, data):
    if cmd == Cmd.GET_COORDS:
        if not data:
            return None
        x, y, z, a, b, c = _POSE.unpack(data)
        return (x / POS_SCALE, y / POS_SCALE, z / POS_SCALE, a / ANG_SCALE, b / ANG_SCALE, c / ANG_SCALE)
    return data[0] if data else None


def _decode_request(cmd, data):
    if cmd in (Cmd.SEND_COORDS, Cmd.IS_IN_POSITION) and len(data) >= 13:
        ints = struct.unpack(">6h", data[:12])
        out = {"ints": ints, "coords": ints_to_coords(ints)}
        if cmd == Cmd.SEND_COORDS:
            out["speed"] = data[12]
            out["mode"] = data[13] if len(data) > 13 else None
        else:
            out["flag"] = data[12]
        return out
    return data[0] if data else None


class Decoder:
    """Incremental frame decoder: feed any chunks, get complete frames.

    Parameters
    ----------
    role : {"reply", "request"}
        What is being decoded: the arm's replies (a driver) or a client's requests (the
        emulator). It selects the allowed data lengths per command and how ``value`` is decoded.
    strict : bool
        Accept only the commands of :class:`Cmd` with a data length they allow (best resync).
        With ``False`` unknown commands are yielded too (``value`` = raw data), so an emulator can
        log what it does not understand.

    Notes
    -----
    Resynchronization: a candidate frame starts at ``FE FE``; it is refused, and the scan moves
    on by ONE byte, when LEN is outside 2..30, the command or its data length is not allowed, or
    the byte at the footer position is not ``FA``. Moving by one byte (not past the candidate)
    finds a real frame that starts inside a torn one.
    """

    def __init__(self, role: str = "reply", strict: bool = True):
        if role not in ("reply", "request"):
            raise ValueError(f"role must be 'reply' or 'request', got {role!r}")
        self.role = role
        self.strict = bool(strict)
        self._allowed = REPLY_DATA if role == "reply" else REQUEST_DATA
        self._decode = _decode_reply if role == "reply" else _decode_request
        self._buf = bytearray()
        #: Bytes skipped as garbage so far (for diagnostics).
        self.discarded = 0

    def reset(self) -> None:
        """Drop any partial frame."""
        self.discarded += len(self._buf)
        self._buf.clear()

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a frame."""
        return len(self._buf)

    def feed(self, chunk: bytes) -> list:
        """Add received bytes; return the frames completed by them, in order."""
        buf = self._buf
        buf += chunk
        out = []
        i = 0
        n = len(buf)
        while True:
            j = buf.find(b"\xfe\xfe", i)
            if j < 0:
                # keep a trailing FE: it may be the first half of a header
                keep = n - 1 if n and buf[-1] == HEADER else n
                self.discarded += keep - i if keep > i else 0
                i = max(i, keep)
                break
            self.discarded += j - i
            i = j
            if n - i < 4:
                break                                  # need LEN and CMD
            length, cmd = buf[i + 2], buf[i + 3]
            if not self._plausible(length, cmd):
                i += 1
                self.discarded += 1
                continue
            end = i + length + 3
            if n < end:
                break                                  # wait for the rest
            if buf[end - 1] != FOOTER:
                i += 1
                self.discarded += 1
                continue
            raw = bytes(buf[i:end])
            data = raw[4:-1]
            c = _CMDS.get(cmd)
            if c is None:
                out.append(Frame(cmd, data, data, raw))
            else:
                out.append(Frame(c, data, self._decode(c, data), raw))
            i = end
        del buf[:i]
        return out

    def _plausible(self, length, cmd):
        if not 2 <= length <= MAX_LEN:
            return False
        allowed = self._allowed.get(cmd)
        if allowed is None:
            return not self.strict
        return (length - 2) in allowed
