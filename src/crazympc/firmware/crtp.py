"""CRTP packet encoding and decoding: pure functions, strict validation, no sockets.

One UDP datagram carries one CRTP packet (cflib 0.1.34 ``cflib/crtp/udpdriver.py``): a header byte
``(port << 4) | 0x0C | channel`` followed by 0-30 payload bytes, no checksum. The two reserved
bits 0x0C are always set by cflib (``cflib/crtp/crtpstack.py``, ``CRTPPacket._update_header``), so
a header without them is rejected here as malformed. The single byte ``0xFF`` (port 15, channel 3,
no payload) is the null packet that ``UdpDriver.scan_interface`` sends as a presence probe.

Everything that can fail on external input raises :class:`CrtpError` (a ``ValueError``); the
``try_*`` variants return ``None`` instead.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

#: Largest CRTP payload, bytes (docs/crazyflie.md; firmware ``crtp.h`` CRTP_MAX_DATA_SIZE = 30).
MAX_PAYLOAD = 30
#: The reserved header bits that cflib always sets (``crtpstack.py``: ``header | 0x3 << 2``).
RESERVED_BITS = 0x0C
#: The null packet / scan probe (cflib ``udpdriver.py`` ``scan_interface``: ``s.send(b'\xFF')``).
NULL_PACKET = b"\xff"


class CrtpError(ValueError):
    """A datagram or payload is not a valid CRTP packet of the expected form."""


class NonFiniteSetpoint(CrtpError):
    """A setpoint packet of the right form carries NaN or infinity in a float field.

    The firmware's decoders copy the floats as they come (``crtp_commander_rpyt.c``,
    ``crtp_commander_generic.c``); rejecting such a setpoint is the project's choice, as crazympc's
    own flight supervisor refuses non-finite plans: a NaN reaching the PIDs would poison them.
    """


class Port(IntEnum):
    """CRTP ports (cflib ``crtpstack.py`` ``CRTPPort``; firmware ``crtp.h``)."""

    CONSOLE = 0x00
    PARAM = 0x02
    COMMANDER = 0x03
    MEM = 0x04
    LOGGING = 0x05
    LOCALIZATION = 0x06
    COMMANDER_GENERIC = 0x07
    SETPOINT_HL = 0x08
    SUPERVISOR = 0x09
    PLATFORM = 0x0D
    LINKCTRL = 0x0F


@dataclass(frozen=True)
class CrtpPacket:
    """One CRTP packet.

    Attributes:
        port: CRTP port, 0..15.
        channel: Channel, 0..3.
        payload: 0..30 payload bytes.
    """

    port: int
    channel: int
    payload: bytes = b""

    @property
    def header(self) -> int:
        """The header byte ``(port << 4) | 0x0C | channel``."""
        return make_header(self.port, self.channel)

    @property
    def is_null(self) -> bool:
        """True for the null packet (port 15, channel 3, no payload) used as a scan probe."""
        return self.port == Port.LINKCTRL and self.channel == 3 and not self.payload

    def encode(self) -> bytes:
        """The datagram bytes of this packet.

        Raises:
            CrtpError: port, channel or payload length out of range.
        """
        return encode(self.port, self.channel, self.payload)


def make_header(port: int, channel: int) -> int:
    """Header byte of a packet on ``port``/``channel``.

    Raises:
        CrtpError: ``port`` not in 0..15 or ``channel`` not in 0..3.
    """
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 15:
        raise CrtpError(f"CRTP port must be an integer 0..15, got {port!r}")
    if isinstance(channel, bool) or not isinstance(channel, int) or not 0 <= channel <= 3:
        raise CrtpError(f"CRTP channel must be an integer 0..3, got {channel!r}")
    return (port << 4) | RESERVED_BITS | channel


def encode(port: int, channel: int, payload: bytes | bytearray = b"") -> bytes:
    """Encode one packet as a datagram.

    Raises:
        CrtpError: port, channel or payload length (at most 30 bytes) out of range.
    """
    header = make_header(port, channel)
    data = bytes(payload)
    if len(data) > MAX_PAYLOAD:
        raise CrtpError(f"CRTP payload is at most {MAX_PAYLOAD} bytes, got {len(data)}")
    return bytes((header,)) + data


def decode(datagram: bytes | bytearray | memoryview) -> CrtpPacket:
    """Decode one datagram.

    Raises:
        CrtpError: empty datagram, more than 31 bytes, or a header without the reserved bits 0x0C.
    """
    data = bytes(datagram)
    if not data:
        raise CrtpError("empty datagram: a CRTP packet has at least its header byte")
    if len(data) > MAX_PAYLOAD + 1:
        raise CrtpError(f"datagram of {len(data)} bytes exceeds the CRTP maximum of {MAX_PAYLOAD + 1}")
    header = data[0]
    if header & RESERVED_BITS != RESERVED_BITS:
        raise CrtpError(f"header 0x{header:02X} lacks the reserved bits 0x0C that cflib always sets")
    return CrtpPacket(port=header >> 4, channel=header & 0x03, payload=data[1:])


def try_decode(datagram: bytes | bytearray | memoryview) -> CrtpPacket | None:
    """:func:`decode`, returning ``None`` for a malformed datagram instead of raising."""
    try:
        return decode(datagram)
    except CrtpError:
        return None


# ---- commander payloads ---------------------------------------------------------------------------

#: ``send_setpoint`` wire format (cflib ``commander.py``: ``struct.pack('<fffH', roll, -pitch, yawrate, thrust)``).
RPYT_FORMAT = struct.Struct("<fffH")


@dataclass(frozen=True)
class RpytPacket:
    """A decoded port-3 channel-0 setpoint packet, exactly as on the wire (what
    :meth:`crazympc.setpoint.RpytSetpoint.cflib_args` became after cflib packed it).

    Attributes:
        roll: deg (positive drops the right side).
        pitch: deg in the legacy sign: cflib already negated the caller's pitch.
        yawrate: deg/s as the caller passed it (the firmware inverts it).
        thrust: Base motor command 0..65535.
    """

    roll: float
    pitch: float
    yawrate: float
    thrust: int


def encode_rpyt(roll: float, pitch_wire: float, yawrate: float, thrust: int) -> bytes:
    """Payload of an rpyt setpoint with the pitch already in wire (legacy) sign.

    Raises:
        CrtpError: thrust outside 0..65535.
    """
    if isinstance(thrust, bool) or not isinstance(thrust, int) or not 0 <= thrust <= 0xFFFF:
        raise CrtpError(f"thrust must be an integer 0..65535, got {thrust!r}")
    return RPYT_FORMAT.pack(roll, pitch_wire, yawrate, thrust)


def decode_rpyt(payload: bytes) -> RpytPacket:
    """Decode an rpyt setpoint payload.

    Raises:
        CrtpError: payload not exactly 14 bytes.
        NonFiniteSetpoint: a non-finite angle or rate.
    """
    if len(payload) != RPYT_FORMAT.size:
        raise CrtpError(f"rpyt setpoint payload must be {RPYT_FORMAT.size} bytes, got {len(payload)}")
    roll, pitch, yawrate, thrust = RPYT_FORMAT.unpack(payload)
    if not (math.isfinite(roll) and math.isfinite(pitch) and math.isfinite(yawrate)):
        raise NonFiniteSetpoint(f"rpyt setpoint with non-finite values roll={roll}, pitch={pitch}, yawrate={yawrate}")
    return RpytPacket(roll, pitch, yawrate, thrust)


#: Generic-commander setpoint types (cflib ``commander.py`` / firmware ``crtp_commander_generic.c``).
GENERIC_TYPE_STOP = 0
#: Float fields of the other generic-commander setpoint types, after the type byte (cflib 0.1.34
#: ``commander.py``: ``<Bffff`` for velocity-world 1 and 8, z-distance 2 and 9, hover 5 and 10,
#: position 7; ``<BfffHB`` for manual 11). Full-state (6) packs integers only.
GENERIC_FLOAT_LAYOUTS: dict[int, struct.Struct] = {
    **{t: struct.Struct("<ffff") for t in (1, 2, 5, 7, 8, 9, 10)},
    11: struct.Struct("<fffHB"),
}
#: Meta-command channel and its notify-setpoint-stop command (``commander.py`` ``META_COMMAND_CHANNEL``).
META_COMMAND_CHANNEL = 1
META_NOTIFY_SETPOINT_STOP = 0
NOTIFY_STOP_FORMAT = struct.Struct("<BI")


def check_generic_setpoint_finite(payload: bytes) -> None:
    """Refuse a generic-commander setpoint (port 7, channel 0) whose float fields are not all finite.

    Only a payload of the exact size of its type's layout (:data:`GENERIC_FLOAT_LAYOUTS`) is
    checked; any other passes through to the commander, which serves or refuses it by its type.

    Raises:
        NonFiniteSetpoint: NaN or infinity in a float field.
    """
    layout = GENERIC_FLOAT_LAYOUTS.get(payload[0]) if payload else None
    if layout is None or len(payload) != 1 + layout.size:
        return
    values = layout.unpack_from(payload, 1)
    floats = [v for v in values if isinstance(v, float)]
    if not all(math.isfinite(v) for v in floats):
        raise NonFiniteSetpoint(f"generic setpoint type {payload[0]} with non-finite values {floats}")


def decode_notify_stop(payload: bytes) -> int:
    """``remain_valid_milliseconds`` of a notify-setpoint-stop meta command (port 7, channel 1).

    Raises:
        CrtpError: not a 5-byte ``<BI`` payload with command 0.
    """
    if len(payload) != NOTIFY_STOP_FORMAT.size:
        raise CrtpError(f"notify-setpoint-stop payload must be {NOTIFY_STOP_FORMAT.size} bytes, got {len(payload)}")
    cmd, remain_ms = NOTIFY_STOP_FORMAT.unpack(payload)
    if cmd != META_NOTIFY_SETPOINT_STOP:
        raise CrtpError(f"unknown meta command {cmd}")
    return remain_ms


# ---- log and param value types --------------------------------------------------------------------


@dataclass(frozen=True)
class ValueType:
    """A log or param value type: TOC code, ``struct`` format, size and C name."""

    code: int
    fmt: str
    size: int
    name: str

    @property
    def is_float(self) -> bool:
        """True for float and half-float types."""
        return self.fmt in ("<f", "<e", "<d")


#: Log TOC types (cflib ``log.py`` ``LogTocElement.types``; firmware ``log.h``).
LOG_TYPES: dict[int, ValueType] = {
    1: ValueType(1, "<B", 1, "uint8_t"),
    2: ValueType(2, "<H", 2, "uint16_t"),
    3: ValueType(3, "<I", 4, "uint32_t"),
    4: ValueType(4, "<b", 1, "int8_t"),
    5: ValueType(5, "<h", 2, "int16_t"),
    6: ValueType(6, "<i", 4, "int32_t"),
    7: ValueType(7, "<f", 4, "float"),
    8: ValueType(8, "<e", 2, "FP16"),
}
LOG_UINT8, LOG_UINT16, LOG_UINT32, LOG_INT8, LOG_INT16, LOG_INT32, LOG_FLOAT, LOG_FP16 = range(1, 9)

#: Param TOC types, low nibble (cflib ``param.py`` ``ParamTocElement.types``; firmware ``param.h``).
PARAM_TYPES: dict[int, ValueType] = {
    0x08: ValueType(0x08, "<B", 1, "uint8_t"),
    0x09: ValueType(0x09, "<H", 2, "uint16_t"),
    0x0A: ValueType(0x0A, "<I", 4, "uint32_t"),
    0x00: ValueType(0x00, "<b", 1, "int8_t"),
    0x01: ValueType(0x01, "<h", 2, "int16_t"),
    0x02: ValueType(0x02, "<i", 4, "int32_t"),
    0x06: ValueType(0x06, "<f", 4, "float"),
}
PARAM_UINT8, PARAM_UINT16, PARAM_UINT32 = 0x08, 0x09, 0x0A
PARAM_INT8, PARAM_INT16, PARAM_INT32, PARAM_FLOAT = 0x00, 0x01, 0x02, 0x06
#: Read-only flag in a param TOC type byte (cflib ``param.py``: ``metadata & 0x40``).
PARAM_READ_ONLY = 0x40

_FP16_MAX = 65504.0


def pack_value(vtype: ValueType, value: float) -> bytes:
    """Pack ``value`` as the firmware packs a log variable fetched as ``vtype``.

    Integers take the conversion of the firmware's ``logRunBlock`` (``log.c``): truncate toward
    zero, then keep the low bytes (two's-complement wrap-around, so a uint32 bit pattern survives).
    Non-finite values become 0 for integer types; half floats saturate at +/-65504.
    """
    if vtype.is_float:
        v = float(value)
        if vtype.fmt == "<e" and math.isfinite(v):
            v = max(-_FP16_MAX, min(_FP16_MAX, v))
        return struct.pack(vtype.fmt, v)
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        iv = int(value)
    else:
        v = float(value)
        iv = int(v) if math.isfinite(v) else 0
    iv &= (1 << (8 * vtype.size)) - 1
    return iv.to_bytes(vtype.size, "little")


def unpack_value(vtype: ValueType, data: bytes) -> float | int:
    """Unpack one value of ``vtype``.

    Raises:
        CrtpError: ``data`` is not exactly ``vtype.size`` bytes.
    """
    if len(data) != vtype.size:
        raise CrtpError(f"a {vtype.name} value is {vtype.size} bytes, got {len(data)}")
    return struct.unpack(vtype.fmt, data)[0]


def pack_u24(value: int) -> bytes:
    """Low 24 bits of ``value``, little-endian (the log-data timestamp, ``log.c`` ``logRunBlock``)."""
    v = int(value) & 0xFFFFFF
    return bytes((v & 0xFF, (v >> 8) & 0xFF, (v >> 16) & 0xFF))
