"""`identify` on calibrations with thrust and attitude steps: the inertia scale and the latency
recovered with the thrust scale and the motor lag, on vehicles whose parameters are known exactly.

Two simulated vehicles fly the calibration (``calibrate`` with :class:`ThrustSteps` and
:class:`AttitudeSteps`, the supervisor guarding it), each through a link with a 5 ms delay each way:

* the virtual Crazyflie (:class:`~crazympc.crazyflie.simlink.SimulatedLink`: its emulated firmware, a
  first-order lag on each rotor force, its rigid body), with a parameter set whose inertia is scaled;
* the project's plant with realism options (:class:`~crazympc.crazyflie.plantlink.PlantLink`: scaled
  mass, inertia and thrust coefficient, a lag on the motor speeds, linear drag, estimate noise).

What identify should find, from the model (:mod:`crazympc.crazyflie.identify`): the thrust scale is
the force per command over the mass relative to the model's, ``k = thrust / mass`` (scales); the
inertia scale is ``J / m`` relative to the model's, ``s = inertia / mass``; the drag it fits with the
model's mass is ``D m0 / m``; the latency is the link's 5 ms one way.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path

import pytest

from crazympc.crazyflie.calibration import AttitudeSteps, ThrustSteps, calibrate
from crazympc.crazyflie.identify import RESOLUTION, identify
from crazympc.crazyflie.plantlink import PlantCrazyflie, PlantLink
from crazympc.crazyflie.simlink import SimulatedLink
from crazympc.errors import ConfigError
from crazympc.sim.realism import CRAZYFLIE_LINEAR_DRAG, PlantRealism
from crazympc.virtual_cf.vehicle import VehicleConfig

pytestmark = pytest.mark.timeout(180)

LATENCY = 0.005  # s, each way
MODEL_MASS = 0.033  # kg, seed_corrected
NOISE = {"noise_position": 0.002, "noise_velocity": 0.005, "noise_attitude": 0.002, "noise_rate": 0.01}


def scaled_inertia_set(folder: Path, scale: float) -> str:
    """A parameter-set TOML: ``seed_corrected`` with its three inertias times ``scale``."""
    data = tomllib.loads((resources.files("crazympc") / "data/params/seed_corrected.toml").read_text())
    lines = [f'name = "inertia_x{scale:g}"', f'description = "seed_corrected, inertia x {scale:g}"']
    for key, q in data.items():
        if isinstance(q, dict):
            value = q["value"] * (scale if key.startswith("inertia") else 1.0)
            lines += [f"[{key}]", f"value = {value!r}", f'unit = "{q["unit"]}"', 'source = "a test vehicle"']
    path = folder / f"inertia_x{scale:g}.toml"
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def _calibration(link: SimulatedLink, log: Path, thrust_steps: bool = True) -> Path:
    calibrate(
        None,
        link=link,
        log_path=log,
        save=False,
        steps=ThrustSteps() if thrust_steps else None,
        attitude_steps=AttitudeSteps(),
    )
    return log


#: (inertia factor, mass factor, motor lag): a light-inertia vehicle with slow motors, a heavier one
#: with a larger inertia and fast motors.
VIRTUAL = [(0.75, 1.0, 0.1), (1.3, 1.15, 0.05)]
VIRTUAL_IDS = ["inertia x0.75, tau 0.1 s", "inertia x1.3, 15% heavier, tau 0.05 s"]


@pytest.mark.parametrize(("inertia", "mass", "tau"), VIRTUAL, ids=VIRTUAL_IDS)
def test_attitude_steps_on_the_virtual_crazyflie_give_the_inertia_scale_and_the_latency(
    tmp_path: Path, inertia: float, mass: float, tau: float
) -> None:
    vehicle = VehicleConfig(
        params=scaled_inertia_set(tmp_path, inertia), mass=MODEL_MASS * mass, motor_time_constant=tau
    )
    log = _calibration(SimulatedLink(vehicle, latency=LATENCY), tmp_path / "cal.jsonl")
    res = identify([log])  # the latency estimated, not given
    est = res.estimates
    assert est["thrust_scale"].value == pytest.approx(1.0 / mass, rel=0.03)
    assert abs(est["motor_time_constant"].value - tau) < 0.010
    assert est["latency"].excited and abs(est["latency"].value - LATENCY) < 0.0015
    s = est["inertia_scale"]
    assert s.excited and s.value == pytest.approx(inertia / mass, rel=0.03) and s.std < RESOLUTION["inertia_scale"]
    assert res.attitude_windows >= 1 and "inertia_scale = " in res.report()
    # the attitude windows time themselves: near the link's 5 ms (measured 5.5 ms on both vehicles)
    assert res.attitude_timing == pytest.approx(LATENCY, abs=0.0015) and "timed at" in res.report()


def test_on_a_noisy_estimate_the_inertia_needs_the_lag_the_thrust_steps_excite(tmp_path: Path) -> None:
    vehicle = VehicleConfig(params=scaled_inertia_set(tmp_path, 0.75), motor_time_constant=0.1, **NOISE)
    stepped = identify([_calibration(SimulatedLink(vehicle, latency=LATENCY), tmp_path / "a.jsonl")])
    s = stepped.estimates["inertia_scale"]
    assert s.excited and abs(s.value - 0.75) < 2 * s.std and s.value == pytest.approx(0.75, rel=0.05)
    # attitude steps alone: the motor lag is not excited, and the inertia, whose response moves with
    # the lag, is not either (it inherits the lag's deviation)
    plain = identify([_calibration(SimulatedLink(vehicle, latency=LATENCY), tmp_path / "b.jsonl", False)])
    assert not plain.estimates["motor_time_constant"].excited
    s = plain.estimates["inertia_scale"]
    assert not s.excited and s.std > RESOLUTION["inertia_scale"] and s.value == s.prior == 1.0


def _plant(**noise: float) -> PlantCrazyflie:
    realism = PlantRealism(
        motor_tau=0.08,
        mass_scale=1.1,
        inertia_scale=1.25,
        thrust_scale=0.95,
        drag=CRAZYFLIE_LINEAR_DRAG,
        seed=3,
        noise_std=(noise.get("p", 0.0), noise.get("v", 0.0), noise.get("a", 0.0), noise.get("w", 0.0)),
    )
    return PlantCrazyflie(realism)


def test_the_plant_with_realism_options_is_identified(tmp_path: Path) -> None:
    log = _calibration(PlantLink(_plant(), latency=LATENCY), tmp_path / "plant.jsonl")
    est = identify([log]).estimates
    assert est["thrust_scale"].value == pytest.approx(0.95 / 1.1, rel=0.03)
    assert abs(est["motor_time_constant"].value - 0.08) < 0.010  # the plant lags the motor speeds
    assert abs(est["latency"].value - LATENCY) < 0.0015
    # the drag with the model's mass: D m0 / m; the attitude steps move the vehicle horizontally too
    assert est["drag_z"].value == pytest.approx(CRAZYFLIE_LINEAR_DRAG[2] / 1.1, abs=0.002)
    assert est["drag_xy"].excited and est["drag_xy"].value == pytest.approx(CRAZYFLIE_LINEAR_DRAG[0] / 1.1, abs=0.003)
    s = est["inertia_scale"]
    assert s.excited and s.value == pytest.approx(1.25 / 1.1, rel=0.03)


def test_on_the_noisy_plant_every_estimate_is_within_two_deviations(tmp_path: Path) -> None:
    vehicle = _plant(p=0.002, v=0.005, a=0.002, w=0.01)
    est = identify([_calibration(PlantLink(vehicle, latency=LATENCY), tmp_path / "plant.jsonl")]).estimates
    truth = {"thrust_scale": 0.95 / 1.1, "motor_time_constant": 0.08, "latency": LATENCY, "inertia_scale": 1.25 / 1.1}
    for name, value in truth.items():
        e = est[name]
        if e.excited:
            assert abs(e.value - value) < 2 * e.std + 1e-3 * value, e.describe()
        else:
            assert e.std > RESOLUTION[name] and e.value == e.prior, e.describe()
    assert est["thrust_scale"].excited and est["motor_time_constant"].excited


def test_attitude_steps_are_validated_and_shaped() -> None:
    with pytest.raises(ConfigError, match=r"amplitude in \(0, 15\] deg"):
        AttitudeSteps(amplitude_deg=20.0)
    with pytest.raises(ConfigError, match="period and duration"):
        AttitudeSteps(duration=-1.0)
    steps = AttitudeSteps(amplitude_deg=5.0, period=0.5, duration=2.0)
    a = math.radians(5.0)
    # a doublet pair per period (+, -, -, +), roll then pitch; nothing outside the manoeuvre
    angles = [steps.angles(t) for t in (0.1, 0.2, 0.3, 0.45, 0.6, 0.8, -0.1, 2.0)]
    assert angles == [(a, 0.0), (-a, 0.0), (-a, 0.0), (a, 0.0), (0.0, a), (0.0, -a), (0.0, 0.0), (0.0, 0.0)]


def test_a_plant_link_refuses_a_plant_latency() -> None:
    with pytest.raises(ConfigError, match="a plant link delays by its own latency"):
        PlantCrazyflie(PlantRealism(motor_tau=0.07, latency=0.01))
