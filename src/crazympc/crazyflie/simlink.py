"""Links to simulated Crazyflies: in-process with a simulated clock, or a virtual Crazyflie in a subprocess.

* :class:`SimulatedLink` implements :class:`crazympc.crazyflie.link.Link` on top of
  :class:`crazympc.virtual_cf.vehicle.SimulatedCrazyflie` (the virtual Crazyflie's firmware
  emulation and physics, without sockets) with a :class:`SimClock`: the simulation advances only when
  the flight loop sleeps, so a flight is deterministic and runs as fast as the controller computes.
  Setpoints go through the rpyt wire format (pitch negated as cflib does), state samples through the
  ``stateEstimateZ`` encoding (mm, mm/s, compressed quaternion, mrad/s) and the same decoder as the
  cflib path. :class:`LinkFaults` injects stale or NaN state, link loss, a low battery and Ctrl-C.
* :class:`VirtualCrazyflieProcess` runs :class:`crazympc.virtual_cf.server.VirtualCrazyflie`
  in a child process, so that its physics does not compete with the controller for the GIL (an
  in-process server thread roughly doubles IPOPT's step time), and can be stopped abruptly to cut
  the link.
"""

from __future__ import annotations

import dataclasses
import json
import math
import select
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from crazympc.crazyflie.link import BatterySample, StateSample, state_from_log
from crazympc.errors import ConfigError, LinkError
from crazympc.firmware import crtp
from crazympc.firmware.firmware import CONTROL_DT
from crazympc.setpoint import RpytSetpoint
from crazympc.virtual_cf.vehicle import SimulatedCrazyflie, VehicleConfig

#: A compressed quaternion whose three small components are all at full magnitude: the sum of their
#: squares is 1.5, so ``decompress_quaternion`` returns NaN (a corrupted log sample).
CORRUPT_QUATERNION = 0x3FFFFFFF


def _compress(q_wxyz: np.ndarray) -> int:
    from cflib.utils.encoding import compress_quaternion

    qw, qx, qy, qz = q_wxyz
    return int(compress_quaternion(np.array([qx, qy, qz, qw])))


def _int16(value: float) -> int:
    return int(max(-32768, min(32767, int(value))))


@dataclass(frozen=True)
class LinkFaults:
    """Faults a :class:`SimulatedLink` injects, at simulated times in s after :meth:`SimulatedLink.connect`.

    Attributes:
        stale_from: No state sample arrives any more from this time on.
        nan_from: State samples carry a corrupt quaternion (decoded as NaN) from this time on.
        lost_at: The link reports itself lost at this time.
        battery_from: ``(t, volts)``: the battery reads ``volts`` from ``t`` on.
        interrupt_at: Ctrl-C (KeyboardInterrupt) is raised in the flight loop at these times.
        freeze_vehicle_at_loss: After ``lost_at`` the vehicle keeps flying on its last setpoint (the
            firmware's watchdog then levels it out and cuts the motors).
    """

    stale_from: float | None = None
    nan_from: float | None = None
    lost_at: float | None = None
    battery_from: tuple[float, float] | None = None
    interrupt_at: tuple[float, ...] = ()
    freeze_vehicle_at_loss: bool = True


class SimClock:
    """Simulated time: :meth:`sleep_until` advances the link's simulation.

    Attributes:
        solve_cost: ``(step, wall_seconds) -> simulated seconds`` a controller step takes (``None``:
            0, the controller is infinitely fast). The flight loop makes a solve's result available
            only once its cost has elapsed, as a real-time computer would; e.g.
            ``lambda step, wall: wall`` charges the measured wall time.
    """

    synchronous = True

    def __init__(self, link: SimulatedLink):
        self._link = link
        self.solve_cost: Callable[[Any, float], float] | None = None

    def now(self) -> float:
        return self._link.time

    def sleep_until(self, t: float) -> None:
        self._link.advance_to(t)

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` of simulated time pass (a fake slow solver uses this)."""
        self._link.advance_to(self._link.time + seconds)


@dataclass
class _Pending:
    t: float
    setpoint: RpytSetpoint


class SimulatedLink:
    """A :class:`~crazympc.crazyflie.link.Link` to an in-process simulated Crazyflie.

    Args:
        config: The vehicle.
        faults: Faults to inject.
        log_period: State sample period, s (0.01 = the 100 Hz log block).
        battery_period: Battery sample period, s.
        latency: Delay of every setpoint and of every state sample, s.
        uri: A name for logs.

    Attributes:
        sent: Every setpoint sent, with its simulated time.
        sim: The simulated Crazyflie (firmware + vehicle).
    """

    def __init__(
        self,
        config: VehicleConfig | None = None,
        faults: LinkFaults | None = None,
        log_period: float = 0.01,
        battery_period: float = 0.1,
        latency: float = 0.0,
        uri: str = "sim://in-process",
    ):
        for name, value in (("log_period", log_period), ("battery_period", battery_period)):
            if not (math.isfinite(value) and value >= CONTROL_DT):
                raise ConfigError(f"{name} = {value!r} s must be at least the 2 ms control period")
        if not (math.isfinite(latency) and latency >= 0):
            raise ConfigError(f"latency = {latency!r} s must be >= 0")
        self.uri = uri
        self.sim = SimulatedCrazyflie(config)
        self.faults = faults or LinkFaults()
        self.log_period = float(log_period)
        self.battery_period = float(battery_period)
        self.latency = float(latency)
        self.clock = SimClock(self)
        self.sent: list[tuple[float, RpytSetpoint]] = []
        self.closed = False
        self._t0 = 0.0
        self._connected = False
        self._state: StateSample | None = None
        self._battery: BatterySample | None = None
        self._samples: list[StateSample] = []  # produced, waiting for their latency
        self._pending: list[_Pending] = []
        self._next_log = 0.0
        self._next_battery = 0.0
        self._interrupts_done: set[float] = set()

    @property
    def time(self) -> float:
        """Simulated time, s (the firmware's time since boot)."""
        return self.sim.time

    @property
    def since_connect(self) -> float:
        """Simulated time since :meth:`connect`, s (the time base of :class:`LinkFaults`)."""
        return self.time - self._t0 if self._connected else 0.0

    def _rel(self, t: float | None) -> float:
        return math.inf if t is None else self._t0 + t

    def connect(self, timeout: float = 10.0) -> None:
        """Boot the simulated firmware (0.3 s) and start sampling."""
        if self._connected:
            raise LinkError(f"{self.uri}: already connected")
        self.sim.run(0.3)
        self._t0 = self.time
        self._connected = True
        self._next_log = self.time
        self._next_battery = self.time
        self._sample()

    def advance_to(self, t: float) -> None:
        """Run the simulation up to time ``t`` s; raises KeyboardInterrupt at a fault's interrupt time."""
        for ti in sorted(self.faults.interrupt_at):
            at = self._rel(ti)
            if ti not in self._interrupts_done and self.time < at <= t + 1e-12:
                self._run_to(at)
                self._interrupts_done.add(ti)
                raise KeyboardInterrupt
        self._run_to(t)

    def _run_to(self, t: float) -> None:
        lost = self.time >= self._rel(self.faults.lost_at)
        while self.time + CONTROL_DT <= t + 1e-9:
            self._deliver()
            self.sim.step()
            if self.time + 1e-9 >= self._next_log:
                self._sample()
                self._next_log += self.log_period
            if self.time + 1e-9 >= self._next_battery:
                self._sample_battery()
                self._next_battery += self.battery_period
            if not lost and self.time >= self._rel(self.faults.lost_at):
                lost = True
                self._pending.clear()
        self._release()

    def _deliver(self) -> None:
        due = [p for p in self._pending if p.t <= self.time + 1e-9]
        if not due:
            return
        self._pending = [p for p in self._pending if p.t > self.time + 1e-9]
        for p in due:
            sp = p.setpoint
            # cflib commander.py: struct.pack('<fffH', roll, -pitch, yawrate, thrust)
            payload = crtp.encode_rpyt(sp.roll_deg, -sp.pitch_deg, sp.yawrate_deg_s, sp.thrust)
            self.sim.firmware.handle_packet(crtp.Port.COMMANDER, 0, payload)

    def _sample(self) -> None:
        t = self.time
        if t >= self._rel(self.faults.stale_from) or t >= self._rel(self.faults.lost_at):
            return
        est = self.sim.vehicle.estimate(t)
        mrad = 1000.0 * math.pi / 180.0
        quat = CORRUPT_QUATERNION if t >= self._rel(self.faults.nan_from) else _compress(est.quaternion)
        data = {
            "stateEstimateZ.x": _int16(1000 * est.position[0]),
            "stateEstimateZ.y": _int16(1000 * est.position[1]),
            "stateEstimateZ.z": _int16(1000 * est.position[2]),
            "stateEstimateZ.vx": _int16(1000 * est.velocity[0]),
            "stateEstimateZ.vy": _int16(1000 * est.velocity[1]),
            "stateEstimateZ.vz": _int16(1000 * est.velocity[2]),
            "stateEstimateZ.quat": quat,
            "stateEstimateZ.rateRoll": _int16(mrad * est.gyro_deg[0]),
            "stateEstimateZ.ratePitch": _int16(-mrad * est.gyro_deg[1]),  # legacy sign, = -gyro.y
            "stateEstimateZ.rateYaw": _int16(mrad * est.gyro_deg[2]),
        }
        with np.errstate(invalid="ignore"):
            x = state_from_log(data)
        v_world = np.array([data["stateEstimateZ.vx"], data["stateEstimateZ.vy"], data["stateEstimateZ.vz"]]) / 1e3
        self._samples.append(StateSample(t + self.latency, t, x, v_world))

    def _sample_battery(self) -> None:
        t = self.time
        if t >= self._rel(self.faults.lost_at):
            return
        volts = self.sim.vehicle.battery
        bf = self.faults.battery_from
        if bf is not None and t >= self._rel(bf[0]):
            volts = bf[1]
        self._battery = BatterySample(t + self.latency, float(volts))

    def _release(self) -> None:
        ready = [s for s in self._samples if s.t <= self.time + 1e-9]
        if ready:
            self._state = ready[-1]
            self._samples = [s for s in self._samples if s.t > self.time + 1e-9]

    def latest_state(self) -> StateSample | None:
        return self._state

    def latest_battery(self) -> BatterySample | None:
        if self._battery is not None and self._battery.t > self.time:
            return None
        return self._battery

    @property
    def lost(self) -> str | None:
        if self._connected and self.time >= self._rel(self.faults.lost_at):
            return "simulated link loss"
        return None

    def send_setpoint(self, setpoint: RpytSetpoint) -> None:
        """Queue a setpoint (applied after ``latency``); recorded in :attr:`sent`; dropped once lost."""
        self.sent.append((self.time, setpoint))
        if self.lost is not None:
            return
        self._pending.append(_Pending(self.time + self.latency, setpoint))
        if self.latency == 0.0:
            self._deliver()

    def close(self, timeout: float = 5.0) -> None:
        """Mark closed (as cflib's close_link, a last zero setpoint is sent while the link is up)."""
        if not self.closed and self.lost is None:
            self.send_setpoint(RpytSetpoint.zero())
        self.closed = True


# ---- a virtual Crazyflie in a child process ------------------------------------------------------


def _child_main(argv: list[str] | None = None) -> int:  # pragma: no cover - runs in the child
    """``python -m crazympc.crazyflie.simlink CONFIG_JSON HOST PORT``: serve, answer stdin commands.

    Prints ``{"port": N}`` once serving; then each stdin line ``snapshot`` gets one JSON line back;
    ``stop`` or the end of stdin stops the server.
    """
    import sys

    from crazympc.virtual_cf.server import VirtualCrazyflie

    args = sys.argv[1:] if argv is None else argv
    config = VehicleConfig(**json.loads(args[0]))
    try:
        vcf = VirtualCrazyflie(config, host=args[1], port=int(args[2])).start()
    except Exception as exc:
        print(json.dumps({"error": str(exc)}), flush=True)
        return 1
    print(json.dumps({"port": vcf.port}), flush=True)
    try:
        for line in sys.stdin:
            cmd = line.strip()
            if cmd == "snapshot":
                snap = vcf.snapshot()
                print(
                    json.dumps(
                        {
                            "time": snap.time,
                            "state": snap.state.tolist(),
                            "on_ground": snap.on_ground,
                            "supervisor_state": int(snap.supervisor_state),
                            "thrust_locked": snap.thrust_locked,
                            "base_thrust": snap.base_thrust,
                            "motor_commands": snap.motor_commands.tolist(),
                            "battery": snap.battery,
                            "setpoints": vcf.stats.setpoints,
                            "rejected": vcf.stats.rejected,
                            "errors": vcf.stats.errors,
                            "overruns": vcf.stats.overruns,
                        }
                    ),
                    flush=True,
                )
            elif cmd == "stop":
                break
    except (KeyboardInterrupt, BrokenPipeError):
        pass
    finally:
        vcf.stop()
    return 0


class VirtualCrazyflieProcess:
    """A virtual Crazyflie serving in a child Python process, for cflib to connect to.

    The child is ``python -m crazympc.crazyflie.simlink`` (no ``multiprocessing``: scripts need no
    ``__main__`` guard). Use as a context manager, or :meth:`start` / :meth:`stop`; :meth:`kill`
    drops the link abruptly.

    Args:
        config: The vehicle.
        host: Address to bind.
        port: UDP port (0: a free one; read :attr:`uri` after :meth:`start`).
    """

    def __init__(self, config: VehicleConfig | None = None, host: str = "127.0.0.1", port: int = 0):
        self.config = config or VehicleConfig()
        self.host = host
        self.port = port
        self._proc: subprocess.Popen[str] | None = None

    def start(self, timeout: float = 30.0) -> VirtualCrazyflieProcess:
        """Start the child and wait until it serves.

        Raises:
            LinkError: the child failed (e.g. the port is taken) or did not report within ``timeout`` s.
        """
        cfg = json.dumps(dataclasses.asdict(self.config), default=str)
        proc = subprocess.Popen(
            [sys.executable, "-m", "crazympc.crazyflie.simlink", cfg, self.host, str(self.port)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
        self._proc = proc
        line = self._readline(timeout)
        if line is None:
            self.kill()
            raise LinkError(f"virtual Crazyflie process did not start within {timeout:g} s")
        msg = json.loads(line)
        if "port" not in msg:
            self.kill()
            raise LinkError(f"virtual Crazyflie process failed: {msg.get('error', line)}")
        self.port = int(msg["port"])
        return self

    def _readline(self, timeout: float) -> str | None:
        proc = self._proc
        if proc is None or proc.stdout is None:
            return None
        ready, _, _ = select.select([proc.stdout], [], [], timeout)
        if not ready:
            return None
        line = proc.stdout.readline()
        return line or None

    @property
    def uri(self) -> str:
        return f"udp://{self.host}:{self.port}"

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def snapshot(self, timeout: float = 5.0) -> dict[str, Any]:
        """The child's state (true 13-state, motors, battery) and server counters.

        Raises:
            LinkError: the child is gone or did not answer.
        """
        proc = self._proc
        if proc is None or proc.stdin is None or not self.alive:
            raise LinkError("virtual Crazyflie process is not running")
        proc.stdin.write("snapshot\n")
        proc.stdin.flush()
        line = self._readline(timeout)
        if line is None:
            raise LinkError("virtual Crazyflie process did not answer")
        return json.loads(line)

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the server cleanly (idempotent)."""
        proc = self._proc
        if proc is None:
            return
        try:
            if proc.stdin is not None:
                proc.stdin.write("stop\n")
                proc.stdin.close()
            proc.wait(timeout)
        except (OSError, ValueError, subprocess.TimeoutExpired):
            pass
        self.kill()

    def kill(self) -> None:
        """Terminate the child at once: the UDP port closes and the link drops without a goodbye."""
        proc = self._proc
        if proc is None:
            return
        if proc.poll() is None:
            proc.kill()
            try:
                proc.wait(5.0)
            except subprocess.TimeoutExpired:
                pass
        for stream in (proc.stdin, proc.stdout):
            try:
                if stream is not None:
                    stream.close()
            except OSError:
                pass
        self._proc = None

    def __enter__(self) -> VirtualCrazyflieProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(_child_main())
