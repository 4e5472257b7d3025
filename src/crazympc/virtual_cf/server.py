"""The virtual Crazyflie's UDP server: what the real, unmodified cflib 0.1.34 client talks to.

``cflib.crtp.init_drivers()`` always registers cflib's UDP driver; a ``SyncCrazyflie`` on
``udp://127.0.0.1:<port>`` then runs the whole connect sequence against this server: link
service ("Bitcraze Crazyflie"), platform protocol version (10, the 16-bit-id V2 TOC formats),
log reset, log TOC, memory count (0), param TOC, every param value; then log blocks, param writes,
setpoints and link pings. cflib never resends over UDP, so every request it waits for is answered
(crazyflie.md, "cflib over UDP").

One background thread owns the socket and the simulation: it answers datagrams as they arrive
(replying from the bound socket to the sender), steps :class:`SimulatedCrazyflie` in 2 ms control
periods against the wall clock (physics at ``plant_dt``, 1 ms by default), and sends started log
blocks at their periods to the last client that spoke. Malformed, truncated and unexpected
datagrams are counted in :attr:`VirtualCrazyflie.stats` and ignored; nothing a datagram contains
can stop the server.
"""

from __future__ import annotations

import errno
import logging
import math
import select
import socket
import struct
import threading
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from crazympc.errors import ConfigError, LinkError
from crazympc.firmware import crtp
from crazympc.firmware.crtp import CrtpError, Port
from crazympc.firmware.firmware import CONTROL_DT, FIRMWARE_PARAMS, ParamSpec, SupervisorState
from crazympc.virtual_cf.vehicle import SimulatedCrazyflie, StateEstimate, VehicleConfig

try:  # cflib >= 0.1.2x has it; the fallback below is the same algorithm (firmware quatcompress.h)
    from cflib.utils.encoding import compress_quaternion as _cflib_compress_quaternion
except ImportError:  # pragma: no cover - cflib is a pinned dependency
    _cflib_compress_quaternion = None

logger = logging.getLogger(__name__)

#: First port ``UdpDriver.scan_interface`` probes (cflib ``udpdriver.py`` _BASE_PORT).
DEFAULT_PORT = 19850
#: CRTP protocol version reported; >= 4 selects the V2 TOC formats in cflib (crazyflie.md: 10).
PROTOCOL_VERSION = 10
#: Link-service source reply (crazyflie.md; firmware ``crtpservice.c``: 30 bytes, zero padded).
LINK_SOURCE_REPLY = b"Bitcraze Crazyflie".ljust(crtp.MAX_PAYLOAD, b"\0")
#: Reported firmware version and device name (platform port, version channel commands 1 and 2).
FIRMWARE_VERSION = b"2026.08+virtual"
DEVICE_TYPE_NAME = b"Crazyflie 2.1 (virtual)"
#: Log limits (crazyflie.md; firmware ``log.c`` LOG_MAX_BLOCKS, LOG_MAX_OPS, LOG_MAX_LEN).
LOG_MAX_BLOCKS = 16
LOG_MAX_OPS = 128
LOG_MAX_LEN = 26
#: Catching up more than this after a stall drops the time instead, s.
MAX_CATCH_UP = 0.1
#: When idle, the loop wakes once this much simulated time is due (datagrams wake it at once), s.
#: Control steps then run in short bursts: the simulation trails the wall clock by at most this.
STEP_BATCH = 0.005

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


def compress_quaternion(q_xyzw: np.ndarray) -> int:
    """The firmware's 32-bit "smallest three" quaternion compression (``quatcompress.h``).

    The inverse of ``cflib.utils.encoding.decompress_quaternion``; uses cflib's own
    ``compress_quaternion`` when available.

    Args:
        q_xyzw: Quaternion in (x, y, z, w) order, any nonzero norm.
    """
    if _cflib_compress_quaternion is not None:
        return int(_cflib_compress_quaternion(q_xyzw))
    return _compress_quaternion(q_xyzw)


def _compress_quaternion(q_xyzw: np.ndarray) -> int:
    q = np.asarray(q_xyzw, dtype=float)
    q = q / np.linalg.norm(q)
    i_largest = int(np.argmax(np.abs(q)))
    negate = q[i_largest] < 0
    comp = i_largest
    for i in range(4):
        if i != i_largest:
            negbit = int((q[i] < 0) ^ negate)
            mag = int(511 * (abs(q[i]) * math.sqrt(2.0)) + 0.5)
            comp = (comp << 10) | (negbit << 9) | mag
    return comp


# ---- the log TOC ---------------------------------------------------------------------------------


@dataclass
class _Frame:
    """Everything a log variable may read at one sampling instant."""

    sim: SimulatedCrazyflie
    est: StateEstimate
    _quat: int | None = None

    @property
    def quat_compressed(self) -> int:
        if self._quat is None:
            qw, qx, qy, qz = self.est.quaternion
            self._quat = compress_quaternion(np.array([qx, qy, qz, qw]))
        return self._quat


@dataclass(frozen=True)
class LogVariable:
    """One log TOC entry: ``group.name``, its storage type and how to read it."""

    group: str
    name: str
    type_code: int
    read: Callable[[_Frame], float]
    doc: str = ""

    @property
    def full_name(self) -> str:
        """``group.name``."""
        return f"{self.group}.{self.name}"


def _lv(group: str, name: str, type_code: int, read: Callable[[_Frame], float], doc: str = "") -> LogVariable:
    return LogVariable(group, name, type_code, read, doc)


def _motor(i: int) -> Callable[[_Frame], float]:
    return lambda f: float(f.sim.firmware.motor_commands[i])


def _build_log_variables() -> tuple[LogVariable, ...]:
    F, I16, U32 = crtp.LOG_FLOAT, crtp.LOG_INT16, crtp.LOG_UINT32
    U16, U8, I8 = crtp.LOG_UINT16, crtp.LOG_UINT8, crtp.LOG_INT8
    mrad = 1000.0 * math.pi / 180.0  # deg/s -> mrad/s
    out = [
        _lv("stateEstimate", "x", F, lambda f: f.est.position[0], "m, world"),
        _lv("stateEstimate", "y", F, lambda f: f.est.position[1], "m, world"),
        _lv("stateEstimate", "z", F, lambda f: f.est.position[2], "m, world"),
        _lv("stateEstimate", "vx", F, lambda f: f.est.velocity[0], "m/s, WORLD frame"),
        _lv("stateEstimate", "vy", F, lambda f: f.est.velocity[1], "m/s, WORLD frame"),
        _lv("stateEstimate", "vz", F, lambda f: f.est.velocity[2], "m/s, WORLD frame"),
        _lv("stateEstimate", "qw", F, lambda f: f.est.quaternion[0], "body->world"),
        _lv("stateEstimate", "qx", F, lambda f: f.est.quaternion[1]),
        _lv("stateEstimate", "qy", F, lambda f: f.est.quaternion[2]),
        _lv("stateEstimate", "qz", F, lambda f: f.est.quaternion[3]),
        _lv("stateEstimate", "roll", F, lambda f: f.est.attitude_deg[0], "deg"),
        _lv("stateEstimate", "pitch", F, lambda f: -f.est.attitude_deg[1], "deg, legacy sign (positive = nose up)"),
        _lv("stateEstimate", "yaw", F, lambda f: f.est.attitude_deg[2], "deg"),
        _lv("stateEstimateZ", "x", I16, lambda f: 1000.0 * f.est.position[0], "mm"),
        _lv("stateEstimateZ", "y", I16, lambda f: 1000.0 * f.est.position[1], "mm"),
        _lv("stateEstimateZ", "z", I16, lambda f: 1000.0 * f.est.position[2], "mm"),
        _lv("stateEstimateZ", "vx", I16, lambda f: 1000.0 * f.est.velocity[0], "mm/s, world"),
        _lv("stateEstimateZ", "vy", I16, lambda f: 1000.0 * f.est.velocity[1], "mm/s, world"),
        _lv("stateEstimateZ", "vz", I16, lambda f: 1000.0 * f.est.velocity[2], "mm/s, world"),
        _lv("stateEstimateZ", "quat", U32, lambda f: f.quat_compressed, "quatcompress.h"),
        _lv("stateEstimateZ", "rateRoll", I16, lambda f: mrad * f.est.gyro_deg[0], "mrad/s"),
        _lv("stateEstimateZ", "ratePitch", I16, lambda f: -mrad * f.est.gyro_deg[1], "mrad/s, = -gyro.y"),
        _lv("stateEstimateZ", "rateYaw", I16, lambda f: mrad * f.est.gyro_deg[2], "mrad/s"),
        _lv("gyro", "x", F, lambda f: f.est.gyro_deg[0], "deg/s, body"),
        _lv("gyro", "y", F, lambda f: f.est.gyro_deg[1], "deg/s, body"),
        _lv("gyro", "z", F, lambda f: f.est.gyro_deg[2], "deg/s, body"),
        _lv("acc", "x", F, lambda f: f.est.acc_g[0], "g, body specific force"),
        _lv("acc", "y", F, lambda f: f.est.acc_g[1], "g"),
        _lv("acc", "z", F, lambda f: f.est.acc_g[2], "g"),
        _lv("stabilizer", "roll", F, lambda f: f.est.attitude_deg[0], "deg"),
        _lv("stabilizer", "pitch", F, lambda f: -f.est.attitude_deg[1], "deg, legacy sign"),
        _lv("stabilizer", "yaw", F, lambda f: f.est.attitude_deg[2], "deg"),
        _lv("stabilizer", "thrust", F, lambda f: f.sim.firmware.base_thrust, "base thrust command"),
        _lv("controller", "cmd_roll", F, lambda f: f.sim.firmware.control_output[0]),
        _lv("controller", "cmd_pitch", F, lambda f: f.sim.firmware.control_output[1]),
        _lv("controller", "cmd_yaw", F, lambda f: f.sim.firmware.control_output[2]),
        _lv("motor", "m1", U32, _motor(0), "motor command 0..65535"),
        _lv("motor", "m2", U32, _motor(1)),
        _lv("motor", "m3", U32, _motor(2)),
        _lv("motor", "m4", U32, _motor(3)),
        _lv("pm", "vbat", F, lambda f: f.sim.vehicle.battery, "V"),
        _lv("pm", "state", I8, _pm_state, "0 battery, 3 low power"),
        _lv("supervisor", "info", U16, lambda f: f.sim.firmware.supervisor_info, "supervisor.c bitfield"),
        _lv("vcf", "thrustLock", U8, lambda f: float(f.sim.firmware.thrust_locked), "emulator only"),
        _lv("vcf", "onGround", U8, lambda f: float(f.sim.vehicle.on_ground), "emulator only"),
    ]
    return tuple(out)


def _pm_state(f: _Frame) -> float:
    return 3.0 if f.sim.vehicle.battery < float(f.sim.firmware.params["pm.lowVoltage"]) else 0.0


#: The log TOC, in id order.
LOG_VARIABLES: tuple[LogVariable, ...] = _build_log_variables()


def _stored(type_code: int, value: float) -> float | int:
    """A value as stored in a variable of the TOC type (integers: truncated and saturated)."""
    vtype = crtp.LOG_TYPES[type_code]
    if vtype.is_float:
        return float(np.float32(value)) if math.isfinite(value) else float(value)
    v = float(value)
    if not math.isfinite(v):
        return 0
    bits = 8 * vtype.size
    signed = vtype.fmt in ("<b", "<h", "<i")
    lo, hi = (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if signed else (0, 2**bits - 1)
    return min(hi, max(lo, int(value) if isinstance(value, int) else int(v)))


def toc_crc(kind: bytes, entries: list[tuple[int, str, str]]) -> int:
    """CRC32 of a TOC's (type, group, name) entries; ``kind`` keeps log and param CRCs apart.

    cflib's TOC cache is one directory keyed by CRC alone (``toccache.py``), so the two TOCs must
    never share one; any change of a TOC changes its CRC.
    """
    crc = zlib.crc32(kind)
    for type_byte, group, name in entries:
        crc = zlib.crc32(bytes((type_byte,)) + group.encode() + b"\0" + name.encode() + b"\0", crc)
    return crc & 0xFFFFFFFF


# ---- server ----------------------------------------------------------------------------------------


@dataclass
class ServerStats:
    """Counters of the server (read them from any thread).

    Attributes:
        datagrams: Datagrams received.
        replies: Reply datagrams sent.
        malformed: Datagrams that are not valid CRTP, or a known request with a bad payload.
        unexpected: Valid CRTP the virtual Crazyflie does not serve (port, channel or command).
        errors: Internal errors while handling a datagram (logged, never fatal).
        probes: Scan probes (the null packet 0xFF) answered.
        setpoints: Commander setpoints applied.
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
    log_packets: int = 0
    send_errors: int = 0
    overruns: int = 0

    @property
    def rejected(self) -> int:
        """Datagrams counted and ignored: malformed + unexpected."""
        return self.malformed + self.unexpected


@dataclass(frozen=True)
class Snapshot:
    """A consistent copy of the virtual Crazyflie's state.

    Attributes:
        time: Firmware time since boot, s.
        state: True 13-state (p world m, q body->world, v BODY m/s, w body rad/s).
        world_velocity: True world-frame velocity, m/s.
        on_ground: Resting on the ground.
        supervisor_state: Supervisor state.
        thrust_locked: The rpyt thrust lock is engaged.
        base_thrust: Base thrust command of the last control step.
        motor_commands: Motor commands 0..65535.
        motor_forces: Rotor forces after the lag, N.
        battery: Battery voltage, V.
    """

    time: float
    state: np.ndarray
    world_velocity: np.ndarray
    on_ground: bool
    supervisor_state: SupervisorState
    thrust_locked: bool
    base_thrust: float
    motor_commands: np.ndarray
    motor_forces: np.ndarray
    battery: float


@dataclass
class _LogBlock:
    block_id: int
    items: list[tuple[LogVariable, crtp.ValueType]] = field(default_factory=list)
    period: float = 0.0
    next_time: float = 0.0
    running: bool = False

    @property
    def length(self) -> int:
        return sum(vtype.size for _, vtype in self.items)


class _Unexpected(Exception):
    """A well-formed packet the server does not serve; may still carry the firmware's reply."""

    def __init__(self, why: str, replies: list[bytes] | None = None):
        super().__init__(why)
        self.replies = replies or []


class VirtualCrazyflie:
    """A virtual Crazyflie 2.1 on UDP.

    Args:
        config: The vehicle (default :class:`VehicleConfig`).
        host: Address to bind, loopback by default.
        port: UDP port; 0 lets the OS pick a free one (read :attr:`port` after :meth:`start`).

    Raises:
        ConfigError: invalid vehicle configuration or port.

    Example:
        >>> with VirtualCrazyflie(port=0) as vcf:          # doctest: +SKIP
        ...     SyncCrazyflie(vcf.uri, cf=Crazyflie(rw_cache="cache")).open_link()
    """

    def __init__(self, config: VehicleConfig | None = None, host: str = "127.0.0.1", port: int = DEFAULT_PORT):
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ConfigError(f"port = {port!r} must be an integer 0..65535 (0 = any free port)")
        if not isinstance(host, str) or not host:
            raise ConfigError(f"host = {host!r} must be a non-empty address string")
        self.config = config or VehicleConfig()
        self.host = host
        self._requested_port = port
        self.sim = SimulatedCrazyflie(self.config)
        self.stats = ServerStats()
        self._lock = threading.RLock()
        self._stop_event = threading.Event()
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._bound_port: int | None = None
        self._peer: tuple[str, int] | None = None
        self._blocks: dict[int, _LogBlock] = {}
        self._wall0 = 0.0
        self._log_by_id = LOG_VARIABLES
        self._params: tuple[ParamSpec, ...] = FIRMWARE_PARAMS
        self.log_crc = toc_crc(b"log", [(v.type_code, v.group, v.name) for v in self._log_by_id])
        self.param_crc = toc_crc(b"param", [(self._param_type_byte(p), p.group, p.name) for p in self._params])
        self._handlers: dict[int, Callable[[crtp.CrtpPacket], list[bytes]]] = {
            Port.LINKCTRL: self._on_link,
            Port.PLATFORM: self._on_platform,
            Port.LOGGING: self._on_log,
            Port.MEM: self._on_mem,
            Port.PARAM: self._on_param,
            Port.COMMANDER: self._on_commander,
            Port.COMMANDER_GENERIC: self._on_commander,
        }

    # ---- lifecycle ------------------------------------------------------------------------------

    @property
    def port(self) -> int:
        """The bound UDP port (the requested one before :meth:`start`)."""
        return self._bound_port if self._bound_port is not None else self._requested_port

    @property
    def uri(self) -> str:
        """The cflib URI, ``udp://host:port``."""
        return f"udp://{self.host}:{self.port}"

    @property
    def running(self) -> bool:
        """True while the server thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def _bind(self) -> None:
        if self._sock is not None:
            return
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self.host, self._requested_port))
        except OSError as exc:
            sock.close()
            raise LinkError(f"virtual Crazyflie cannot bind UDP {self.host}:{self._requested_port}: {exc}") from None
        sock.setblocking(False)
        self._sock = sock
        self._bound_port = sock.getsockname()[1]
        self._stop_event.clear()
        with self._lock:
            self._wall0 = time.monotonic() - self.sim.time

    def start(self) -> VirtualCrazyflie:
        """Bind the socket and run the server in a background thread; returns ``self``.

        Raises:
            LinkError: the address cannot be bound (e.g. the port is in use) or already running.
        """
        if self.running:
            raise LinkError(f"virtual Crazyflie already running on {self.uri}")
        self._bind()
        self._thread = threading.Thread(target=self._loop, name=f"virtual-cf-{self.port}", daemon=True)
        self._thread.start()
        logger.info("virtual Crazyflie serving on %s", self.uri)
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the thread and release the port (idempotent, returns within ``timeout`` s)."""
        self._stop_event.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)
        self._thread = None
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()
        self._bound_port = None

    def serve_forever(self) -> None:
        """Run the server in the calling thread until :meth:`stop` or KeyboardInterrupt.

        Raises:
            LinkError: the address cannot be bound, or the server already runs in the background.
        """
        if self.running:
            raise LinkError(f"virtual Crazyflie already running on {self.uri}")
        self._bind()
        logger.info("virtual Crazyflie serving on %s", self.uri)
        try:
            self._loop()
        except KeyboardInterrupt:
            logger.info("virtual Crazyflie on %s interrupted", self.uri)
        finally:
            self._stop_event.set()
            sock, self._sock = self._sock, None
            if sock is not None:
                sock.close()
            self._bound_port = None

    def __enter__(self) -> VirtualCrazyflie:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def reboot(self, reset_vehicle: bool = True) -> None:
        """Power-cycle the firmware (thrust locked, supervisor unlocked, logs and params reset)."""
        with self._lock:
            self.sim.reboot(reset_vehicle=reset_vehicle)
            self._blocks.clear()
            self._wall0 = time.monotonic() - self.sim.time

    def snapshot(self) -> Snapshot:
        """A consistent copy of the current state (thread-safe)."""
        with self._lock:
            fw, veh = self.sim.firmware, self.sim.vehicle
            return Snapshot(
                time=fw.time,
                state=veh.state,
                world_velocity=veh.world_velocity(),
                on_ground=veh.on_ground,
                supervisor_state=fw.supervisor_state,
                thrust_locked=fw.thrust_locked,
                base_thrust=fw.base_thrust,
                motor_commands=fw.motor_commands.copy(),
                motor_forces=fw.motor_forces.copy(),
                battery=veh.battery,
            )

    # ---- the loop -----------------------------------------------------------------------------

    def _loop(self) -> None:
        sock = self._sock
        if sock is None:
            return
        while not self._stop_event.is_set():
            with self._lock:
                target = time.monotonic() - self._wall0
                wait = self.sim.time + STEP_BATCH - target
            try:
                readable, _, _ = select.select([sock], [], [], min(max(wait, 0.0), STEP_BATCH))
            except (OSError, ValueError):
                break  # the socket was closed under us: stop
            if readable:
                self._drain(sock)
            self._advance()

    def _drain(self, sock: socket.socket) -> None:
        for _ in range(256):
            try:
                data, addr = sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue  # an ICMP error from an earlier send; not a datagram
                return
            for reply in self.handle_datagram(data, addr):
                self._send(reply, addr)

    def _send(self, data: bytes, addr: tuple[str, int]) -> None:
        sock = self._sock
        if sock is None:
            return
        try:
            sock.sendto(data, addr)
            self.stats.replies += 1
        except OSError:
            self.stats.send_errors += 1

    def _advance(self) -> None:
        with self._lock:
            now = time.monotonic()
            target = now - self._wall0
            sim = self.sim
            max_steps = round(MAX_CATCH_UP / CONTROL_DT)
            steps = 0
            while sim.time + CONTROL_DT <= target + 1e-9:
                sim.step()
                self._send_due_logs()
                steps += 1
                if steps >= max_steps:
                    self.stats.overruns += 1
                    self._wall0 = now - sim.time
                    break

    def _send_due_logs(self) -> None:
        if not self._blocks or self._peer is None:
            return
        t = self.sim.time
        frame: _Frame | None = None
        for block in list(self._blocks.values()):
            if not block.running or t + 1e-9 < block.next_time:
                continue
            if frame is None:
                frame = _Frame(self.sim, self.sim.vehicle.estimate(t))
            self._send(self._log_packet(block, frame), self._peer)
            self.stats.log_packets += 1
            if block.period <= 0:
                block.running = False  # single shot
            else:
                block.next_time += block.period
                if block.next_time <= t:
                    block.next_time = t + block.period

    def _log_packet(self, block: _LogBlock, frame: _Frame) -> bytes:
        ms = int(frame.sim.firmware.time * 1000.0 + 0.5)
        body = bytearray((block.block_id & 0xFF,))
        body += crtp.pack_u24(ms)
        for var, fetch in block.items:
            body += crtp.pack_value(fetch, _stored(var.type_code, var.read(frame)))
        return crtp.encode(Port.LOGGING, _LOG_DATA_CH, bytes(body))

    # ---- datagrams ------------------------------------------------------------------------------

    def handle_datagram(self, data: bytes, addr: tuple[str, int] | None = None) -> list[bytes]:
        """Process one datagram and return the reply datagrams (thread-safe, never raises).

        The loop sends the replies to ``addr``; tests may call this directly without a socket.
        """
        self.stats.datagrams += 1
        try:
            pk = crtp.decode(data)
        except CrtpError:
            self.stats.malformed += 1
            return []
        if pk.is_null:
            self.stats.probes += 1
            return [crtp.NULL_PACKET]
        handler = self._handlers.get(pk.port)
        if handler is None:
            self.stats.unexpected += 1
            return []
        try:
            with self._lock:
                if addr is not None:
                    self._peer = addr
                return handler(pk)
        except CrtpError:
            self.stats.malformed += 1
        except _Unexpected as exc:
            self.stats.unexpected += 1
            return exc.replies
        except (ValueError, KeyError, IndexError, struct.error, OverflowError, ConfigError):
            self.stats.malformed += 1
        except Exception:  # never let a datagram stop the server
            self.stats.errors += 1
            logger.exception("virtual Crazyflie: error handling %r", data)
        return []

    # link service (port 15)
    def _on_link(self, pk: crtp.CrtpPacket) -> list[bytes]:
        if pk.channel == _LINK_ECHO_CH:
            return [crtp.encode(Port.LINKCTRL, _LINK_ECHO_CH, pk.payload)]
        if pk.channel == _LINK_SOURCE_CH:
            return [crtp.encode(Port.LINKCTRL, _LINK_SOURCE_CH, LINK_SOURCE_REPLY)]
        if pk.channel == _LINK_SINK_CH:
            return []
        raise _Unexpected("link channel 3 with a payload")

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
                raise _Unexpected(f"platform version command {cmd}")
            return [crtp.encode(Port.PLATFORM, _PLATFORM_VERSION_CH, reply)]
        if pk.channel == _PLATFORM_COMMAND_CH:
            # platformservice.c echoes the command after processing it; none has an effect here.
            return [crtp.encode(Port.PLATFORM, _PLATFORM_COMMAND_CH, pk.payload)]
        raise _Unexpected(f"platform channel {pk.channel}")

    # memory (port 4): no memories
    def _on_mem(self, pk: crtp.CrtpPacket) -> list[bytes]:
        if pk.channel == _MEM_INFO_CH and pk.payload == bytes((_MEM_CMD_INFO_NBR,)):
            return [crtp.encode(Port.MEM, _MEM_INFO_CH, bytes((_MEM_CMD_INFO_NBR, 0)))]
        raise _Unexpected("memory request (no memories)")

    # commander (ports 3 and 7)
    def _on_commander(self, pk: crtp.CrtpPacket) -> list[bytes]:
        if self.sim.firmware.handle_packet(pk.port, pk.channel, pk.payload):
            self.stats.setpoints += 1
            return []
        raise _Unexpected(f"commander port {pk.port} channel {pk.channel} type not emulated")

    # logging (port 5)
    def _on_log(self, pk: crtp.CrtpPacket) -> list[bytes]:
        payload = pk.payload
        if not payload:
            raise CrtpError("log packet without a command byte")
        if pk.channel == _TOC_CH:
            return [crtp.encode(Port.LOGGING, _TOC_CH, self._toc_reply(payload, is_log=True))]
        if pk.channel == _LOG_CONTROL_CH:
            return self._log_control(payload)
        raise _Unexpected(f"log channel {pk.channel} from a client")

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
        raise _Unexpected(f"TOC command {cmd} (only the V2 commands 2 and 3 exist in current firmware)")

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
            raise _Unexpected(f"log control command {cmd}", [self._control_reply(cmd, block_id, errno.ENOEXEC)])
        return [self._control_reply(cmd, block_id, ret)]

    @staticmethod
    def _control_reply(cmd: int, block_id: int, ret: int) -> bytes:
        return crtp.encode(Port.LOGGING, _LOG_CONTROL_CH, bytes((cmd, block_id, ret)))

    def _create_block(self, block_id: int, items: list[tuple[int, int]]) -> int:
        if block_id in self._blocks:
            return errno.EEXIST
        if len(self._blocks) >= LOG_MAX_BLOCKS:
            return errno.ENOMEM
        self._blocks[block_id] = _LogBlock(block_id)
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
        if spec.read_only:
            raise _Unexpected(f"write to read-only {spec.full_name} (param_logic.c sends no reply)")
        self.sim.firmware.set_param(spec.full_name, value)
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
            raise _Unexpected(f"param misc command {cmd}")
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
        elif spec.read_only:
            err = errno.EACCES
        elif (type_byte & 0x0F) != spec.type_code or len(value_bytes) != crtp.PARAM_TYPES[spec.type_code].size:
            err = errno.EINVAL
        else:
            value = crtp.unpack_value(crtp.PARAM_TYPES[spec.type_code], value_bytes)
            self.sim.firmware.set_param(spec.full_name, value)
            err = 0
        reply = bytes((_MISC_SETBYNAME,)) + rest[: n_end + 1] + bytes((err,))
        return [crtp.encode(Port.PARAM, _PARAM_MISC_CH, reply)]


def serve(config: VehicleConfig | None = None, host: str = "127.0.0.1", port: int = DEFAULT_PORT) -> None:
    """Run a virtual Crazyflie in the calling thread until KeyboardInterrupt, then return.

    Raises:
        ConfigError: invalid configuration.
        LinkError: the address cannot be bound.
    """
    server = VirtualCrazyflie(config, host=host, port=port)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
