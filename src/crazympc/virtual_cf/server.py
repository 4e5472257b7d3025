"""The virtual Crazyflie's UDP server: what the real, unmodified cflib 0.1.34 client talks to.

``cflib.crtp.init_drivers()`` always registers cflib's UDP driver; a ``SyncCrazyflie`` on
``udp://127.0.0.1:<port>`` then runs the whole connect sequence against this server: link
service ("Bitcraze Crazyflie"), platform protocol version (10, the 16-bit-id V2 TOC formats),
log reset, log TOC, memory count (0), param TOC, every param value; then log blocks, param writes,
setpoints and link pings. cflib never resends over UDP, so every request it waits for is answered
(docs/crazyflie.md, "cflib over UDP").

One background thread owns the socket and the simulation: it answers datagrams as they arrive
(replying from the bound socket to the sender), steps :class:`SimulatedCrazyflie` in 2 ms control
periods against the wall clock (physics at ``plant_dt``, 1 ms by default), and sends started log
blocks at their periods to the peer served. One link, one pilot (:mod:`crazympc.virtual_cf.peer`):
the first peer that connects is served; other peers' datagrams are counted as foreign and ignored
until it has been silent for the link timeout. Malformed, truncated and unexpected datagrams, and
non-finite setpoints and refused parameter writes of the peer served, are counted in
:attr:`VirtualCrazyflie.stats` and have no effect; nothing a datagram contains can stop the server.
"""

from __future__ import annotations

import errno
import logging
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from crazympc.errors import ConfigError, LinkError
from crazympc.firmware import crtp
from crazympc.firmware.crtp import CrtpError
from crazympc.firmware.rates import CONTROL_DT
from crazympc.firmware.supervisor import SupervisorState
from crazympc.virtual_cf.peer import LINK_TIMEOUT, Address, PeerLink
from crazympc.virtual_cf.services import CrtpServices, ServerStats, UnexpectedPacket
from crazympc.virtual_cf.vehicle import SimulatedCrazyflie, VehicleConfig

__all__ = ["DEFAULT_PORT", "LINK_TIMEOUT", "ServerStats", "Snapshot", "VirtualCrazyflie", "serve"]

logger = logging.getLogger(__name__)

#: First port ``UdpDriver.scan_interface`` probes (cflib ``udpdriver.py`` _BASE_PORT).
DEFAULT_PORT = 19850
#: Catching up more than this after a stall drops the time instead, s.
MAX_CATCH_UP = 0.1
#: When idle, the loop wakes once this much simulated time is due (datagrams wake it at once), s.
#: Control steps then run in short bursts: the simulation trails the wall clock by at most this.
STEP_BATCH = 0.005
#: Receive buffer asked of the kernel, bytes: room for thousands of queued datagrams, so that a
#: flood from another socket does not make the kernel drop the pilot's datagrams while the loop
#: steps the simulation (Linux caps it at ``net.core.rmem_max``).
RECEIVE_BUFFER = 1 << 20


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


class VirtualCrazyflie:
    """A virtual Crazyflie 2.1 on UDP.

    Args:
        config: The vehicle (default :class:`VehicleConfig`).
        host: Address to bind, loopback by default.
        port: UDP port; 0 lets the OS pick a free one (read :attr:`port` after :meth:`start`).
        clock: The wall clock the simulation and the link timeout follow, s (monotonic; a test may
            drive its own).
        link_timeout: Silence of the peer served after which another may connect, s
            (:data:`~crazympc.virtual_cf.peer.LINK_TIMEOUT`).

    Raises:
        ConfigError: invalid vehicle configuration or port.

    Example:
        >>> with VirtualCrazyflie(port=0) as vcf:          # doctest: +SKIP
        ...     SyncCrazyflie(vcf.uri, cf=Crazyflie(rw_cache="cache")).open_link()
    """

    def __init__(
        self,
        config: VehicleConfig | None = None,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        clock: Callable[[], float] = time.monotonic,
        link_timeout: float = LINK_TIMEOUT,
    ):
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
        self.link = PeerLink(link_timeout)
        self._wall0 = 0.0
        self._clock = clock
        self.services = CrtpServices(self.sim, self.stats)

    @property
    def log_crc(self) -> int:
        """CRC of the log TOC."""
        return self.services.log_crc

    @property
    def param_crc(self) -> int:
        """CRC of the param TOC."""
        return self.services.param_crc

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
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
            sock.bind((self.host, self._requested_port))
        except OSError as exc:
            sock.close()
            raise LinkError(f"virtual Crazyflie cannot bind UDP {self.host}:{self._requested_port}: {exc}") from None
        sock.setblocking(False)
        self._sock = sock
        self._bound_port = sock.getsockname()[1]
        self._stop_event.clear()
        with self._lock:
            self._wall0 = self._clock() - self.sim.time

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
            self.services.reset_logs()
            self._wall0 = self._clock() - self.sim.time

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
                target = self._clock() - self._wall0
                wait = self.sim.time + STEP_BATCH - target
            try:
                readable, _, _ = select.select([sock], [], [], min(max(wait, 0.0), STEP_BATCH))
            except (OSError, ValueError):
                break  # the socket was closed under us: stop
            if readable:
                self._drain(sock)
            self._answer_waiting_connect()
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

    def _answer_waiting_connect(self) -> None:
        """Hand the link to a peer whose connect request waited for the owner's silence, and answer it."""
        with self._lock:
            waiting = self.link.take_waiting(self._clock())
            if waiting is None:
                return
            self.stats.takeovers += 1
            addr, data = waiting
            replies = self._serve(data)
        for reply in replies:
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
            now = self._clock()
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
        owner = self.link.owner
        if not self.services.logging or owner is None:
            return
        for packet in self.services.due_log_packets():
            self._send(packet, owner)
            self.stats.log_packets += 1

    def handle_datagram(self, data: bytes, addr: Address | None = None) -> list[bytes]:
        """Process one datagram and return the reply datagrams (thread-safe, never raises).

        The loop sends the replies to ``addr``. A datagram from a peer other than the one served is
        counted in ``stats.foreign`` and gets no reply (:mod:`crazympc.virtual_cf.peer`); scan
        probes are answered from anyone. Without ``addr`` (a test calling directly, no socket) the
        datagram is served as the peer served's.
        """
        self.stats.datagrams += 1
        data = bytes(data)
        if data == crtp.NULL_PACKET:
            self.stats.probes += 1
            return [crtp.NULL_PACKET]
        with self._lock:
            if addr is not None:
                owner = self.link.owner
                if not self.link.admit(addr, data, self._clock()):
                    self.stats.foreign += 1
                    return []
                if self.link.owner != owner:
                    self.stats.takeovers += 1
            return self._serve(data)

    def _serve(self, data: bytes) -> list[bytes]:
        """The replies to one datagram of the peer served (call with the lock held; never raises)."""
        try:
            pk = crtp.decode(data)
        except CrtpError:
            self.stats.malformed += 1
            return []
        handler = self.services.handlers.get(pk.port)
        if handler is None:
            self.stats.unexpected += 1
            return []
        try:
            return handler(pk)
        except CrtpError:
            self.stats.malformed += 1
        except UnexpectedPacket as exc:
            self.stats.unexpected += 1
            return exc.replies
        except (ValueError, KeyError, IndexError, struct.error, OverflowError, ConfigError):
            self.stats.malformed += 1
        except Exception:  # never let a datagram stop the server
            self.stats.errors += 1
            logger.exception("virtual Crazyflie: error handling %r", data)
        return []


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
