"""Tests of the virtual Crazyflie: CRTP codec, firmware semantics, physics, and the real cflib client.

Every test has a timeout; network tests bind port 0 (a free port chosen by the OS) so they can run
in parallel, and run every blocking cflib call in a worker thread joined with a timeout.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import struct
import threading
import time
from collections.abc import Callable

import numpy as np
import pytest
from cflib.crazyflie.commander import Commander
from cflib.crtp.crtpstack import CRTPPacket
from cflib.utils.encoding import compress_quaternion as cflib_compress
from cflib.utils.encoding import decompress_quaternion

from crazympc.errors import ConfigError, LinkError
from crazympc.firmware import crtp
from crazympc.firmware.firmware import Firmware
from crazympc.firmware.params import FIRMWARE_PARAMS, ParamRejected
from crazympc.firmware.rates import CONTROL_DT
from crazympc.firmware.supervisor import SupervisorState
from crazympc.setpoint import ThrustMap, ThrustMapPreset
from crazympc.virtual_cf.log_toc import LOG_VARIABLES, _compress_quaternion, toc_crc
from crazympc.virtual_cf.server import LINK_TIMEOUT, VirtualCrazyflie, serve
from crazympc.virtual_cf.vehicle import SimulatedCrazyflie, Vehicle, VehicleConfig

# ---- helpers ---------------------------------------------------------------------------------------


class _CapturingCf:
    """Stands in for a Crazyflie so cflib's own Commander encodes the packets."""

    def __init__(self) -> None:
        self.packets: list[CRTPPacket] = []

    def send_packet(self, pk: CRTPPacket, *args: object, **kwargs: object) -> None:
        self.packets.append(pk)


def _cflib_packet(action: Callable[[Commander], None]) -> tuple[int, int, bytes]:
    """(port, channel, payload) of the packet cflib's Commander sends for ``action``."""
    cf = _CapturingCf()
    action(Commander(cf))
    (pk,) = cf.packets
    datagram = bytes((pk.header,)) + bytes(pk.data)
    decoded = crtp.decode(datagram)
    return decoded.port, decoded.channel, decoded.payload


def _send(fw: Firmware, roll: float, pitch: float, yawrate: float, thrust: int) -> None:
    """Feed ``cf.commander.send_setpoint(roll, pitch, yawrate, thrust)`` through the wire format."""
    port, channel, payload = _cflib_packet(lambda c: c.send_setpoint(roll, pitch, yawrate, thrust))
    assert fw.handle_packet(port, channel, payload)


LEVEL = (0.0, 0.0, 0.0)


def _run_fw(fw: Firmware, seconds: float) -> None:
    """Step the firmware alone, vehicle held level and still."""
    for _ in range(round(seconds / CONTROL_DT)):
        fw.step(LEVEL, LEVEL)


def _booted_firmware(**kwargs: object) -> Firmware:
    fw = Firmware(**kwargs)  # type: ignore[arg-type]
    _run_fw(fw, 0.2)
    assert fw.supervisor_state is SupervisorState.READY_TO_FLY
    return fw


def _airborne(config: VehicleConfig | None = None) -> tuple[SimulatedCrazyflie, int]:
    """A simulated Crazyflie held at 1 m, unlocked, motors spun up at the hover command."""
    cfg = config or VehicleConfig()
    sim = SimulatedCrazyflie(cfg.with_values(initial_position=(0.0, 0.0, 1.0)))
    hover = round(sim.vehicle.thrust_map.raw_command(sim.vehicle.weight))
    _send(sim.firmware, 0, 0, 0, 0)
    sim.run(0.2, hold=True)
    for _ in range(25):
        _send(sim.firmware, 0, 0, 0, hover)
        sim.run(0.02, hold=True)
    return sim, hover


def _fly(sim: SimulatedCrazyflie, seconds: float, roll: float, pitch: float, yawrate: float, thrust: int) -> None:
    for _ in range(round(seconds / 0.02)):
        _send(sim.firmware, roll, pitch, yawrate, thrust)
        sim.run(0.02)


def _in_thread(fn: Callable[[], object], timeout: float) -> object:
    """Run ``fn`` in a daemon thread; fail the test if it does not finish within ``timeout`` s."""
    result: dict[str, object] = {}

    def target() -> None:
        try:
            result["value"] = fn()
        except BaseException as exc:  # re-raised in the test thread
            result["error"] = exc

    th = threading.Thread(target=target, daemon=True)
    th.start()
    th.join(timeout)
    if th.is_alive():
        pytest.fail(f"{getattr(fn, '__name__', fn)} did not finish within {timeout} s")
    if "error" in result:
        raise result["error"]  # type: ignore[misc]
    return result.get("value")


def _wait_until(cond: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.005)


# ---- CRTP codec ----------------------------------------------------------------------------------------


@pytest.mark.timeout(10)
def test_header_matches_cflib_for_every_port_and_channel() -> None:
    for port in range(16):
        for channel in range(4):
            pk = CRTPPacket()
            pk.set_header(port, channel)
            assert crtp.make_header(port, channel) == pk.header == (port << 4) | 0x0C | channel
            datagram = crtp.encode(port, channel, b"\x01\x02")
            assert crtp.decode(datagram) == crtp.CrtpPacket(port, channel, b"\x01\x02")


@pytest.mark.timeout(10)
def test_decode_rejects_malformed_datagrams() -> None:
    for bad, why in (
        (b"", "empty datagram"),
        (bytes(32), "exceeds the CRTP maximum of 31"),
        (b"\x50abc", "lacks the reserved bits"),
        (b"\x03", "lacks the reserved bits"),
    ):
        with pytest.raises(crtp.CrtpError, match=why):
            crtp.decode(bad)
        assert crtp.try_decode(bad) is None
    assert crtp.decode(b"\x0c" + bytes(30)).payload == bytes(30)  # 30 bytes is the maximum
    assert crtp.decode(b"\xff").is_null
    with pytest.raises(crtp.CrtpError, match=r"port must be an integer 0\.\.15, got 16"):
        crtp.encode(16, 0)
    with pytest.raises(crtp.CrtpError, match=r"channel must be an integer 0\.\.3, got 4"):
        crtp.encode(3, 4)
    with pytest.raises(crtp.CrtpError, match="payload is at most 30 bytes, got 31"):
        crtp.encode(3, 0, bytes(31))


@pytest.mark.timeout(10)
def test_rpyt_payload_is_what_cflib_sends() -> None:
    port, channel, payload = _cflib_packet(lambda c: c.send_setpoint(3.0, 4.0, -5.0, 12345))
    assert (port, channel) == (3, 0)
    sp = crtp.decode_rpyt(payload)
    assert (sp.roll, sp.pitch, sp.yawrate, sp.thrust) == (3.0, -4.0, -5.0, 12345)  # cflib negates pitch
    assert crtp.encode_rpyt(3.0, -4.0, -5.0, 12345) == payload
    with pytest.raises(crtp.CrtpError, match="payload must be 14 bytes, got 13"):
        crtp.decode_rpyt(payload[:-1])
    with pytest.raises(crtp.CrtpError, match="non-finite values roll=nan"):
        crtp.decode_rpyt(struct.pack("<fffH", float("nan"), 0.0, 0.0, 0))
    port, channel, payload = _cflib_packet(lambda c: c.send_notify_setpoint_stop(250))
    assert (port, channel) == (7, 1)
    assert crtp.decode_notify_stop(payload) == 250


@pytest.mark.timeout(10)
def test_pack_value_follows_the_firmware_conversions() -> None:
    u32, i16, u8, fp16 = crtp.LOG_TYPES[3], crtp.LOG_TYPES[5], crtp.LOG_TYPES[1], crtp.LOG_TYPES[8]
    assert crtp.pack_value(u32, 0xC0000000) == struct.pack("<I", 0xC0000000)  # bit pattern kept
    assert crtp.pack_value(i16, -1234.9) == struct.pack("<h", -1234)  # truncation toward zero
    assert crtp.pack_value(u8, 258) == b"\x02"  # low byte
    assert struct.unpack("<e", crtp.pack_value(fp16, 1e9))[0] == 65504.0
    assert crtp.pack_u24(0x1234567) == b"\x67\x45\x23"


@pytest.mark.timeout(10)
def test_quaternion_compression_inverts_cflib_decompression() -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        comp = _compress_quaternion(q)
        assert comp == cflib_compress(q)
        back = decompress_quaternion(comp)
        assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 3e-3


# ---- firmware semantics (firmware alone, vehicle held level) --------------------------------------------


@pytest.mark.timeout(10)
def test_boot_state_and_thrust_lock() -> None:
    fw = Firmware()
    _run_fw(fw, 0.05)
    assert not fw.motors_allowed  # supervisor still running its pre-flight transitions
    _run_fw(fw, 0.15)
    assert fw.supervisor_state is SupervisorState.READY_TO_FLY
    _send(fw, 0, 0, 0, 30000)
    _run_fw(fw, 0.02)
    assert fw.thrust_locked and fw.base_thrust == 0 and not fw.motor_commands.any()
    _send(fw, 0, 0, 0, 0)
    assert not fw.thrust_locked
    _send(fw, 0, 0, 0, 30000)
    _run_fw(fw, 0.02)
    assert fw.motor_commands.tolist() == [30000] * 4
    fw.reboot()
    assert fw.thrust_locked


@pytest.mark.timeout(10)
@pytest.mark.parametrize(
    ("sent", "used"), [(999, 0), (1000, 1000), (45000, 45000), (60000, 60000), (60001, 60000), (65535, 60000)]
)
def test_thrust_threshold_and_clamp(sent: int, used: int) -> None:
    fw = _booted_firmware()
    _send(fw, 0, 0, 0, 0)
    _send(fw, 0, 0, 0, sent)
    _run_fw(fw, 0.01)
    assert fw.base_thrust == used
    assert fw.motor_commands.tolist() == [used] * 4


@pytest.mark.timeout(10)
def test_watchdog_levels_out_after_500_ms_and_locks_after_2_s() -> None:
    fw = _booted_firmware()
    _send(fw, 0, 0, 0, 0)
    _send(fw, 10.0, 0, 0, 40000)  # then silence
    _run_fw(fw, 0.45)
    assert fw.supervisor_state is SupervisorState.FLYING
    assert fw.effective_setpoint.roll == 10.0
    _run_fw(fw, 0.15)  # setpoint age 0.6 s
    assert fw.supervisor_state is SupervisorState.WARNING_LEVEL_OUT
    sp = fw.effective_setpoint
    assert (sp.roll, sp.pitch, sp.yaw_rate, sp.thrust) == (0.0, 0.0, 0.0, 40000.0)  # level, thrust kept
    assert fw.attitude_desired[0] == 0.0
    assert fw.motor_commands.mean() == pytest.approx(40000, abs=1)  # (integrators still wound up here)
    _run_fw(fw, 1.2)  # age 1.8 s: still levelling out
    assert fw.supervisor_state is SupervisorState.WARNING_LEVEL_OUT and fw.motor_commands.min() > 0
    _run_fw(fw, 0.4)  # age 2.2 s
    assert fw.is_locked and not fw.motor_commands.any()
    assert fw.supervisor_info & 0x0040
    for _ in range(20):  # locked until reboot, whatever arrives
        _send(fw, 0, 0, 0, 0)
        _send(fw, 0, 0, 0, 40000)
        _run_fw(fw, 0.02)
    assert fw.is_locked and not fw.motor_commands.any() and fw.stats.ignored_while_locked > 0
    fw.reboot()
    _run_fw(fw, 0.2)
    _send(fw, 0, 0, 0, 0)
    _send(fw, 0, 0, 0, 40000)
    _run_fw(fw, 0.02)
    assert fw.motor_commands.tolist() == [40000] * 4


@pytest.mark.timeout(10)
def test_watchdog_does_not_lock_a_vehicle_that_is_not_flying() -> None:
    fw = _booted_firmware()
    for _ in range(10):
        _send(fw, 0, 0, 0, 0)
        _run_fw(fw, 0.02)
    _run_fw(fw, 3.0)  # silence on the ground
    assert not fw.is_locked and fw.supervisor_state is SupervisorState.READY_TO_FLY
    _send(fw, 0, 0, 0, 20000)
    _run_fw(fw, 0.02)
    assert fw.motor_commands.tolist() == [20000] * 4


@pytest.mark.timeout(10)
def test_stop_setpoint_and_notify_setpoint_stop() -> None:
    fw = _booted_firmware()
    _send(fw, 0, 0, 0, 0)
    _send(fw, 0, 0, 0, 30000)
    _run_fw(fw, 0.1)
    assert fw.motor_commands.min() == 30000
    port, channel, payload = _cflib_packet(lambda c: c.send_stop_setpoint())
    assert fw.handle_packet(port, channel, payload)
    _run_fw(fw, CONTROL_DT)
    assert not fw.motor_commands.any() and not fw.is_locked
    for _ in range(60):  # fly on for 1.2 s (the set-back is capped by the time since boot)
        _send(fw, 0, 0, 0, 30000)
        _run_fw(fw, 0.02)
    port, channel, payload = _cflib_packet(lambda c: c.send_notify_setpoint_stop(1000))
    assert fw.handle_packet(port, channel, payload)  # the setpoint now expires in 1 s
    _run_fw(fw, 0.1)
    assert fw.supervisor_state is SupervisorState.WARNING_LEVEL_OUT  # age 1.1 s > 0.5 s at once
    _run_fw(fw, 0.75)
    assert not fw.is_locked
    _run_fw(fw, 0.3)
    assert fw.is_locked


@pytest.mark.timeout(10)
def test_emergency_stop_parameter_locks() -> None:
    fw = _booted_firmware()
    _send(fw, 0, 0, 0, 0)
    _send(fw, 0, 0, 0, 30000)
    _run_fw(fw, 0.05)
    assert fw.motor_commands.min() == 30000
    fw.set_param("stabilizer.stop", 1)
    _run_fw(fw, 0.1)
    assert fw.is_locked and not fw.motor_commands.any()
    with pytest.raises(ConfigError, match=r"parameter 'firmware\.revision0' is read-only"):
        fw.set_param("firmware.revision0", 1)
    with pytest.raises(ConfigError, match="unknown parameter"):
        fw.set_param("no.such", 1)


@pytest.mark.timeout(10)
def test_mixer_signs_follow_the_legacy_power_distribution() -> None:
    fw = _booted_firmware(motor_time_constant=0.0)
    _send(fw, 0, 0, 0, 0)
    _send(fw, 5.0, 0, 0, 30000)  # positive roll asked of a level vehicle
    _run_fw(fw, 0.01)
    m = fw.motor_commands
    # roll right-side down: the left motors (M3 back-left, M4 front-left) push harder
    assert m[2] > m[1] and m[3] > m[0] and m[2] == m[3] and m[0] == m[1]
    _send(fw, 0, 5.0, 0, 30000)  # caller pitch +5 (nose down): the back motors push harder
    _run_fw(fw, 0.01)
    m = fw.motor_commands
    assert m[1] > m[0] and m[2] > m[3]
    assert np.allclose(fw.motor_forces, fw.thrust_map.motor_force(m))  # no lag with tau = 0


@pytest.mark.timeout(10)
def test_rate_mode_parameter_switches_roll_to_rate_commands() -> None:
    fw = _booted_firmware()
    fw.set_param("flightmode.stabModeRoll", 0)
    _send(fw, 0, 0, 0, 0)
    _send(fw, 20.0, 0, 0, 30000)
    _run_fw(fw, CONTROL_DT)
    sp = fw.effective_setpoint
    assert sp.roll_rate == 20.0 and sp.roll == 0.0 and int(sp.mode_roll) == 2


@pytest.mark.timeout(10)
def test_motor_lag_is_first_order() -> None:
    fw = _booted_firmware(motor_time_constant=0.07)
    _send(fw, 0, 0, 0, 0)
    _send(fw, 0, 0, 0, 40000)
    _run_fw(fw, 0.07)
    target = fw.thrust_map.motor_force(40000)
    assert fw.motor_forces[0] == pytest.approx((1 - math.exp(-1.0)) * target, rel=0.05)
    _run_fw(fw, 0.5)
    assert fw.motor_forces[0] == pytest.approx(target, rel=1e-3)


@pytest.mark.timeout(10)
def test_thrust_map_presets() -> None:
    weight = 0.033 * 9.81
    new = ThrustMap(ThrustMapPreset.FW_2025_09)
    assert new.motor_force(65535) == pytest.approx(0.12)
    assert new.raw_command(weight) == pytest.approx(44200, abs=20)  # crazyflie.md: ~44,200 at 33 g
    assert new.raw_command(0.029 * 9.81) == pytest.approx(38800, abs=60)
    old = ThrustMap(ThrustMapPreset.FW_2025_02)
    assert 4 * old.motor_force(65536 - 1) == pytest.approx(0.589, rel=1e-4)
    cal = ThrustMap(ThrustMapPreset.CALIBRATED, hover_command=40000.0, weight=weight)
    assert 4 * cal.motor_force(40000) == pytest.approx(weight)
    assert new.max_force == pytest.approx(0.4394, abs=1e-3)  # the 60000 clamp caps thrust
    with pytest.raises(ConfigError, match="preset = 'fw_1999' is unknown"):
        ThrustMap("fw_1999")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"thrust_map\.hover_command = -1\.0 must be a positive"):
        ThrustMap(ThrustMapPreset.CALIBRATED, hover_command=-1.0, weight=weight)
    with pytest.raises(ConfigError, match="'calibrated' needs hover_command and weight"):
        ThrustMap(ThrustMapPreset.CALIBRATED, hover_command=40000.0)


# ---- physics: signs and hover --------------------------------------------------------------------------


@pytest.mark.timeout(20)
def test_positive_pitch_accelerates_toward_plus_x() -> None:
    sim, hover = _airborne()
    _fly(sim, 1.0, roll=0.0, pitch=5.0, yawrate=0.0, thrust=hover)
    v = sim.vehicle.world_velocity()
    assert v[0] > 0.3 and abs(v[1]) < 0.01
    assert sim.vehicle.attitude_deg()[1] == pytest.approx(5.0, abs=1.0)  # right-handed pitch, nose down


@pytest.mark.timeout(20)
def test_positive_roll_drops_right_side_and_accelerates_toward_minus_y() -> None:
    sim, hover = _airborne()
    _fly(sim, 1.0, roll=5.0, pitch=0.0, yawrate=0.0, thrust=hover)
    v = sim.vehicle.world_velocity()
    assert v[1] < -0.3 and abs(v[0]) < 0.01
    assert sim.vehicle.attitude_deg()[0] == pytest.approx(5.0, abs=1.0)


@pytest.mark.timeout(20)
@pytest.mark.parametrize("psi_dot", [0.5, -0.5])
def test_negated_degrees_yaw_rate_turns_the_nose_left_for_positive_psi_dot(psi_dot: float) -> None:
    sim, hover = _airborne()
    _fly(sim, 1.5, roll=0.0, pitch=0.0, yawrate=-math.degrees(psi_dot), thrust=hover)
    yaw = sim.vehicle.attitude_deg()[2]
    assert math.copysign(1.0, yaw) == math.copysign(1.0, psi_dot)
    assert abs(yaw) > 20.0  # 0.5 rad/s is 28.6 deg/s
    assert sim.vehicle.state[12] == pytest.approx(psi_dot, rel=0.15)  # body yaw rate, rad/s


@pytest.mark.timeout(30)
@pytest.mark.parametrize(
    "config",
    [
        VehicleConfig(thrust_preset=ThrustMapPreset.FW_2025_09),
        VehicleConfig(thrust_preset=ThrustMapPreset.FW_2025_02),
        VehicleConfig(thrust_preset=ThrustMapPreset.CALIBRATED, hover_command=40000.0),
        VehicleConfig(thrust_preset=ThrustMapPreset.FW_2025_09, mass=0.040, params="foerster2015"),
    ],
    ids=["fw_2025_09", "fw_2025_02", "calibrated", "heavier"],
)
def test_hover_command_holds_altitude_for_each_preset(config: VehicleConfig) -> None:
    sim, hover = _airborne(config)
    if config.thrust_preset is ThrustMapPreset.CALIBRATED:
        assert hover == 40000
    z0 = sim.vehicle.state[2]
    _fly(sim, 1.5, 0.0, 0.0, 0.0, hover)
    assert abs(sim.vehicle.state[2] - z0) < 0.02
    assert abs(sim.vehicle.world_velocity()[2]) < 0.02
    sim2, _ = _airborne(config)
    _fly(sim2, 1.5, 0.0, 0.0, 0.0, round(0.95 * hover))  # 5 % less: sinks at ~0.05 g
    assert sim2.vehicle.world_velocity()[2] < -0.4


@pytest.mark.timeout(20)
def test_ground_contact() -> None:
    sim = SimulatedCrazyflie(VehicleConfig(initial_position=(0.2, -0.1, 0.5)))
    sim.run(1.0)  # motors off: falls and lands
    x = sim.vehicle.state
    assert x[2] == 0.0 and np.allclose(x[7:], 0.0) and sim.vehicle.on_ground
    assert x[:2] == pytest.approx([0.2, -0.1])
    hover = round(sim.vehicle.thrust_map.raw_command(sim.vehicle.weight))
    _send(sim.firmware, 0, 0, 0, 0)
    _fly(sim, 0.5, 0.0, 0.0, 0.0, round(0.8 * hover))  # below weight: stays put, level
    assert sim.vehicle.state[2] == 0.0 and sim.vehicle.on_ground
    assert sim.vehicle.attitude_deg()[:2] == pytest.approx((0.0, 0.0), abs=1e-9)
    _fly(sim, 1.0, 0.0, 0.0, 0.0, round(1.2 * hover))
    assert sim.vehicle.state[2] > 0.1 and not sim.vehicle.on_ground


@pytest.mark.timeout(10)
def test_vehicle_config_errors_name_the_field() -> None:
    for kwargs, field in [
        ({"thrust_preset": "bogus"}, "thrust_preset"),
        ({"mass": -0.01}, "mass"),
        ({"motor_time_constant": -1.0}, "motor_time_constant"),
        ({"plant_dt": 0.0015}, "plant.dt"),
        ({"initial_position": (0.0, 0.0, -1.0)}, "initial_position"),
        ({"noise_position": float("nan")}, "noise_position"),
    ]:
        with pytest.raises(ConfigError, match=field):
            VehicleConfig(**kwargs)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="no_such_set"):
        Vehicle(VehicleConfig(params="no_such_set"))
    with pytest.raises(ConfigError, match="unknown vehicle field"):
        VehicleConfig().with_values(colour="red")


@pytest.mark.timeout(10)
def test_estimate_noise_is_seeded_and_off_by_default() -> None:
    clean = Vehicle(VehicleConfig(initial_position=(1.0, 2.0, 0.0)))
    est = clean.estimate()
    assert est.position.tolist() == [1.0, 2.0, 0.0] and est.quaternion.tolist() == [1.0, 0.0, 0.0, 0.0]
    cfg = VehicleConfig(noise_position=0.01, noise_attitude=0.01, noise_seed=3)
    a, b = Vehicle(cfg).estimate(), Vehicle(cfg).estimate()
    assert np.array_equal(a.position, b.position) and np.array_equal(a.quaternion, b.quaternion)
    assert 0 < np.abs(a.position).max() < 0.1 and a.quaternion[0] < 1.0
    other = Vehicle(cfg.with_values(noise_seed=4)).estimate()
    assert not np.array_equal(a.position, other.position)


# ---- server without sockets: the replies cflib waits for -------------------------------------------


@pytest.mark.timeout(10)
def test_server_replies_to_the_connect_sequence() -> None:
    vcf = VirtualCrazyflie(port=0)
    (reply,) = vcf.handle_datagram(crtp.encode(15, 1, b"\x00"))
    assert reply[0] == crtp.make_header(15, 1) and len(reply) == 31 and reply[1:19] == b"Bitcraze Crazyflie"
    assert vcf.handle_datagram(crtp.encode(13, 1, b"\x00")) == [crtp.encode(13, 1, b"\x00\x0a")]
    assert vcf.handle_datagram(crtp.encode(5, 1, b"\x05")) == [crtp.encode(5, 1, b"\x05\x00\x00")]
    (info,) = vcf.handle_datagram(crtp.encode(5, 0, b"\x03"))
    cmd, count, crc, max_blocks, max_ops = struct.unpack("<BHIBB", info[1:])
    assert (cmd, count, crc, max_blocks, max_ops) == (3, len(LOG_VARIABLES), vcf.log_crc, 16, 128)
    (item,) = vcf.handle_datagram(crtp.encode(5, 0, b"\x02\x00\x00"))
    assert item[1:] == b"\x02\x00\x00\x07stateEstimate\x00x\x00"
    assert vcf.handle_datagram(crtp.encode(4, 0, b"\x01")) == [crtp.encode(4, 0, b"\x01\x00")]
    (pinfo,) = vcf.handle_datagram(crtp.encode(2, 0, b"\x03"))
    _, pcount, pcrc = struct.unpack("<BHI", pinfo[1:])
    assert pcount > 0 and pcrc == vcf.param_crc != vcf.log_crc
    (read,) = vcf.handle_datagram(crtp.encode(2, 1, b"\x00\x00"))  # param 0 = stabilizer.controller u8
    assert read[1:] == b"\x00\x00\x00\x01"
    ping = struct.pack("<Bd", 0, 12.5)
    assert vcf.handle_datagram(crtp.encode(15, 0, ping)) == [crtp.encode(15, 0, ping)]
    assert vcf.handle_datagram(b"\xff") == [b"\xff"]
    assert vcf.stats.rejected == 0 and vcf.stats.errors == 0


@pytest.mark.timeout(10)
def test_toc_crc_changes_with_the_toc() -> None:
    entries = [(7, "stateEstimate", "x"), (7, "stateEstimate", "y")]
    base = toc_crc(b"log", entries)
    assert toc_crc(b"log", entries) == base
    assert toc_crc(b"log", entries[:1]) != base
    assert toc_crc(b"log", [(5, "stateEstimate", "x"), entries[1]]) != base
    assert toc_crc(b"param", entries) != base


@pytest.mark.timeout(10)
def test_server_counts_malformed_and_unexpected_datagrams() -> None:
    vcf = VirtualCrazyflie(port=0)
    for bad in (
        b"",
        bytes(40),
        b"\x50abc",
        crtp.encode(3, 0, bytes(13)),
        crtp.encode(5, 1, b"\x06"),
        crtp.encode(2, 1, b"\x00"),
    ):
        assert vcf.handle_datagram(bad) == []
    assert vcf.stats.malformed == 6
    for unexpected in (crtp.encode(8, 0, b"\x01"), crtp.encode(0, 0, b"hi"), crtp.encode(7, 0, b"\x07" + bytes(12))):
        assert vcf.handle_datagram(unexpected) == []
    assert vcf.stats.unexpected == 3
    # an unknown log control command is unexpected but answered with ENOEXEC, as log.c does
    assert vcf.handle_datagram(crtp.encode(5, 1, b"\x09\x01")) == [crtp.encode(5, 1, b"\x09\x01\x08")]
    assert vcf.stats.errors == 0


@pytest.mark.timeout(10)
def test_log_block_errors_match_the_firmware() -> None:
    vcf = VirtualCrazyflie(port=0)

    def control(payload: bytes) -> int:
        (reply,) = vcf.handle_datagram(crtp.encode(5, 1, payload))
        return reply[3]

    assert control(b"\x06\x01" + struct.pack("<BH", 7, 0)) == 0
    assert control(b"\x06\x01" + struct.pack("<BH", 7, 1)) == 17  # EEXIST
    assert control(b"\x07\x02" + struct.pack("<BH", 7, 1)) == 2  # ENOENT: no block 2
    assert control(b"\x06\x03" + struct.pack("<BH", 7, 9999)) == 2  # ENOENT: no variable 9999
    assert control(b"\x06\x04" + struct.pack("<BH", 7, 0) * 7) == 7  # E2BIG: 28 > 26 bytes
    assert control(b"\x03\x01\x01") == 0 and control(b"\x04\x01") == 0 and control(b"\x02\x01") == 0
    assert control(b"\x03\x01\x01") == 2  # deleted


# ---- one link, one pilot; what the peer served cannot make the vehicle do --------------------------------

PEER_A, PEER_B = ("127.0.0.1", 40001), ("127.0.0.1", 40002)
CONNECT = crtp.encode(15, 1, b"\x00")  # what cflib sends first on a new link


def _rpyt(roll: float, pitch: float, yawrate: float, thrust: int) -> bytes:
    return crtp.encode(3, 0, struct.pack("<fffH", roll, pitch, yawrate, thrust))


@pytest.mark.timeout(10)
def test_a_second_peer_is_foreign_until_the_first_is_silent_for_the_link_timeout() -> None:
    clock = _Clock()
    vcf = VirtualCrazyflie(port=0, clock=clock)
    fw = vcf.sim.firmware
    assert LINK_TIMEOUT == 2.0  # the commander watchdog's COMMANDER_WDT_TIMEOUT_SHUTDOWN
    assert vcf.handle_datagram(_rpyt(0, 0, 0, 0), PEER_B) == []  # nobody connected: nobody is served
    assert vcf.stats.foreign == 1 and vcf.stats.setpoints == 0
    (reply,) = vcf.handle_datagram(CONNECT, PEER_A)
    assert reply[1:19] == b"Bitcraze Crazyflie" and vcf.link.owner == PEER_A and vcf.stats.takeovers == 1
    assert vcf.handle_datagram(_rpyt(0, 0, 0, 0), PEER_A) == [] and vcf.stats.setpoints == 1
    # the other socket: its setpoint, parameter write, log reset and connect request are not heard
    before = fw.setpoint.copy()
    assert vcf.handle_datagram(_rpyt(0, 0, 0, 50000), PEER_B) == []
    stab_roll = struct.pack("<H", [p.full_name for p in FIRMWARE_PARAMS].index("flightmode.stabModeRoll"))
    assert vcf.handle_datagram(crtp.encode(2, 2, stab_roll + b"\x00"), PEER_B) == []
    assert vcf.handle_datagram(crtp.encode(5, 1, b"\x05"), PEER_B) == []
    clock.now = 1.0
    assert vcf.handle_datagram(CONNECT, PEER_B) == []
    assert vcf.stats.foreign == 5 and vcf.stats.setpoints == 1 and fw.stats.rpyt_setpoints == 1
    assert fw.setpoint == before and fw.params["flightmode.stabModeRoll"] == 1 and vcf.stats.rejected == 0
    assert vcf.handle_datagram(b"\xff", PEER_B) == [b"\xff"]  # a scan probe is answered, from anyone
    assert vcf.stats.foreign == 5 and vcf.stats.probes == 1
    # A speaks at 1.5 s: B waits again; at 1.5 s + LINK_TIMEOUT the link is free and B connects
    clock.now = 1.5
    assert vcf.handle_datagram(crtp.encode(15, 0, b"ping"), PEER_A) == [crtp.encode(15, 0, b"ping")]
    clock.now = 1.5 + LINK_TIMEOUT - 0.01
    assert vcf.handle_datagram(CONNECT, PEER_B) == [] and vcf.stats.foreign == 6
    clock.now = 1.5 + LINK_TIMEOUT
    (reply,) = vcf.handle_datagram(CONNECT, PEER_B)
    assert reply[1:19] == b"Bitcraze Crazyflie" and vcf.link.owner == PEER_B and vcf.stats.takeovers == 2
    assert vcf.handle_datagram(_rpyt(0, 0, 0, 0), PEER_B) == [] and vcf.stats.setpoints == 2
    assert vcf.handle_datagram(_rpyt(0, 0, 0, 0), PEER_A) == [] and vcf.stats.foreign == 7  # now A is the other
    assert vcf.stats.setpoints == 2 and vcf.stats.errors == 0


@pytest.mark.timeout(10)
def test_non_finite_setpoints_are_rejected_and_counted() -> None:
    vcf = VirtualCrazyflie(port=0)
    fw = vcf.sim.firmware
    assert vcf.handle_datagram(_rpyt(0, 0, 0, 0), PEER_A) == []  # no link yet: foreign
    vcf.handle_datagram(CONNECT, PEER_A)
    assert vcf.handle_datagram(_rpyt(0, 0, 0, 0), PEER_A) == [] and fw.stats.rpyt_setpoints == 1
    before = fw.setpoint.copy()
    nan, inf = float("nan"), float("inf")
    for bad in (_rpyt(nan, 0, 0, 30000), _rpyt(0, -inf, 0, 30000), _rpyt(0, 0, inf, 30000)):
        assert vcf.handle_datagram(bad, PEER_A) == []
    assert vcf.stats.nonfinite_setpoints == 3 and fw.stats.rpyt_setpoints == 1 and fw.setpoint == before
    # generic-commander setpoints (port 7): hover (type 10, <Bffff) and manual (type 11, <BfffHB)
    assert vcf.handle_datagram(crtp.encode(7, 0, struct.pack("<Bffff", 10, 0.1, 0.0, nan, 0.4)), PEER_A) == []
    assert vcf.handle_datagram(crtp.encode(7, 0, struct.pack("<BfffHB", 11, inf, 0, 0, 30000, 1)), PEER_A) == []
    assert vcf.stats.nonfinite_setpoints == 5 and vcf.stats.rejected == 5 and fw.setpoint == before
    with pytest.raises(crtp.NonFiniteSetpoint, match=r"generic setpoint type 10 with non-finite values"):
        fw.handle_packet(7, 0, struct.pack("<Bffff", 10, 0.1, 0.0, nan, 0.4))
    # a finite hover setpoint is still one the virtual Crazyflie does not serve
    assert vcf.handle_datagram(crtp.encode(7, 0, struct.pack("<Bffff", 10, 0.1, 0, 0, 0.4)), PEER_A) == []
    assert vcf.stats.unexpected == 1 and vcf.stats.nonfinite_setpoints == 5 and vcf.stats.errors == 0


@pytest.mark.timeout(10)
def test_out_of_range_and_read_only_parameter_writes_are_rejected_and_counted() -> None:
    vcf = VirtualCrazyflie(port=0)
    fw = vcf.sim.firmware
    ids = {p.full_name: struct.pack("<H", i) for i, p in enumerate(FIRMWARE_PARAMS)}

    def write(name: str, value: bytes) -> list[bytes]:
        return vcf.handle_datagram(crtp.encode(2, 2, ids[name] + value))

    # refused writes: the echo carries the value kept (the project's choice; param_logic.c has no range check)
    nan = struct.pack("<f", float("nan"))
    assert write("pid_rate.roll_kp", nan) == [crtp.encode(2, 2, ids["pid_rate.roll_kp"] + struct.pack("<f", 250.0))]
    assert write("pid_rate.roll_kp", struct.pack("<f", float("-inf")))[0][3:] == struct.pack("<f", 250.0)
    assert write("flightmode.stabModeRoll", b"\x02") == [crtp.encode(2, 2, ids["flightmode.stabModeRoll"] + b"\x01")]
    assert write("stabilizer.controller", b"\x02") == [crtp.encode(2, 2, ids["stabilizer.controller"] + b"\x01")]
    assert write("firmware.revision0", struct.pack("<I", 1)) == []  # read-only: no reply, as param_logic.c
    assert vcf.stats.rejected_params == 5 and vcf.stats.rejected == 5
    assert fw.params["pid_rate.roll_kp"] == 250.0 and fw._ctl.pids["rate_roll"].kp == 250.0
    assert fw.params["flightmode.stabModeRoll"] == 1 and fw.params["stabilizer.controller"] == 1
    assert fw.params["firmware.revision0"] == 0x20260800
    # allowed writes still apply and echo
    assert write("flightmode.stabModeRoll", b"\x00") == [crtp.encode(2, 2, ids["flightmode.stabModeRoll"] + b"\x00")]
    assert write("pid_rate.roll_kp", struct.pack("<f", 200.0))[0][3:] == struct.pack("<f", 200.0)
    assert fw.params["flightmode.stabModeRoll"] == 0 and fw._ctl.pids["rate_roll"].kp == 200.0
    assert vcf.stats.rejected_params == 5
    # set by name (misc channel): EINVAL for a refused value, EACCES for read-only, both counted
    (reply,) = vcf.handle_datagram(crtp.encode(2, 3, b"\x00flightmode\x00stabModeYaw\x00\x08\x07"))
    assert reply[-1] == 22 and fw.params["flightmode.stabModeYaw"] == 0  # EINVAL
    (reply,) = vcf.handle_datagram(crtp.encode(2, 3, b"\x00firmware\x00modified\x00\x08\x01"))
    assert reply[-1] == 13 and fw.params["firmware.modified"] == 0  # EACCES
    assert vcf.stats.rejected_params == 7 and vcf.stats.errors == 0
    with pytest.raises(ParamRejected, match=r"'flightmode\.stabModePitch' = 3 is not one of \[0, 1\]"):
        fw.set_param("flightmode.stabModePitch", 3)
    with pytest.raises(ParamRejected, match=r"'pid_attitude\.yawMaxDelta' must be finite, got inf"):
        fw.set_param("pid_attitude.yawMaxDelta", float("inf"))


# ---- the server on a socket -------------------------------------------------------------------------


class _Clock:
    """A wall clock the test moves by hand: the server's simulation follows it, not the real one."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


@pytest.mark.timeout(20)
def test_scan_probe_stop_and_port_release() -> None:
    clock = _Clock()
    vcf = VirtualCrazyflie(port=0, clock=clock).start()
    port = vcf.port
    try:
        assert port != 0 and vcf.uri == f"udp://127.0.0.1:{port}"
        with pytest.raises(LinkError, match=f"cannot bind UDP 127.0.0.1:{port}"):
            VirtualCrazyflie(port=port).start()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.settimeout(1.0)
            probe.connect(("127.0.0.1", port))
            probe.send(b"\xff")  # cflib UdpDriver.scan_interface's probe
            assert probe.recv(64) == b"\xff"
        t = vcf.snapshot().time
        for k in range(1, 21):  # the clock moves 0.2 s in 10 ms steps: the simulation follows it
            clock.now = k * 0.01
            _wait_until(lambda k=k: vcf.snapshot().time >= t + k * 0.01 - 1e-9, 5.0, f"simulated time {k * 0.01} s")
            assert vcf.snapshot().time <= clock.now + 1e-9  # never ahead of its clock
        assert vcf.snapshot().time - t == pytest.approx(0.2, abs=1e-9)  # runs in (its clock's) real time
        clock.now += 1.0  # a 1 s stall: it catches up 0.1 s, then drops the rest of the time
        _wait_until(lambda: vcf.stats.overruns == 1, 5.0, "the overrun after a stall")
        assert vcf.snapshot().time - t == pytest.approx(0.3, abs=1e-9)
    finally:
        thread = vcf._thread
        vcf.stop()
        assert thread is not None and not thread.is_alive()  # joined within stop's timeout
    assert not vcf.running
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as again:
        again.bind(("127.0.0.1", port))  # released


@pytest.mark.timeout(20)
def test_a_new_socket_connecting_within_the_link_timeout_is_answered_when_the_link_frees() -> None:
    clock = _Clock()
    vcf = VirtualCrazyflie(port=0, clock=clock).start()
    try:
        with (
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as first,
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as second,
        ):
            for sock in (first, second):
                sock.settimeout(5.0)
                sock.connect(("127.0.0.1", vcf.port))
            first.send(CONNECT)
            assert first.recv(64)[1:19] == b"Bitcraze Crazyflie"
            first.send(_rpyt(0, 0, 0, 0))
            second.send(_rpyt(0, 0, 0, 0))  # another socket's setpoint: counted, not applied
            second.send(CONNECT)  # ... and its connect request waits for the first one's silence
            _wait_until(lambda: vcf.stats.foreign == 2, 5.0, "the second socket's datagrams")
            assert vcf.stats.setpoints == 1 and vcf.stats.replies == 1 and vcf.link.owner == first.getsockname()
            clock.now = LINK_TIMEOUT  # the first socket has been silent for the link timeout
            assert second.recv(64)[1:19] == b"Bitcraze Crazyflie"  # answered without being sent again
            assert vcf.link.owner == second.getsockname() and vcf.stats.takeovers == 2
            second.send(_rpyt(0, 0, 0, 0))
            first.send(_rpyt(0, 0, 0, 0))
            _wait_until(lambda: vcf.stats.datagrams == 6, 5.0, "the last two datagrams")
            assert vcf.stats.setpoints == 2 and vcf.stats.foreign == 3 and vcf.stats.errors == 0
    finally:
        vcf.stop()


@pytest.mark.timeout(20)
def test_serve_returns_on_keyboard_interrupt() -> None:
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("SIGINT is delivered to the main thread only")
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # SIGINT may be ignored in background jobs
    interrupted = threading.Event()

    def interrupt() -> None:
        interrupted.set()
        os.kill(os.getpid(), signal.SIGINT)

    timer = threading.Timer(1.0, interrupt)
    try:
        timer.start()
        serve(VehicleConfig(), port=0)
        assert interrupted.is_set()  # it served until the interrupt, and returned after it
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)


# ---- end to end with the real cflib client ---------------------------------------------------------------


@pytest.fixture(scope="module")
def cflib_drivers() -> None:
    import cflib.crtp

    cflib.crtp.init_drivers()


class _Client:
    """A real cflib client, every blocking call guarded by a timeout."""

    def __init__(self, uri: str, cache: str):
        from cflib.crazyflie import Crazyflie
        from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

        self.scf = SyncCrazyflie(uri, cf=Crazyflie(rw_cache=cache))
        self.cf = self.scf.cf

    def connect(self, timeout: float = 10.0) -> None:
        def open_and_wait() -> None:
            self.scf.open_link()
            self.scf.wait_for_params()

        _in_thread(open_and_wait, timeout)

    def log(self, names: list[str], period_ms: int) -> list[tuple[int, dict[str, float]]]:
        from cflib.crazyflie.log import LogConfig

        samples: list[tuple[int, dict[str, float]]] = []
        conf = LogConfig(name=f"block{len(names)}", period_in_ms=period_ms)
        for name in names:
            conf.add_variable(name)
        conf.data_received_cb.add_callback(lambda ts, data, _conf: samples.append((ts, dict(data))))
        self.cf.log.add_config(conf)
        conf.start()
        return samples

    def close(self, timeout: float = 8.0) -> None:
        _in_thread(self.scf.close_link, timeout)


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_cflib_connects_reads_params_logs_and_flies(cflib_drivers: None, tmp_path: object) -> None:
    vcf = VirtualCrazyflie(VehicleConfig(), port=0).start()
    client = _Client(vcf.uri, str(tmp_path))
    try:
        client.connect()
        # cflib never resends over UDP: the connect finished because every request got its reply
        _wait_until(lambda: vcf.stats.replies == vcf.stats.datagrams, 5.0, "a reply to every connect request")
        assert vcf.stats.rejected == 0 and vcf.stats.log_packets == 0
        param = client.cf.param
        assert param.get_value("stabilizer.controller") == "1"
        assert param.get_value("flightmode.stabModeYaw") == "0"
        assert float(param.get_value("pid_rate.roll_kp")) == 250.0
        param.set_value("pid_attitude.yawMaxDelta", 12.5)
        _wait_until(lambda: vcf.sim.firmware.params["pid_attitude.yawMaxDelta"] == 12.5, 5.0, "the param write")
        _wait_until(lambda: param.get_value("pid_attitude.yawMaxDelta") == "12.5", 5.0, "the write echo")

        full = client.log(
            ["stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stateEstimate.vz", "supervisor.info"],
            period_ms=10,
        )
        compact = client.log(
            [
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
            ],
            period_ms=10,
        )  # 22 bytes, 10 variables: cflib needs create + append
        _wait_until(lambda: len(full) >= 40 and len(compact) >= 40, 10.0, "40 log samples at 100 Hz")
        stamps = np.array([ts for ts, _ in full[:40]])
        assert np.median(np.diff(stamps)) == 10  # ms, 24-bit firmware timestamps
        data = compact[-1][1]
        q_xyzw = decompress_quaternion(int(data["stateEstimateZ.quat"]))
        assert np.allclose(q_xyzw, [0.0, 0.0, 0.0, 1.0], atol=3e-3)
        assert full[-1][1]["stateEstimate.z"] == 0.0 and full[-1][1]["supervisor.info"] & 0x0008  # can fly

        hover = vcf.sim.vehicle.thrust_map.raw_command(vcf.sim.vehicle.weight)
        for _ in range(5):
            client.cf.commander.send_setpoint(0, 0, 0, 0)  # unlock
            time.sleep(0.02)
        for _ in range(50):
            client.cf.commander.send_setpoint(0, 0, 0, int(1.2 * hover))
            time.sleep(0.02)
        _wait_until(lambda: full[-1][1]["stateEstimate.z"] > 0.2, 5.0, "the logged altitude to rise")
        assert full[-1][1]["stateEstimate.vz"] > 0.5
        assert compact[-1][1]["stateEstimateZ.z"] > 200  # mm
        snap = vcf.snapshot()
        assert snap.state[2] > 0.2 and not snap.thrust_locked and snap.supervisor_state is SupervisorState.FLYING
        assert vcf.stats.rejected == 0 and vcf.stats.errors == 0 and vcf.stats.setpoints == 55
    finally:
        vcf.stop()
        client.close()  # the link to a stopped server must still close within the timeout
    assert not client.scf.is_link_open()


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_fuzzed_server_keeps_answering_and_cflib_still_connects(cflib_drivers: None, tmp_path: object) -> None:
    vcf = VirtualCrazyflie(VehicleConfig(), port=0).start()
    rng = np.random.default_rng(20260807)
    n = 3000
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fuzz:
            fuzz.connect(("127.0.0.1", vcf.port))
            sent = 0
            for chunk in range(0, n, 150):
                for _ in range(min(150, n - chunk)):
                    length = int(rng.integers(0, 41))
                    data = bytearray(rng.integers(0, 256, size=length, dtype=np.uint8).tobytes())
                    if length and rng.random() < 0.8:  # mostly well-formed headers, to reach the handlers
                        data[0] = crtp.make_header(int(rng.integers(0, 16)), int(rng.integers(0, 4)))
                    fuzz.send(bytes(data))
                    sent += 1
                _wait_until(lambda s=sent: vcf.stats.datagrams >= s, 5.0, "the server to read the datagrams")
            assert vcf.stats.datagrams == n
            assert vcf.stats.rejected > n // 4
            assert vcf.stats.errors == 0
            assert vcf.running
            fuzz.setblocking(False)
            while True:  # drop the replies to the fuzz, then check the server still answers a probe
                try:
                    fuzz.recv(64)
                except BlockingIOError:
                    break
            fuzz.settimeout(1.0)
            fuzz.send(b"\xff")
            deadline = time.monotonic() + 2.0
            got = b""
            while got != b"\xff" and time.monotonic() < deadline:  # log data may still be queued
                got = fuzz.recv(64)
            assert got == b"\xff"
        client = _Client(vcf.uri, str(tmp_path))
        try:
            client.connect()
            samples = client.log(["stateEstimate.z", "pm.vbat"], period_ms=20)
            _wait_until(lambda: len(samples) >= 10, 5.0, "log samples after the fuzz")
            assert 3.0 <= samples[-1][1]["pm.vbat"] <= 4.2
            # ... and flies: unlock, then 1.2x the hover command lifts it
            hover = vcf.sim.vehicle.thrust_map.raw_command(vcf.sim.vehicle.weight)
            for _ in range(5):
                client.cf.commander.send_setpoint(0, 0, 0, 0)
                time.sleep(0.02)
            for _ in range(50):
                client.cf.commander.send_setpoint(0, 0, 0, int(1.2 * hover))
                time.sleep(0.02)
            _wait_until(lambda: samples[-1][1]["stateEstimate.z"] > 0.2, 5.0, "the vehicle to climb after the fuzz")
        finally:
            client.close()
        assert vcf.stats.errors == 0
    finally:
        vcf.stop()


@pytest.mark.timeout(10)
def test_firmware_uses_the_true_attitude_it_is_given() -> None:
    # A vehicle rolled 10 deg with a level setpoint: the controller must command negative roll.
    fw = _booted_firmware(motor_time_constant=0.0)
    _send(fw, 0, 0, 0, 0)
    _send(fw, 0, 0, 0, 30000)
    fw.step((10.0, 0.0, 0.0), LEVEL)
    roll_out = fw.control_output[0]
    assert roll_out < 0
    m = fw.motor_commands
    assert m[0] > m[3]  # right motors push harder to lift the dropped right side
