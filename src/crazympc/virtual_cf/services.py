"""The CRTP services the virtual Crazyflie answers: link, platform, memory, commander, log and param.

:class:`CrtpServices` holds what the services keep between packets (log blocks, the TOCs and their
CRCs) and turns one decoded request into the firmware's replies; it knows no socket and no thread
(:class:`crazympc.virtual_cf.server.VirtualCrazyflie` owns those and the lock). Replies follow the
firmware's ``crtpservice.c``, ``platformservice.c``, ``crtp_mem.c``, ``log.c`` and ``param_logic.c``
as cflib 0.1.34 expects them (docs/crazyflie.md, "cflib over UDP").
"""

from __future__ import annotations

import errno
import struct
from collections.abc import Callable
from dataclasses import dataclass, field

from crazympc.firmware import crtp
from crazympc.firmware.crtp import CrtpError, NonFiniteSetpoint, Port
from crazympc.firmware.params import FIRMWARE_PARAMS, ParamRejected, ParamSpec
from crazympc.virtual_cf.log_toc import LOG_VARIABLES, LogFrame, LogVariable, stored_value, toc_crc
from crazympc.virtual_cf.vehicle import SimulatedCrazyflie

#: CRTP protocol version reported; >= 4 selects the V2 TOC formats in cflib (docs/crazyflie.md: 10).
PROTOCOL_VERSION = 10
#: Link-service source reply (docs/crazyflie.md; firmware ``crtpservice.c``: 30 bytes, zero padded).
LINK_SOURCE_REPLY = b"Bitcraze Crazyflie".ljust(crtp.MAX_PAYLOAD, b"\0")
#: Reported firmware version and device name (platform port, version channel commands 1 and 2).
FIRMWARE_VERSION = b"2026.08+virtual"
DEVICE_TYPE_NAME = b"Crazyflie 2.1 (virtual)"
#: Log limits (docs/crazyflie.md; firmware ``log.c`` LOG_MAX_BLOCKS, LOG_MAX_OPS, LOG_MAX_LEN).
LOG_MAX_BLOCKS = 16
LOG_MAX_OPS = 128
LOG_MAX_LEN = 26

# CRTP sub-protocol numbers (cflib log.py / param.py / mem/__init__.py / platformservice.py;
# firmware log.c / param_logic.c / crtp_mem.c / platformservice.c / crtpservice.c).
_TOC_CH, _LOG_CONTROL_CH, _LOG_DATA_CH = 0, 1, 2
_CMD_TOC_ITEM_V2, _CMD_TOC_INFO_V2 = 2, 3
_LOG_DELETE, _LOG_START, _LOG_STOP, _LOG_RESET = 2, 3, 4, 5
_LOG_CREATE_V2, _LOG_APPEND_V2, _LOG_START_V2 = 6, 7, 8
_PARAM_READ_CH, _PARAM_WRITE_CH, _PARAM_MISC_CH = 1, 2, 3
_MISC_SETBYNAME, _MISC_GET_EXTENDED_TYPE, _MISC_PERSISTENT_STORE = 0, 2, 3
_MISC_PERSISTENT_GET_STATE, _MISC_PERSISTENT_CLEAR, _MISC_GET_DEFAULT = 4, 5, 6
_MISC_GET_EXTENDED_TYPE_V2, _MISC_GET_DEFAULT_V2 = 7, 8
_MEM_INFO_CH, _MEM_CMD_INFO_NBR = 0, 1
_PLATFORM_COMMAND_CH, _PLATFORM_VERSION_CH = 0, 1
_VERSION_PROTOCOL, _VERSION_FIRMWARE, _VERSION_DEVICE_TYPE = 0, 1, 2
_LINK_ECHO_CH, _LINK_SOURCE_CH, _LINK_SINK_CH, _LINK_NULL_CH = 0, 1, 2, 3


@dataclass
class ServerStats:
    """Counters of the server (read them from any thread).

    Attributes:
        datagrams: Datagrams received.
        replies: Reply datagrams sent.
        malformed: Datagrams that are not valid CRTP, or a known request with a bad payload.
        unexpected: Valid CRTP the virtual Crazyflie does not serve (port, channel or command).
        errors: Internal errors while handling a datagram (logged, never fatal).
        probes: Scan probes (the null packet 0xFF) answered, from any peer.
        setpoints: Commander setpoints applied.
        nonfinite_setpoints: Setpoints refused for NaN or infinity in a float field (no effect).
        rejected_params: Parameter writes refused: read-only, non-finite or outside the allowed
            values (no effect; :mod:`crazympc.firmware.params`).
        foreign: Datagrams from a peer other than the one served, ignored: no reply, no effect
            (:mod:`crazympc.virtual_cf.peer`; scan probes are answered and counted in ``probes``).
        takeovers: Peers that took the link (1 once the first client connected).
        log_packets: Log-data packets sent.
        send_errors: Sends that failed.
        overruns: Times the simulation fell more than 0.1 s behind the wall clock and dropped time.
    """

    datagrams: int = 0
    replies: int = 0
    malformed: int = 0
    unexpected: int = 0
    errors: int = 0
    probes: int = 0
    setpoints: int = 0
    nonfinite_setpoints: int = 0
    rejected_params: int = 0
    foreign: int = 0
    takeovers: int = 0
    log_packets: int = 0
    send_errors: int = 0
    overruns: int = 0

    @property
    def rejected(self) -> int:
        """Datagrams of the peer served that were refused: malformed + unexpected + nonfinite_setpoints
        + rejected_params (``foreign`` is apart: another peer's datagrams are not refused, just not heard)."""
        return self.malformed + self.unexpected + self.nonfinite_setpoints + self.rejected_params


@dataclass
class LogBlock:
    block_id: int
    items: list[tuple[LogVariable, crtp.ValueType]] = field(default_factory=list)
    period: float = 0.0
    next_time: float = 0.0
    running: bool = False

    @property
    def length(self) -> int:
        return sum(vtype.size for _, vtype in self.items)


class UnexpectedPacket(Exception):
    """A well-formed packet the server does not serve; may still carry the firmware's reply."""

    def __init__(self, why: str, replies: list[bytes] | None = None):
        super().__init__(why)
        self.replies = replies or []


class CrtpServices:
    """The firmware's CRTP services over a :class:`SimulatedCrazyflie` (not thread-safe: lock outside).

    Args:
        sim: The simulated Crazyflie the commander, log and param services read and write.
        stats: The server's counters (setpoints are counted here).

    Attributes:
        handlers: Port -> request handler; a handler returns the reply datagrams and raises
            :class:`~crazympc.firmware.crtp.CrtpError` for a malformed request or
            :class:`UnexpectedPacket` for one that is not served.
        log_crc, param_crc: CRCs of the log and param TOCs.
    """

    def __init__(self, sim: SimulatedCrazyflie, stats: ServerStats):
        self.sim = sim
        self.stats = stats
        self._blocks: dict[int, LogBlock] = {}
        self._log_by_id = LOG_VARIABLES
        self._params: tuple[ParamSpec, ...] = FIRMWARE_PARAMS
        self.log_crc = toc_crc(b"log", [(v.type_code, v.group, v.name) for v in self._log_by_id])
        self.param_crc = toc_crc(b"param", [(self._param_type_byte(p), p.group, p.name) for p in self._params])
        self.handlers: dict[int, Callable[[crtp.CrtpPacket], list[bytes]]] = {
            Port.LINKCTRL: self._on_link,
            Port.PLATFORM: self._on_platform,
            Port.LOGGING: self._on_log,
            Port.MEM: self._on_mem,
            Port.PARAM: self._on_param,
            Port.COMMANDER: self._on_commander,
            Port.COMMANDER_GENERIC: self._on_commander,
        }

    def reset_logs(self) -> None:
        """Forget every log block (a reboot)."""
        self._blocks.clear()

    @property
    def logging(self) -> bool:
        """Whether any log block exists."""
        return bool(self._blocks)

    def due_log_packets(self) -> list[bytes]:
        """The log-data packets due at the simulation's current time; their blocks' next times advance."""
        t = self.sim.time
        frame: LogFrame | None = None
        packets = []
        for block in list(self._blocks.values()):
            if not block.running or t + 1e-9 < block.next_time:
                continue
            if frame is None:
                frame = LogFrame(self.sim, self.sim.vehicle.estimate(t))
            packets.append(self._log_packet(block, frame))
            if block.period <= 0:
                block.running = False  # single shot
            else:
                block.next_time += block.period
                if block.next_time <= t:
                    block.next_time = t + block.period
        return packets

    def _log_packet(self, block: LogBlock, frame: LogFrame) -> bytes:
        ms = int(frame.sim.firmware.time * 1000.0 + 0.5)
        body = bytearray((block.block_id & 0xFF,))
        body += crtp.pack_u24(ms)
        for var, fetch in block.items:
            body += crtp.pack_value(fetch, stored_value(var.type_code, var.read(frame)))
        return crtp.encode(Port.LOGGING, _LOG_DATA_CH, bytes(body))

    # link service (port 15)
    def _on_link(self, pk: crtp.CrtpPacket) -> list[bytes]:
        if pk.channel == _LINK_ECHO_CH:
            return [crtp.encode(Port.LINKCTRL, _LINK_ECHO_CH, pk.payload)]
        if pk.channel == _LINK_SOURCE_CH:
            return [crtp.encode(Port.LINKCTRL, _LINK_SOURCE_CH, LINK_SOURCE_REPLY)]
        if pk.channel == _LINK_SINK_CH:
            return []
        raise UnexpectedPacket("link channel 3 with a payload")

    # platform (port 13)
    def _on_platform(self, pk: crtp.CrtpPacket) -> list[bytes]:
        if not pk.payload:
            raise CrtpError("platform packet without a command byte")
        cmd = pk.payload[0]
        if pk.channel == _PLATFORM_VERSION_CH:
            if cmd == _VERSION_PROTOCOL:
                reply = bytes((_VERSION_PROTOCOL, PROTOCOL_VERSION))
            elif cmd == _VERSION_FIRMWARE:
                reply = bytes((_VERSION_FIRMWARE,)) + FIRMWARE_VERSION
            elif cmd == _VERSION_DEVICE_TYPE:
                reply = bytes((_VERSION_DEVICE_TYPE,)) + DEVICE_TYPE_NAME
            else:
                raise UnexpectedPacket(f"platform version command {cmd}")
            return [crtp.encode(Port.PLATFORM, _PLATFORM_VERSION_CH, reply)]
        if pk.channel == _PLATFORM_COMMAND_CH:
            # platformservice.c echoes the command after processing it; none has an effect here.
            return [crtp.encode(Port.PLATFORM, _PLATFORM_COMMAND_CH, pk.payload)]
        raise UnexpectedPacket(f"platform channel {pk.channel}")

    # memory (port 4): no memories
    def _on_mem(self, pk: crtp.CrtpPacket) -> list[bytes]:
        if pk.channel == _MEM_INFO_CH and pk.payload == bytes((_MEM_CMD_INFO_NBR,)):
            return [crtp.encode(Port.MEM, _MEM_INFO_CH, bytes((_MEM_CMD_INFO_NBR, 0)))]
        raise UnexpectedPacket("memory request (no memories)")

    # commander (ports 3 and 7)
    def _on_commander(self, pk: crtp.CrtpPacket) -> list[bytes]:
        try:
            applied = self.sim.firmware.handle_packet(pk.port, pk.channel, pk.payload)
        except NonFiniteSetpoint:
            self.stats.nonfinite_setpoints += 1  # no reply: the commander never answers
            return []
        if applied:
            self.stats.setpoints += 1
            return []
        raise UnexpectedPacket(f"commander port {pk.port} channel {pk.channel} type not emulated")

    # logging (port 5)
    def _on_log(self, pk: crtp.CrtpPacket) -> list[bytes]:
        payload = pk.payload
        if not payload:
            raise CrtpError("log packet without a command byte")
        if pk.channel == _TOC_CH:
            return [crtp.encode(Port.LOGGING, _TOC_CH, self._toc_reply(payload, is_log=True))]
        if pk.channel == _LOG_CONTROL_CH:
            return self._log_control(payload)
        raise UnexpectedPacket(f"log channel {pk.channel} from a client")

    def _toc_reply(self, payload: bytes, is_log: bool) -> bytes:
        cmd = payload[0]
        count = len(self._log_by_id) if is_log else len(self._params)
        if cmd == _CMD_TOC_INFO_V2:
            if len(payload) != 1:
                raise CrtpError("TOC info request must be 1 byte")
            if is_log:
                return struct.pack("<BHIBB", _CMD_TOC_INFO_V2, count, self.log_crc, LOG_MAX_BLOCKS, LOG_MAX_OPS)
            return struct.pack("<BHI", _CMD_TOC_INFO_V2, count, self.param_crc)
        if cmd == _CMD_TOC_ITEM_V2:
            if len(payload) != 3:
                raise CrtpError("TOC item request must be 3 bytes")
            ident = struct.unpack_from("<H", payload, 1)[0]
            if ident >= count:
                return bytes((_CMD_TOC_ITEM_V2,))  # log.c / param_logic.c: "index out of range"
            if is_log:
                var = self._log_by_id[ident]
                type_byte, group, name = var.type_code, var.group, var.name
            else:
                spec = self._params[ident]
                type_byte, group, name = self._param_type_byte(spec), spec.group, spec.name
            return (
                struct.pack("<BHB", _CMD_TOC_ITEM_V2, ident, type_byte) + group.encode() + b"\0" + name.encode() + b"\0"
            )
        raise UnexpectedPacket(f"TOC command {cmd} (only the V2 commands 2 and 3 exist in current firmware)")

    def _log_control(self, payload: bytes) -> list[bytes]:
        cmd = payload[0]
        if cmd == _LOG_RESET:
            self._blocks.clear()
            block_byte = payload[1] if len(payload) > 1 else 0
            return [self._control_reply(cmd, block_byte, 0)]
        if len(payload) < 2:
            raise CrtpError(f"log control command {cmd} without a block id")
        block_id = payload[1]
        if cmd in (_LOG_CREATE_V2, _LOG_APPEND_V2):
            # Items are 3 bytes (type, u16 id). A trailing partial item is ignored, as log.c does
            # ((size - 2) / sizeof(ops_setting_v2)): cflib 0.1.34 leaves a lone type byte at the end
            # of a full create packet and sends that variable again in the append packet.
            items = [struct.unpack_from("<BH", payload, 2 + 3 * i) for i in range((len(payload) - 2) // 3)]
            if cmd == _LOG_CREATE_V2:
                ret = self._create_block(block_id, items)
            else:
                ret = self._append_block(block_id, items)
        elif cmd == _LOG_START:
            if len(payload) != 3:
                raise CrtpError("log start must be [3, block, period in 10 ms]")
            ret = self._start_block(block_id, payload[2] * 10)
        elif cmd == _LOG_START_V2:
            if len(payload) != 4:
                raise CrtpError("log start V2 must be [8, block, u16 period in ms]")
            ret = self._start_block(block_id, struct.unpack_from("<H", payload, 2)[0])
        elif cmd == _LOG_STOP:
            if len(payload) != 2:
                raise CrtpError("log stop must be [4, block]")
            ret = self._stop_block(block_id)
        elif cmd == _LOG_DELETE:
            if len(payload) != 2:
                raise CrtpError("log delete must be [2, block]")
            ret = errno.ENOENT if self._blocks.pop(block_id, None) is None else 0
        else:
            raise UnexpectedPacket(f"log control command {cmd}", [self._control_reply(cmd, block_id, errno.ENOEXEC)])
        return [self._control_reply(cmd, block_id, ret)]

    @staticmethod
    def _control_reply(cmd: int, block_id: int, ret: int) -> bytes:
        return crtp.encode(Port.LOGGING, _LOG_CONTROL_CH, bytes((cmd, block_id, ret)))

    def _create_block(self, block_id: int, items: list[tuple[int, int]]) -> int:
        if block_id in self._blocks:
            return errno.EEXIST
        if len(self._blocks) >= LOG_MAX_BLOCKS:
            return errno.ENOMEM
        self._blocks[block_id] = LogBlock(block_id)
        return self._append_block(block_id, items)

    def _append_block(self, block_id: int, items: list[tuple[int, int]]) -> int:
        block = self._blocks.get(block_id)
        if block is None:
            return errno.ENOENT
        for type_byte, ident in items:
            fetch = crtp.LOG_TYPES.get(type_byte & 0x0F)
            if fetch is None or ident >= len(self._log_by_id):  # also 0xFFFF: raw memory, not emulated
                return errno.ENOENT
            if block.length + fetch.size > LOG_MAX_LEN:
                return errno.E2BIG
            if sum(len(b.items) for b in self._blocks.values()) >= LOG_MAX_OPS:
                return errno.ENOMEM
            block.items.append((self._log_by_id[ident], fetch))
        return 0

    def _start_block(self, block_id: int, period_ms: int) -> int:
        block = self._blocks.get(block_id)
        if block is None:
            return errno.ENOENT
        block.period = period_ms / 1000.0
        block.next_time = self.sim.time + block.period
        block.running = True
        return 0

    def _stop_block(self, block_id: int) -> int:
        block = self._blocks.get(block_id)
        if block is None:
            return errno.ENOENT
        block.running = False
        return 0

    # parameters (port 2)
    @staticmethod
    def _param_type_byte(spec: ParamSpec) -> int:
        return spec.type_code | (crtp.PARAM_READ_ONLY if spec.read_only else 0)

    def _param_bytes(self, spec: ParamSpec) -> bytes:
        return crtp.pack_value(crtp.PARAM_TYPES[spec.type_code], self.sim.firmware.params[spec.full_name])

    def _param_spec(self, ident: int) -> ParamSpec | None:
        return self._params[ident] if 0 <= ident < len(self._params) else None

    def _on_param(self, pk: crtp.CrtpPacket) -> list[bytes]:
        payload = pk.payload
        if pk.channel == _TOC_CH:
            if not payload:
                raise CrtpError("param TOC packet without a command byte")
            return [crtp.encode(Port.PARAM, _TOC_CH, self._toc_reply(payload, is_log=False))]
        if pk.channel == _PARAM_READ_CH:
            if len(payload) != 2:
                raise CrtpError("param read must be a u16 id")
            ident = struct.unpack("<H", payload)[0]
            spec = self._param_spec(ident)
            if spec is None:
                return [crtp.encode(Port.PARAM, _PARAM_READ_CH, payload + bytes((errno.ENOENT,)))]
            return [crtp.encode(Port.PARAM, _PARAM_READ_CH, payload + b"\0" + self._param_bytes(spec))]
        if pk.channel == _PARAM_WRITE_CH:
            return self._param_write(payload)
        return self._param_misc(payload)

    def _param_write(self, payload: bytes) -> list[bytes]:
        if len(payload) < 3:
            raise CrtpError("param write must be a u16 id and a value")
        id_bytes = payload[:2]
        spec = self._param_spec(struct.unpack("<H", id_bytes)[0])
        if spec is None:
            return [crtp.encode(Port.PARAM, _PARAM_WRITE_CH, id_bytes + bytes((errno.ENOENT,)))]
        vtype = crtp.PARAM_TYPES[spec.type_code]
        value = crtp.unpack_value(vtype, payload[2:])
        try:
            self.sim.firmware.set_param(spec.full_name, value)
        except ParamRejected:
            self.stats.rejected_params += 1
            if spec.read_only:
                return []  # param_logic.c: a write to a read-only parameter gets no reply
        # the echo carries the value stored: the one written, or the one kept after a refusal
        return [crtp.encode(Port.PARAM, _PARAM_WRITE_CH, id_bytes + self._param_bytes(spec))]

    def _param_misc(self, payload: bytes) -> list[bytes]:
        if not payload:
            raise CrtpError("param misc packet without a command byte")
        cmd = payload[0]
        if cmd == _MISC_SETBYNAME:
            return self._set_by_name(payload)
        if len(payload) != 3:
            raise CrtpError(f"param misc command {cmd} must be [cmd, u16 id]")
        head = payload[:3]
        spec = self._param_spec(struct.unpack_from("<H", payload, 1)[0])
        if cmd == _MISC_GET_DEFAULT:
            body = (
                bytes((errno.ENOENT,))
                if spec is None
                else crtp.pack_value(crtp.PARAM_TYPES[spec.type_code], spec.default)
            )
        elif cmd == _MISC_GET_DEFAULT_V2:
            body = (
                bytes((errno.ENOENT,))
                if spec is None
                else b"\0" + crtp.pack_value(crtp.PARAM_TYPES[spec.type_code], spec.default)
            )
        elif cmd == _MISC_GET_EXTENDED_TYPE:
            body = bytes((errno.ENOENT if spec is None else 0,))  # no parameter is persistent
        elif cmd == _MISC_GET_EXTENDED_TYPE_V2:
            body = bytes((errno.ENOENT,)) if spec is None else b"\0\0"
        elif cmd in (_MISC_PERSISTENT_STORE, _MISC_PERSISTENT_CLEAR, _MISC_PERSISTENT_GET_STATE):
            body = bytes((errno.ENOENT,))  # no persistent storage
        else:
            raise UnexpectedPacket(f"param misc command {cmd}")
        return [crtp.encode(Port.PARAM, _PARAM_MISC_CH, head + body)]

    def _set_by_name(self, payload: bytes) -> list[bytes]:
        rest = payload[1:]
        g_end = rest.find(b"\0")
        n_end = rest.find(b"\0", g_end + 1) if g_end >= 0 else -1
        if g_end < 0 or n_end < 0 or n_end + 1 >= len(rest):
            raise CrtpError("set-by-name must be [0, group\\0, name\\0, type, value]")
        group, name = rest[:g_end].decode("latin-1"), rest[g_end + 1 : n_end].decode("latin-1")
        type_byte, value_bytes = rest[n_end + 1], rest[n_end + 2 :]
        spec = next((p for p in self._params if p.group == group and p.name == name), None)
        if spec is None:
            err = errno.ENOENT
        elif (type_byte & 0x0F) != spec.type_code or len(value_bytes) != crtp.PARAM_TYPES[spec.type_code].size:
            err = errno.EINVAL  # paramWriteByNameProcess checks the type before read-only
        elif spec.read_only:
            self.stats.rejected_params += 1
            err = errno.EACCES
        else:
            value = crtp.unpack_value(crtp.PARAM_TYPES[spec.type_code], value_bytes)
            try:
                self.sim.firmware.set_param(spec.full_name, value)
                err = 0
            except ParamRejected:
                self.stats.rejected_params += 1
                err = errno.EINVAL  # the project's choice: the firmware has no range check to answer with
        reply = bytes((_MISC_SETBYNAME,)) + rest[: n_end + 1] + bytes((err,))
        return [crtp.encode(Port.PARAM, _PARAM_MISC_CH, reply)]
