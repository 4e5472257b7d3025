"""The corrected 13-state model: equilibria, kinematics, sign conventions, and each erratum."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from crazympc.dynamics import (
    STATE,
    Dynamics,
    InputModel,
    euler_to_quat,
    hover_state,
    quat_rotation,
    quat_to_euler,
    rotation_matrix,
)
from crazympc.params import available_sets, load_params
from tests.conftest import FLIGHT_SETS

angles = st.floats(-3.0, 3.0)
rates = st.floats(-5.0, 5.0)


def hamilton(a, b):
    """Quaternion product a (x) b, scalar first (written out independently of the package)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def rot_zyx(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Rz @ Ry @ Rx


@pytest.mark.parametrize("name", available_sets())
@pytest.mark.parametrize("inputs", list(InputModel))
def test_hover_is_an_equilibrium(name, inputs):
    dyn = Dynamics(load_params(name), inputs)
    xdot = dyn.xdot(hover_state((0.3, -0.2, 0.5)), dyn.hover_input())
    np.testing.assert_allclose(xdot, 0.0, atol=1e-12)


def test_the_two_input_models_agree(seed_dynamics):
    thrust = Dynamics(seed_dynamics.params, InputModel.MOTOR_THRUST_N)
    x = hover_state((0, 0, 0.5))
    x[STATE.w] = (0.3, -0.2, 0.1)
    omega = np.array([15.0, 16.0, 17.0, 14.0])
    f = seed_dynamics.params.thrust_coefficient * omega**2
    np.testing.assert_allclose(seed_dynamics.xdot(x, omega), thrust.xdot(x, f), atol=1e-12)


def test_f_maps_13_states_and_4_inputs_to_13_derivatives(seed_dynamics):
    # Erratum 4: F : R^13 x R^4 -> R^13.
    f = seed_dynamics.f
    assert (f.size1_in(0), f.size1_in(1), f.size1_out(0)) == (13, 4, 13)
    assert f.name_in() == ["x", "u"]


@settings(max_examples=50, deadline=None)
@given(angles, angles, angles, rates, rates, rates)
def test_quaternion_rows_are_half_q_times_omega(seed_dynamics, r, p, y, wx, wy, wz):
    # Erratum 3: all four rows of q_dot = 1/2 q (x) (0, w), including q3_dot (= qy_dot) that the seed omits.
    x = hover_state()
    q = euler_to_quat(r, p, y)
    x[STATE.q] = q
    x[STATE.w] = (wx, wy, wz)
    qdot = seed_dynamics.xdot(x, seed_dynamics.hover_input())[STATE.q]
    np.testing.assert_allclose(qdot, 0.5 * hamilton(q, [0.0, wx, wy, wz]), atol=1e-12)
    qw, qx, _, qz = q
    assert qdot[2] == pytest.approx(0.5 * (qw * wy + qz * wx - qx * wz), abs=1e-12)


@settings(max_examples=50, deadline=None)
@given(angles, st.floats(-1.5, 1.5), angles)
def test_numeric_rotation_matrix_is_the_models_symbolic_one(r, p, y):
    q = euler_to_quat(r, p, y)
    np.testing.assert_allclose(rotation_matrix(q), np.array(ca.DM(quat_rotation(ca.DM(q)))), atol=1e-14)


@settings(max_examples=50, deadline=None)
@given(angles, st.floats(-1.5, 1.5), angles)
def test_rotation_matrix_is_zyx_euler(r, p, y):
    np.testing.assert_allclose(rotation_matrix(euler_to_quat(r, p, y)), rot_zyx(r, p, y), atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
def test_euler_round_trip(r, p, y):
    np.testing.assert_allclose(quat_to_euler(euler_to_quat(r, p, y)), (r, p, y), atol=1e-9)


def test_euler_sign_conventions():
    nose, right = np.array([1.0, 0, 0]), np.array([0, -1.0, 0])
    assert (rotation_matrix(euler_to_quat(0, 0.2, 0)) @ nose)[2] < 0  # positive pitch: nose down
    assert (rotation_matrix(euler_to_quat(0.2, 0, 0)) @ right)[2] < 0  # positive roll: right side drops
    assert (rotation_matrix(euler_to_quat(0, 0, 0.2)) @ nose)[1] > 0  # positive yaw: nose turns left


def test_position_rate_is_world_frame_velocity(seed_dynamics):
    x = hover_state()
    q = euler_to_quat(0.1, 0.4, -0.7)
    x[STATE.q] = q
    x[STATE.v] = (1.0, 0.5, -0.2)
    p_dot = seed_dynamics.xdot(x, seed_dynamics.hover_input())[STATE.p]
    np.testing.assert_allclose(p_dot, rot_zyx(0.1, 0.4, -0.7) @ [1.0, 0.5, -0.2], atol=1e-12)


def test_nose_down_with_excess_thrust_accelerates_forward(seed_dynamics):
    x = hover_state()
    x[STATE.q] = euler_to_quat(0, 0.2, 0)
    v_dot = seed_dynamics.xdot(x, 1.2 * seed_dynamics.hover_input())[STATE.v]
    a_world = rotation_matrix(x[STATE.q]) @ v_dot
    assert a_world[0] > 0.5 and a_world[2] > 0


def _rate_accel(dyn, delta):
    u = dyn.hover_input() + np.asarray(delta, dtype=float)
    return dyn.xdot(hover_state(), u)[STATE.w]


def test_front_motor_speed_up_pitches_nose_up(seed_dynamics):
    # M1 front-right, M4 front-left. Nose up = rotation about -y.
    wdot = _rate_accel(seed_dynamics, [0.5, 0, 0, 0.5])
    assert wdot[1] < 0
    assert abs(wdot[0]) < 1e-9 and abs(wdot[2]) < 1e-9 * abs(wdot[1]) + 1e-6


def test_right_motor_speed_up_rolls_right_side_up(seed_dynamics):
    # M1 front-right, M2 back-right; right side up = negative roll (rotation about -x).
    wdot = _rate_accel(seed_dynamics, [0.5, 0.5, 0, 0])
    assert wdot[0] < 0 and abs(wdot[1]) < 1e-9


def test_cw_motor_speed_up_yaws_nose_left(seed_dynamics):
    # M2 and M4 spin clockwise; their drag twists the body counter-clockwise (positive yaw).
    wdot = _rate_accel(seed_dynamics, [0, 0.5, 0, 0.5])
    assert wdot[2] > 0 and abs(wdot[0]) < 1e-9 and abs(wdot[1]) < 1e-9


def test_roll_torque_uses_the_32_mm_moment_arm(seed_dynamics):
    # Erratum 1: a 1 krpm differential on the left motors gives tau_x = l * Ct * ((O+1)^2 - O^2) * 2.
    p = seed_dynamics.params
    O = p.hover_motor_speed
    expected = 0.0325 * p.thrust_coefficient * 2 * ((O + 1) ** 2 - O**2) / p.inertia_xx
    assert _rate_accel(seed_dynamics, [0, 0, 1, 1])[0] == pytest.approx(expected, rel=1e-9)
    printed = Dynamics(load_params("seed_as_printed"))
    assert _rate_accel(printed, [0, 0, 1, 1])[0] == pytest.approx(expected * 3.275e-4 / 0.0325, rel=1e-9)


@pytest.mark.parametrize("name", FLIGHT_SETS)
def test_gyroscopic_terms_have_the_euler_equation_inertias(name):
    # Errata 5 and 6: wx_dot = (Iyy - Izz)/Ixx wy wz, wy_dot = (Izz - Ixx)/Iyy wz wx, wz_dot = (Ixx - Iyy)/Izz wx wy.
    dyn = Dynamics(load_params(name))
    p = dyn.params
    Ixx, Iyy, Izz = p.inertia_xx, p.inertia_yy, p.inertia_zz
    x = hover_state()
    w = np.array([0.7, -1.1, 1.9])
    x[STATE.w] = w
    wdot = dyn.xdot(x, dyn.hover_input())[STATE.w]
    expected = [(Iyy - Izz) / Ixx * w[1] * w[2], (Izz - Ixx) / Iyy * w[2] * w[0], (Ixx - Iyy) / Izz * w[0] * w[1]]
    np.testing.assert_allclose(wdot, expected, rtol=1e-10, atol=1e-14)


def test_foerster_inertias_distinguish_the_seeds_printed_gyroscopic_term():
    # The seed prints (Ixx/Ixx - Izz/Ixx) wy wz; it equals (Iyy - Izz)/Ixx only when Ixx = Iyy.
    p = load_params("foerster2015")
    assert (p.inertia_yy - p.inertia_zz) / p.inertia_xx != pytest.approx(1 - p.inertia_zz / p.inertia_xx, rel=1e-3)


def test_pitch_torque_pattern_and_yaw_uses_the_drag_coefficient(seed_dynamics):
    # Errata 6 and 7: wy_dot = -(Ct l/Iyy)(O1^2 - O2^2 - O3^2 + O4^2); wz_dot = -(Cd/Izz)(O1^2 - O2^2 + O3^2 - O4^2).
    p = seed_dynamics.params
    omega = np.array([16.0, 15.0, 17.5, 14.5])
    sq = omega**2
    wdot = seed_dynamics.xdot(hover_state(), omega)[STATE.w]
    ct, l = p.thrust_coefficient, p.arm_length
    assert wdot[0] == pytest.approx(-(ct * l / p.inertia_xx) * (sq[0] + sq[1] - sq[2] - sq[3]), rel=1e-10)
    assert wdot[1] == pytest.approx(-(ct * l / p.inertia_yy) * (sq[0] - sq[1] - sq[2] + sq[3]), rel=1e-10)
    assert wdot[2] == pytest.approx(-(p.torque_coefficient / p.inertia_zz) * (sq[0] - sq[1] + sq[2] - sq[3]), rel=1e-10)
    assert wdot[2] != pytest.approx(-(ct * l / p.inertia_zz) * (sq[0] - sq[1] + sq[2] - sq[3]), rel=1e-2)


def test_motor_speed_bound_is_22_krpm_and_binds_above_hover(seed_dynamics):
    # Erratum 8: 0 <= O_i <= 22 krpm; hover (15.78 krpm) is inside, so the bound can bind.
    assert seed_dynamics.u_max.tolist() == [22.0] * 4
    assert seed_dynamics.input_unit == "krpm"
    assert (seed_dynamics.hover_input() < seed_dynamics.u_max).all()
