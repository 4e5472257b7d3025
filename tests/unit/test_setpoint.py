"""RpytSetpoint conversion: thrust maps and their inverse, the signs of send_setpoint, the plan's yaw rate.

Sign facts (crazyflie.md, cflib 0.1.34 ``commander.py``, firmware ``crtp_commander_rpyt.c``) are checked
twice: against the project's dynamics (the acceleration a commanded attitude produces) and through
cflib's own Commander encoding into the virtual Crazyflie's firmware emulation and physics.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from cflib.crazyflie.commander import Commander
from hypothesis import given, settings
from hypothesis import strategies as st

from crazympc.dynamics import STATE, Dynamics, InputModel, euler_to_quat, hover_state, quat_to_euler, rotation_matrix
from crazympc.errors import ConfigError
from crazympc.params import load_params
from crazympc.setpoint import (
    THRUST_COMMAND_MAX,
    THRUST_COMMAND_MIN,
    RpytSetpoint,
    SetpointOptions,
    ThrustMap,
    ThrustMapPreset,
    euler_rates,
    inputs_for_thrust,
    plan_to_setpoint,
    sample_inputs,
    sample_states,
    setpoint_attitude,
    setpoint_yaw_rate,
    total_thrust,
)
from crazympc.virtual_cf.vehicle import SimulatedCrazyflie, VehicleConfig

pytestmark = pytest.mark.timeout(60)  # every test here has an outer timeout

DYN = Dynamics(load_params("seed_corrected"))
MAPS = [
    ThrustMap(ThrustMapPreset.FW_2025_09),
    ThrustMap(ThrustMapPreset.FW_2025_02),
    ThrustMap.calibrated(42360.0, 0.033),
]


# ---- thrust maps --------------------------------------------------------------------------------


def test_presets_match_the_firmware_numbers() -> None:
    fw09, fw02, cal = MAPS
    # crazyflie.md: hover about 38,800 at 29 g and 44,200 at 33 g with fw >= 2025.09
    assert fw09.hover_command_for(0.029) == pytest.approx(38800, rel=0.01)
    assert fw09.hover_command_for(0.033) == pytest.approx(44200, rel=0.01)
    assert fw09.force(65535 * 60000 / 65535) == pytest.approx(4 * 0.12 * 60000 / 65535)
    assert fw09.max_force == pytest.approx(0.44, abs=0.002)  # thrust-to-weight 1.36 at 33 g
    assert fw02.force(32768) == pytest.approx(0.589 / 2)
    assert cal.command(0.033 * 9.81) == 42360  # the calibrated hover command holds the model's weight
    assert cal.force(42360) == pytest.approx(0.033 * 9.81)


@pytest.mark.parametrize("tmap", MAPS, ids=lambda m: m.preset.value)
def test_command_clamps_like_the_firmware(tmap: ThrustMap) -> None:
    assert tmap.command(0.0) == 0 and tmap.command(-1.0) == 0  # 0 stays 0
    assert tmap.command(1e-9) == THRUST_COMMAND_MIN  # any positive force is at least 1000
    assert tmap.command(10.0) == THRUST_COMMAND_MAX
    assert tmap.force(999) == 0.0  # the firmware treats < 1000 as 0
    assert tmap.force(65535) == tmap.force(60000)  # and clamps at 60000
    with pytest.raises(ConfigError, match="thrust force must be finite, got nan"):
        tmap.command(math.nan)
    with pytest.raises(ConfigError, match=r"0\.\.65535"):
        tmap.force(70000)


@settings(max_examples=300, deadline=None)
@given(
    preset=st.sampled_from(list(ThrustMapPreset)),
    command=st.integers(THRUST_COMMAND_MIN, THRUST_COMMAND_MAX),
    hover=st.floats(20000, 58000),
    mass=st.floats(0.02, 0.05),
)
def test_round_trip_command_force_command(preset: ThrustMapPreset, command: int, hover: float, mass: float) -> None:
    tmap = ThrustMap.calibrated(hover, mass) if preset is ThrustMapPreset.CALIBRATED else ThrustMap(preset)
    assert tmap.command(tmap.force(command)) == command


@settings(max_examples=300, deadline=None)
@given(preset=st.sampled_from(list(ThrustMapPreset)), force=st.floats(0.01, 0.4))
def test_round_trip_force_command_force_within_one_command(preset: ThrustMapPreset, force: float) -> None:
    tmap = ThrustMap.calibrated(44000, 0.033) if preset is ThrustMapPreset.CALIBRATED else ThrustMap(preset)
    cmd = tmap.command(force)
    if THRUST_COMMAND_MIN < cmd < THRUST_COMMAND_MAX:
        assert abs(tmap.force(cmd) - force) <= 0.5 * tmap.newtons_per_command + 1e-12


# The numbers of the two maps this one replaced (setpoint.ThrustMap: total force per base command;
# the firmware emulation's ThrustMap: force per motor command), evaluated before they were merged.
_OLD = {
    "fw_2025_09": (
        [0.0, 6826.5625, 44199.2615625, 68265.625],
        [
            0.0,
            0.0,
            0.0073243305104142824,
            0.09041886015106432,
            0.3237354085603113,
            0.43945983062485694,
            0.43945983062485694,
            0.43945983062485694,
        ],
        [
            0.0,
            0.001829251544975967,
            0.0018310826276035706,
            0.02260471503776608,
            0.08093385214007782,
            0.10986495765621423,
            0.10986678873884184,
            0.12,
        ],
        0.43945983062485694,
    ),
    "fw_2025_02": (
        [0.0, 5563.32767402377, 36020.3213582343, 55633.27674023769],
        [
            0.0,
            0.0,
            0.0089874267578125,
            0.11094978332519531,
            0.3972442626953125,
            0.53924560546875,
            0.53924560546875,
            0.53924560546875,
        ],
        [
            0.0,
            0.0022446098327636717,
            0.002246856689453125,
            0.027737445831298828,
            0.09931106567382812,
            0.1348114013671875,
            0.13481364822387695,
            0.14724775314331054,
        ],
        0.53924560546875,
    ),
    "calibrated": (
        [0.0, 6542.489111296451, 42360.0, 65424.8911129645],
        [
            0.0,
            0.0,
            0.007642351274787537,
            0.09434482648725213,
            0.3377919263456091,
            0.4585410764872522,
            0.4585410764872522,
            0.4585410764872522,
        ],
        [
            0.0,
            0.0019086772308781871,
            0.0019105878186968842,
            0.023586206621813034,
            0.08444798158640228,
            0.11463526912181304,
            0.11463717970963175,
            0.1252103726983003,
        ],
        0.4585410764872522,
    ),
}


@pytest.mark.parametrize("tmap", MAPS, ids=lambda m: m.preset.value)
def test_one_map_gives_both_old_maps_numbers_bit_for_bit(tmap: ThrustMap) -> None:
    raw, total, per_motor, max_force = _OLD[tmap.preset.value]
    forces = [0.0, 0.05, 0.033 * 9.81, 0.5]
    commands = [0, 999, 1000, 12345, 44200, 60000, 60001, 65535]
    assert [tmap.raw_command(f) for f in forces] == raw
    assert [tmap.force(c) for c in commands] == total
    assert tmap.motor_force(np.array(commands, dtype=float)).tolist() == per_motor
    assert tmap.max_force == max_force


def test_the_calibrated_map_from_a_mass_is_the_one_from_its_weight() -> None:
    by_mass = ThrustMap.calibrated(40000.0, 0.040, 9.80665)
    by_weight = ThrustMap(ThrustMapPreset.CALIBRATED, hover_command=40000.0, weight=0.040 * 9.80665)
    assert by_mass == by_weight and by_mass.newtons_per_command == 9.80665e-06
    assert by_mass.describe() == f"calibrated (hover command 40000 for {0.040 * 9.80665:g} N)"
    with pytest.raises(ConfigError, match=r"thrust_map\.mass = -0\.1 must be a positive"):
        ThrustMap.calibrated(40000.0, -0.1)


def test_bad_thrust_maps_and_setpoints_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="preset = 'fw_1999' is unknown"):
        ThrustMap("fw_1999")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"'calibrated' needs hover_command and weight \(run `crazympc calibrate`"):
        ThrustMap(ThrustMapPreset.CALIBRATED)
    with pytest.raises(ConfigError, match=r"thrust_map\.hover_command = 62000 must be in \[1000, 60000\]"):
        ThrustMap.calibrated(62000, 0.033)  # above the 60000 clamp: could never hover
    with pytest.raises(ConfigError, match=r"thrust_map\.thrust_max = -0\.1 must be a positive finite number"):
        ThrustMap(thrust_max=-0.1)
    with pytest.raises(ConfigError, match=r"setpoint thrust must be an integer 0\.\.65535, got 70000"):
        RpytSetpoint(0.0, 0.0, 0.0, 70000)
    with pytest.raises(ConfigError, match="setpoint pitch_deg must be finite, got nan"):
        RpytSetpoint(0.0, math.nan, 0.0, 1000)
    with pytest.raises(ConfigError, match=r"setpoint\.max_tilt_deg = 95 must be below 90"):
        SetpointOptions(max_tilt_deg=95)


# ---- signs ----------------------------------------------------------------------------------------


def _world_acceleration(sp: RpytSetpoint, tmap: ThrustMap) -> np.ndarray:
    """World acceleration at rest of the attitude and thrust a setpoint asks for, with the project's model."""
    x = hover_state((0.0, 0.0, 0.5))
    x[STATE.q] = setpoint_attitude(sp)
    u = inputs_for_thrust(tmap.force(sp.thrust), DYN)
    v_dot = DYN.xdot(x, u)[STATE.v]  # body frame, v = w = 0
    return rotation_matrix(x[STATE.q]) @ v_dot


def test_nose_down_pitch_accelerates_plus_x_and_positive_roll_minus_y() -> None:
    tmap = MAPS[0]
    hover = tmap.command(DYN.params.mass * DYN.params.gravity / math.cos(math.radians(10)))
    a = _world_acceleration(RpytSetpoint(0.0, 10.0, 0.0, hover), tmap)
    assert a[0] > 1.0 and abs(a[1]) < 1e-9 and abs(a[2]) < 0.02
    a = _world_acceleration(RpytSetpoint(10.0, 0.0, 0.0, hover), tmap)
    assert a[1] < -1.0 and abs(a[0]) < 1e-9


def test_plan_attitude_comes_out_with_the_callers_signs() -> None:
    # a plan tilted nose down 8 deg and rolled 5 deg (right side down), yawing CCW at 0.3 rad/s
    N, h = 20, 0.05
    x = np.tile(hover_state((0.0, 0.0, 0.5)), (N + 1, 1))
    x[:, STATE.q] = euler_to_quat(math.radians(5), math.radians(8), 0.0)
    x[:, 12] = 0.3
    u = np.full((N, 4), DYN.params.hover_motor_speed)
    ps = plan_to_setpoint(x, u, h, DYN, MAPS[0])
    sp = ps.setpoint
    assert sp.roll_deg == pytest.approx(5.0) and sp.pitch_deg == pytest.approx(8.0)
    # psi_dot = (sin(phi) wy + cos(phi) wz) / cos(theta) > 0 (CCW): cflib's argument is its negative
    assert ps.psi_dot == pytest.approx(math.cos(math.radians(5)) * 0.3 / math.cos(math.radians(8)))
    assert sp.yawrate_deg_s == pytest.approx(-math.degrees(ps.psi_dot))
    assert setpoint_yaw_rate(sp) == pytest.approx(ps.psi_dot)
    assert sp.thrust == MAPS[0].command(DYN.params.mass * DYN.params.gravity)


def test_yaw_rate_comes_from_the_plan_not_from_the_measured_state() -> None:
    N, h = 20, 0.05
    x = np.tile(hover_state((0.0, 0.0, 0.5)), (N + 1, 1))
    x[0, 12] = 1.0  # the measured (node 0) yaw rate
    x[1:, 12] = -0.2  # what the plan wants from the look-ahead on
    u = np.full((N, 4), DYN.params.hover_motor_speed)
    sp = plan_to_setpoint(x, u, h, DYN, MAPS[0], SetpointOptions(attitude_lookahead_s=0.1)).setpoint
    assert sp.yawrate_deg_s == pytest.approx(math.degrees(0.2))


def test_look_ahead_interpolates_the_plan() -> None:
    N, h = 20, 0.05
    x = np.tile(hover_state(), (N + 1, 1))
    for k in range(N + 1):
        x[k, STATE.q] = euler_to_quat(0.0, math.radians(k), 0.0)  # pitch grows 1 deg per node
    u = np.tile(np.arange(N, dtype=float)[:, None] + 10.0, (1, 4))
    assert math.degrees(quat_to_euler(sample_states(x, h, 0.125)[STATE.q])[1]) == pytest.approx(2.5, abs=1e-3)
    assert sample_inputs(u, h, 0.125)[0] == 12.0 and sample_inputs(u, h, 5.0)[0] == 10.0 + N - 1
    sp = plan_to_setpoint(x, u, h, DYN, MAPS[0], SetpointOptions(attitude_lookahead_s=0.2), t=0.05).setpoint
    assert sp.pitch_deg == pytest.approx(5.0, abs=1e-3)  # node (0.05 + 0.2) / h = 5
    opts = SetpointOptions(attitude_lookahead_s=None, max_tilt_deg=3.0, thrust_window_s=0.0)
    ps = plan_to_setpoint(x, u, h, DYN, MAPS[0], opts, t=0.1)
    assert ps.setpoint.pitch_deg == 3.0  # one node ahead = 3 deg, at the clip
    assert ps.total_force == pytest.approx(total_thrust(u[2], DYN))  # the input at t = 0.1 s
    ps = plan_to_setpoint(x, u, h, DYN, MAPS[0], SetpointOptions(thrust_window_s=0.1), t=0.1)
    assert ps.total_force == pytest.approx((total_thrust(u[2], DYN) + total_thrust(u[3], DYN)) / 2)


def test_euler_rates_of_a_pure_body_yaw_rate_at_zero_tilt() -> None:
    q = euler_to_quat(0.0, 0.0, 1.0)
    assert euler_rates(q, np.array([0.0, 0.0, 0.4])) == pytest.approx((0.0, 0.0, 0.4))
    assert euler_rates(euler_to_quat(0.3, 0.0, 0.0), np.array([0.0, 0.5, 0.0]))[2] == pytest.approx(math.sin(0.3) * 0.5)


def test_total_thrust_for_both_input_models() -> None:
    omega = np.array([15.0, 16.0, 15.5, 14.0])
    assert total_thrust(omega, DYN) == pytest.approx(DYN.params.thrust_coefficient * float(np.sum(omega**2)))
    dyn_n = Dynamics(load_params("seed_corrected"), InputModel.MOTOR_THRUST_N)
    assert total_thrust(np.array([0.08, 0.09, 0.1, 0.0]), dyn_n) == pytest.approx(0.27)
    assert total_thrust(inputs_for_thrust(0.3, DYN), DYN) == pytest.approx(0.3)


def test_a_bad_plan_is_never_sent() -> None:
    x = np.tile(hover_state(), (21, 1))
    x[3, 4] = math.nan
    with pytest.raises(ConfigError, match="not finite"):
        plan_to_setpoint(x, np.full((20, 4), 15.0), 0.05, DYN, MAPS[0], SetpointOptions(attitude_lookahead_s=0.15))
    with pytest.raises(ConfigError, match=r"states \(N\+1, 13\)"):
        plan_to_setpoint(x[:5], np.full((20, 4), 15.0), 0.05, DYN, MAPS[0])


def test_an_augmented_plan_is_converted_from_its_vehicle_states_and_its_motor_commands() -> None:
    """Motor and disturbance states after the 13 (an offset-free, lag-aware model's plan): the setpoint
    is the 13-state plan's, its thrust from the commands; the lagged motor states are not read."""
    x = np.tile(hover_state((0.0, 0.0, 0.5)), (21, 1))
    x[:, STATE.q] = euler_to_quat(0.1, -0.05, 0.3)
    x[:, STATE.w] = (0.2, -0.1, 0.4)
    u = np.full((20, 4), 15.0)
    u[0] = 16.0
    extra = np.hstack([np.full((21, 4), 3.0), np.tile([0.1, -0.2, -1.5], (21, 1))])  # motors far from u
    plain = plan_to_setpoint(x, u, 0.05, DYN, MAPS[0])
    augmented = plan_to_setpoint(np.hstack([x, extra]), u, 0.05, DYN, MAPS[0])
    assert augmented.setpoint == plain.setpoint and augmented.total_force == plain.total_force
    assert np.array_equal(augmented.attitude_state, plain.attitude_state) and augmented.attitude_state.shape == (13,)
    with pytest.raises(ConfigError, match=r"states \(N\+1, 13\)"):
        plan_to_setpoint(x[:, :12], u, 0.05, DYN, MAPS[0])


# ---- the signs through cflib's encoding into the virtual Crazyflie ----------------------------------


class _Capture:
    def __init__(self) -> None:
        self.packets: list[object] = []

    def send_packet(self, pk: object, *args: object, **kwargs: object) -> None:
        self.packets.append(pk)


def _fly_setpoint(sp: RpytSetpoint, seconds: float) -> SimulatedCrazyflie:
    """Hold the vehicle at 1 m, spin up at hover, then send ``sp`` through cflib's Commander for ``seconds``."""
    sim = SimulatedCrazyflie(VehicleConfig(initial_position=(0.0, 0.0, 1.0), motor_time_constant=0.0))
    cap = _Capture()
    commander = Commander(cap)

    def send(s: RpytSetpoint) -> None:
        commander.send_setpoint(*s.cflib_args())
        pk = cap.packets.pop()
        assert sim.firmware.handle_packet(pk.port, pk.channel, bytes(pk.data))  # type: ignore[attr-defined]

    hover = sim.vehicle.thrust_map.raw_command(sim.vehicle.weight)
    send(RpytSetpoint.zero())
    sim.run(0.2, hold=True)
    send(RpytSetpoint(0.0, 0.0, 0.0, round(hover)))
    sim.run(0.3, hold=True)
    for _ in range(round(seconds / 0.02)):
        send(sp)
        sim.run(0.02)
    return sim


@pytest.mark.timeout(60)
def test_signs_through_cflib_and_the_virtual_firmware() -> None:
    tmap = MAPS[0]
    hover = round(tmap.command(0.033 * 9.81 / math.cos(math.radians(8))))
    sim = _fly_setpoint(RpytSetpoint(0.0, 8.0, 0.0, hover), 0.6)  # pitch +8: nose down
    v = sim.vehicle.world_velocity()
    assert sim.vehicle.attitude_deg()[1] > 5.0 and v[0] > 0.2 and abs(v[1]) < 0.05
    sim = _fly_setpoint(RpytSetpoint(8.0, 0.0, 0.0, hover), 0.6)  # roll +8: right side down
    v = sim.vehicle.world_velocity()
    assert sim.vehicle.attitude_deg()[0] > 5.0 and v[1] < -0.2 and abs(v[0]) < 0.05
    psi_dot = 0.5  # CCW
    sim = _fly_setpoint(RpytSetpoint(0.0, 0.0, -math.degrees(psi_dot), round(tmap.command(0.033 * 9.81))), 1.0)
    yaw = math.radians(sim.vehicle.attitude_deg()[2])
    assert yaw > 0.25 and sim.vehicle.state[12] > 0.3  # the nose turned left


@pytest.mark.parametrize("model", list(InputModel))
def test_the_plan_s_mean_thrust_is_the_time_average_of_each_input_s_total_force(model) -> None:
    from crazympc.setpoint import mean_thrust, total_thrust

    dyn = Dynamics(load_params("seed_corrected"), model)
    rng = np.random.default_rng(11)
    hi = 25.0 if model is InputModel.MOTOR_SPEED_KRPM else 0.2
    u = rng.uniform(-0.1 * hi, hi, size=(20, 4))  # negative inputs count as no force
    h, t, window = 0.05, 0.12, 0.2
    forces = [total_thrust(uk, dyn) for uk in u]
    # [0.12, 0.32]: 0.03 s of node 2, 0.05 s each of nodes 3-5, 0.02 s of node 6
    want = (0.03 * forces[2] + 0.05 * (forces[3] + forces[4] + forces[5]) + 0.02 * forces[6]) / window
    assert mean_thrust(u, h, t, window, dyn) == pytest.approx(want, rel=1e-12)
    beyond = mean_thrust(u, h, 20 * h + 1.0, window, dyn)  # after the plan: its last input continues
    assert beyond == pytest.approx(forces[-1], rel=1e-12)
