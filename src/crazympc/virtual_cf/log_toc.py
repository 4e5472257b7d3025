"""The virtual Crazyflie's log TOC: the variables cflib may log, their types, and the TOC's CRC.

Each :class:`LogVariable` reads one value from a :class:`LogFrame` (the simulated Crazyflie and
its state estimate at one sampling instant); :data:`LOG_VARIABLES` is the TOC in id order.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from crazympc.firmware import crtp
from crazympc.virtual_cf.vehicle import SimulatedCrazyflie, StateEstimate

try:  # cflib >= 0.1.2x has it; the fallback below is the same algorithm (firmware quatcompress.h)
    from cflib.utils.encoding import compress_quaternion as _cflib_compress_quaternion
except ImportError:  # pragma: no cover - cflib is a pinned dependency
    _cflib_compress_quaternion = None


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


@dataclass
class LogFrame:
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
    read: Callable[[LogFrame], float]
    doc: str = ""

    @property
    def full_name(self) -> str:
        """``group.name``."""
        return f"{self.group}.{self.name}"


def _lv(group: str, name: str, type_code: int, read: Callable[[LogFrame], float], doc: str = "") -> LogVariable:
    return LogVariable(group, name, type_code, read, doc)


def _motor(i: int) -> Callable[[LogFrame], float]:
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


def _pm_state(f: LogFrame) -> float:
    return 3.0 if f.sim.vehicle.battery < float(f.sim.firmware.params["pm.lowVoltage"]) else 0.0


#: The log TOC, in id order.
LOG_VARIABLES: tuple[LogVariable, ...] = _build_log_variables()


def stored_value(type_code: int, value: float) -> float | int:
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
