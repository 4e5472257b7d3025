"""The link to a (real or virtual) Crazyflie through cflib 0.1.34, and the clock the flight loop runs on.

:class:`CflibLink` connects with a timeout (cflib's ``SyncCrazyflie.open_link`` blocks forever when
nothing answers, and over UDP cflib never resends: docs/crazyflie.md), logs the state at 100 Hz in the
compact ``stateEstimateZ`` block (one 22-byte block: x, y, z in mm; world vx, vy, vz in mm/s; the
compressed quaternion, decoded with ``cflib.utils.encoding.decompress_quaternion``; rateRoll,
ratePitch, rateYaw in mrad/s with the legacy ratePitch = -gyro.y) and ``pm.vbat`` in a second block,
and sends ``send_setpoint``. The model's state has the velocity in the BODY frame: the logged world
velocity is rotated with R(q)^T (:func:`state_from_log`).

Anything implementing :class:`Link` can be flown by :func:`crazympc.crazyflie.flight.fly` (see
:mod:`crazympc.crazyflie.simlink` for an in-process one with a simulated clock).
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, TypeVar

import numpy as np

from crazympc.dynamics import STATE
from crazympc.errors import ConfigError, LinkError
from crazympc.setpoint import RpytSetpoint

logger = logging.getLogger(__name__)

#: The compact state block (docs/crazyflie.md, "Reading the state"): 10 variables, 22 bytes.
STATE_LOG_VARIABLES: tuple[str, ...] = (
    "stateEstimateZ.x",
    "stateEstimateZ.y",
    "stateEstimateZ.z",
    "stateEstimateZ.vx",
    "stateEstimateZ.vy",
    "stateEstimateZ.vz",
    "stateEstimateZ.quat",
    "stateEstimateZ.rateRoll",
    "stateEstimateZ.ratePitch",
    "stateEstimateZ.rateYaw",
)
BATTERY_LOG_VARIABLE = "pm.vbat"

T = TypeVar("T")


# ---- decoding the log ---------------------------------------------------------------------------


def rotation(q: np.ndarray) -> np.ndarray:
    """R(q) (3, 3), body -> world, of a unit scalar-first quaternion: numpy, the formula of
    :func:`crazympc.dynamics.quat_rotation` (cheap enough for cflib's callback thread at 100 Hz)."""
    qw, qx, qy, qz = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
            [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
            [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)],
        ]
    )


def decode_quaternion(compressed: int) -> np.ndarray:
    """The scalar-first unit quaternion (qw, qx, qy, qz) of a ``stateEstimateZ.quat`` value."""
    from cflib.utils.encoding import decompress_quaternion

    with np.errstate(invalid="ignore"):  # a corrupt value (squares above 1) decodes to NaN
        qx, qy, qz, qw = decompress_quaternion(int(compressed) & 0xFFFFFFFF)
    q = np.array([qw, qx, qy, qz], dtype=float)
    n = float(np.linalg.norm(q))
    return q / n if n > 0 and math.isfinite(n) else np.full(4, np.nan)


def state_from_log(data: dict[str, float]) -> np.ndarray:
    """The model state (13,) of one ``stateEstimateZ`` sample.

    Position mm -> m; world velocity mm/s -> m/s rotated into the body frame (R(q)^T v); body rates
    mrad/s -> rad/s with ``wy = -ratePitch`` (the firmware logs the legacy pitch sign).

    Raises:
        ConfigError: a variable is missing.
    """
    try:
        p = np.array([data["stateEstimateZ.x"], data["stateEstimateZ.y"], data["stateEstimateZ.z"]], float) / 1e3
        v_world = (
            np.array([data["stateEstimateZ.vx"], data["stateEstimateZ.vy"], data["stateEstimateZ.vz"]], float) / 1e3
        )
        q = decode_quaternion(int(data["stateEstimateZ.quat"]))
        w = (
            np.array(
                [data["stateEstimateZ.rateRoll"], -data["stateEstimateZ.ratePitch"], data["stateEstimateZ.rateYaw"]],
                float,
            )
            / 1e3
        )
    except KeyError as exc:
        raise ConfigError(f"log sample lacks {exc.args[0]!r}") from None
    x = np.empty(STATE.size)
    x[STATE.p] = p
    x[STATE.q] = q
    x[STATE.v] = rotation(q).T @ v_world if np.isfinite(q).all() else np.nan
    x[STATE.w] = w
    return x


@dataclass(frozen=True)
class StateSample:
    """One state estimate as received.

    Attributes:
        t: Local time of arrival on the loop's clock, s.
        t_vehicle: The vehicle's timestamp, s (firmware ms / 1000).
        x: Model state (13,): p world m, q body->world, v BODY m/s, w body rad/s.
        v_world: Logged world velocity, m/s.
    """

    t: float
    t_vehicle: float
    x: np.ndarray
    v_world: np.ndarray


@dataclass(frozen=True)
class BatterySample:
    """A battery voltage: local time s, volts."""

    t: float
    voltage: float


# ---- the clock ----------------------------------------------------------------------------------


class Clock(Protocol):
    """The time the flight loop runs on. ``synchronous`` clocks run solves inline (simulated time)."""

    synchronous: bool

    def now(self) -> float: ...

    def sleep_until(self, t: float) -> None: ...


class MonotonicClock:
    """Wall time: ``time.monotonic`` and ``time.sleep`` (interruptible by Ctrl-C)."""

    synchronous = False

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        delay = t - time.monotonic()
        if delay > 0:
            time.sleep(delay)


def install_sigint_counter(callback: Callable[[int, object], None]) -> tuple[object] | None:
    """Make Ctrl-C call ``callback(signum, frame)`` instead of raising KeyboardInterrupt anywhere (the
    loop then reacts at its next period, never halfway through a state update). Returns what
    :func:`restore_sigint` needs (``None`` outside the main thread, where Python cannot handle signals)."""
    if threading.current_thread() is not threading.main_thread():
        return None
    return (signal.signal(signal.SIGINT, callback),)


def restore_sigint(saved: tuple[object] | None) -> None:
    """Put back the handler :func:`install_sigint_counter` replaced."""
    if saved is not None and threading.current_thread() is threading.main_thread():
        previous = saved[0]
        signal.signal(signal.SIGINT, previous if previous is not None else signal.default_int_handler)


# ---- the link protocol ---------------------------------------------------------------------------


class Link(Protocol):
    """What the flight loop needs from a Crazyflie link."""

    uri: str
    clock: Clock

    def connect(self, timeout: float) -> None: ...

    def latest_state(self) -> StateSample | None: ...

    def latest_battery(self) -> BatterySample | None: ...

    @property
    def lost(self) -> str | None: ...

    def send_setpoint(self, setpoint: RpytSetpoint) -> None: ...

    def close(self, timeout: float) -> None: ...


def call_with_timeout(fn: Callable[[], T], timeout: float, what: str) -> T:
    """Run ``fn`` in a daemon thread and wait at most ``timeout`` s.

    Raises:
        LinkError: ``fn`` did not return in time (it is left running in its daemon thread), or it
            raised (the message names ``what`` and the cause).
    """
    result: dict[str, object] = {}

    def target() -> None:
        try:
            result["value"] = fn()
        except BaseException as exc:  # handed to the caller
            result["error"] = exc

    th = threading.Thread(target=target, name=f"crazympc-{what}", daemon=True)
    th.start()
    th.join(timeout)
    if th.is_alive():
        raise LinkError(f"{what} did not finish within {timeout:g} s")
    if "error" in result:
        exc = result["error"]
        if isinstance(exc, LinkError):
            raise exc
        raise LinkError(f"{what} failed: {exc}") from None
    return result.get("value")  # type: ignore[return-value]


def send_zero_setpoints(link: Link, duration: float, period: float = 0.1) -> None:
    """Keep sending the zero setpoint for ``duration`` s (see ``FlightOptions.final_zero_time``): at
    the start, every ``period`` and at the end. Counted in periods, not by comparing times: a simulated
    clock that steps in firmware ticks may stop a rounding error short of an end time and never pass it."""
    clock = link.clock
    start = clock.now()
    n = max(1, math.ceil(duration / period - 1e-9))
    for i in range(n + 1):
        if link.lost is not None:
            return
        try:
            link.send_setpoint(RpytSetpoint.zero())
            if i < n:
                clock.sleep_until(start + min((i + 1) * period, duration))
        except KeyboardInterrupt:  # the motors are off already
            continue


def _no_link_statistics() -> None:
    """What cflib's link statistics start on connect here: nothing (see :meth:`CflibLink.connect`)."""


class CflibLink:
    """A Crazyflie reached through cflib 0.1.34 (radio or UDP URIs).

    Args:
        uri: cflib URI, e.g. ``radio://0/80/2M/E7E7E7E7E7`` or ``udp://127.0.0.1:19850``.
        cache_dir: cflib's TOC cache folder (``None``: no cache).
        state_period_ms: Period of the state block, ms (10 = 100 Hz, the firmware's fastest).
        battery_period_ms: Period of the battery block, ms.
        clock: The loop's clock (default :class:`MonotonicClock`); arrival times are on it.

    Raises:
        ConfigError: bad periods.
    """

    def __init__(
        self,
        uri: str,
        cache_dir: str | Path | None = None,
        state_period_ms: int = 10,
        battery_period_ms: int = 100,
        clock: Clock | None = None,
    ):
        for name, value in (("state_period_ms", state_period_ms), ("battery_period_ms", battery_period_ms)):
            if isinstance(value, bool) or not isinstance(value, int) or not 10 <= value <= 2550 or value % 10:
                raise ConfigError(f"{name} = {value!r} must be a multiple of 10 ms in 10..2550 (the log unit)")
        if not isinstance(uri, str) or "://" not in uri:
            raise ConfigError(f"uri = {uri!r} is not a cflib URI such as radio://0/80/2M or udp://127.0.0.1:19850")
        self.uri = uri
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self.state_period_ms = state_period_ms
        self.battery_period_ms = battery_period_ms
        self.clock: Clock = clock or MonotonicClock()
        self._lock = threading.Lock()
        self._state: StateSample | None = None
        self._battery: BatterySample | None = None
        self._lost: str | None = None
        self._scf = None
        self._cf = None
        self._configs: list[object] = []
        self.samples_received = 0
        self.setpoints_sent = 0

    # ---- connection ------------------------------------------------------------------------------

    def connect(self, timeout: float = 10.0) -> None:
        """Open the link, download the TOCs and parameters, start both log blocks.

        Raises:
            LinkError: nothing answered within ``timeout`` s, the connection failed, or the vehicle
                lacks a log variable.
        """
        import cflib.crtp
        from cflib.crazyflie import Crazyflie
        from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

        cflib.crtp.init_drivers()
        if self.cache_dir is not None:
            self.cache_dir.mkdir(parents=True, exist_ok=True)
        cf = Crazyflie(rw_cache=None if self.cache_dir is None else str(self.cache_dir))
        # cflib 0.1.34 starts link statistics on connect: a thread that pings the vehicle every 0.1 s
        # through cf.send_packet. A send that fails (the vehicle gone) runs the disconnect callbacks
        # inside the sender's cf._send_lock, and one of them joins that ping thread, which waits for
        # the same lock: the flight loop's send never returns. The project uses none of cflib's
        # latency figures, so the thread is never started (docs/crazyflie.md).
        cf.link_statistics.start = _no_link_statistics
        scf = SyncCrazyflie(self.uri, cf=cf)
        self._cf, self._scf = cf, scf

        def open_and_wait() -> None:
            scf.open_link()
            scf.wait_for_params()

        try:
            call_with_timeout(open_and_wait, timeout, f"connecting to {self.uri}")
        except LinkError as exc:
            self._abort()
            raise LinkError(f"{exc}: is the Crazyflie (or `crazympc virtual-cf`) on and the URI right?") from None
        cf.connection_lost.add_callback(self._on_lost)
        cf.disconnected.add_callback(self._on_disconnected)
        try:
            self._start_logs(cf)
        except LinkError:
            self.close(timeout=3.0)
            raise

    def _abort(self) -> None:
        cf = self._cf
        if cf is not None:
            threading.Thread(target=cf.close_link, name="crazympc-abort-connect", daemon=True).start()

    def _start_logs(self, cf: object) -> None:
        from cflib.crazyflie.log import LogConfig

        state = LogConfig(name="crazympc_state", period_in_ms=self.state_period_ms)
        for name in STATE_LOG_VARIABLES:
            state.add_variable(name)
        battery = LogConfig(name="crazympc_battery", period_in_ms=self.battery_period_ms)
        battery.add_variable(BATTERY_LOG_VARIABLE)
        for conf, cb in ((state, self._on_state), (battery, self._on_battery)):
            try:
                cf.log.add_config(conf)  # type: ignore[attr-defined]
            except (KeyError, AttributeError) as exc:
                raise LinkError(f"the vehicle cannot log {conf.name}: {exc}") from None
            if not conf.valid:
                raise LinkError(f"the vehicle rejected the log block {conf.name}")
            conf.data_received_cb.add_callback(cb)
            conf.error_cb.add_callback(self._on_log_error)
            conf.start()
            self._configs.append(conf)

    # ---- callbacks (cflib's threads) ---------------------------------------------------------------

    def _on_state(self, timestamp: int, data: dict[str, float], _conf: object) -> None:
        t = self.clock.now()
        try:
            x = state_from_log(data)
            v_world = (
                np.array([data["stateEstimateZ.vx"], data["stateEstimateZ.vy"], data["stateEstimateZ.vz"]], float) / 1e3
            )
        except ConfigError:
            return
        sample = StateSample(t, timestamp / 1000.0, x, v_world)
        with self._lock:
            self._state = sample
            self.samples_received += 1

    def _on_battery(self, _timestamp: int, data: dict[str, float], _conf: object) -> None:
        with self._lock:
            self._battery = BatterySample(self.clock.now(), float(data.get(BATTERY_LOG_VARIABLE, math.nan)))

    def _on_log_error(self, conf: object, msg: str) -> None:
        logger.warning("log block %s error: %s", getattr(conf, "name", conf), msg)

    def _on_lost(self, _uri: str, msg: str) -> None:
        with self._lock:
            text = str(msg).split("Traceback")[0]  # cflib appends the driver's traceback
            self._lost = " ".join(text.split())[:200] or "connection lost"

    def _on_disconnected(self, _uri: str) -> None:
        with self._lock:
            if self._lost is None:
                self._lost = "disconnected"

    # ---- the flight loop's side --------------------------------------------------------------------

    def latest_state(self) -> StateSample | None:
        with self._lock:
            return self._state

    def latest_battery(self) -> BatterySample | None:
        with self._lock:
            return self._battery

    @property
    def lost(self) -> str | None:
        with self._lock:
            return self._lost

    def send_setpoint(self, setpoint: RpytSetpoint) -> None:
        """``cf.commander.send_setpoint(roll, pitch, yawrate, thrust)``; nothing once the link is lost."""
        cf = self._cf
        if cf is None or self.lost is not None:
            return
        cf.commander.send_setpoint(*setpoint.cflib_args())  # type: ignore[attr-defined]
        self.setpoints_sent += 1

    def close(self, timeout: float = 5.0) -> None:
        """Stop the log blocks and close the link (cflib sends a last zero setpoint); never blocks longer
        than about ``timeout`` s, and never raises."""
        scf, cf = self._scf, self._cf
        if scf is None or cf is None:
            return
        self._scf = None

        def shut() -> None:
            if self.lost is None:
                for conf in self._configs:
                    try:
                        conf.stop()  # type: ignore[attr-defined]
                    except Exception:  # the link may be going down
                        pass
            if scf.is_link_open():
                scf.close_link()
            else:
                cf.close_link()

        try:
            call_with_timeout(shut, timeout, f"closing the link to {self.uri}")
        except LinkError as exc:
            logger.warning("%s", exc)
