"""The round trip identify -> vehicle profile -> fly, simulate and the robustness sweep.

A vehicle with known parameters (the project's plant with realism options behind the emulated firmware,
:class:`~crazympc.crazyflie.plantlink.PlantLink`) flies a calibration with thrust and attitude steps;
``identify`` writes its profile; ``simulate --vehicle`` and ``robustness --vehicle`` build their plant
from it (:func:`crazympc.crazyflie.profile.plant_overrides`), which must be the vehicle that flew, and
``fly`` flies the vehicle with it.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from crazympc.cli import app
from crazympc.cli.run import vehicle_config
from crazympc.config import Method, Preset, load_config
from crazympc.crazyflie.calibration import AttitudeSteps, ThrustSteps, calibrate
from crazympc.crazyflie.commands import identify_command
from crazympc.crazyflie.flight import FlightOptions, fly
from crazympc.crazyflie.plantlink import PlantCrazyflie, PlantLink
from crazympc.crazyflie.profile import VehicleProfile, find_profile, plant_overrides
from crazympc.errors import ConfigError
from crazympc.experiments.robustness import draw_trials, run_sweep
from crazympc.flight_options import SupervisorConfig
from crazympc.params import load_params
from crazympc.runner import build_plant
from crazympc.setpoint import ThrustMap
from crazympc.sim.realism import CRAZYFLIE_LINEAR_DRAG, PlantRealism

pytestmark = pytest.mark.timeout(300)

LATENCY = 0.005
TRUTH = PlantRealism(
    motor_tau=0.08, mass_scale=1.1, inertia_scale=1.25, thrust_scale=0.95, drag=CRAZYFLIE_LINEAR_DRAG, seed=3
)
SEED = load_params("seed_corrected")
runner = CliRunner()


@pytest.fixture(scope="module")
def profile_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("vehicle")
    log = folder / "calibration.jsonl"
    link = PlantLink(PlantCrazyflie(TRUTH), latency=LATENCY, uri="sim://plant")
    calibrate(None, link=link, profile_dir=folder, log_path=log, steps=ThrustSteps(), attitude_steps=AttitudeSteps())
    out = folder / "plant.toml"
    assert identify_command([log], out=out, base_profile=folder / "sim-plant.toml") == 0
    return out


def test_the_profile_holds_the_vehicle_that_flew(profile_path: Path) -> None:
    p = find_profile(profile=profile_path)
    assert p is not None and p.not_excited == () and p.identified_from == ("calibration.jsonl",)
    assert p.thrust_scale == pytest.approx(0.95 / 1.1, rel=0.03)
    assert p.inertia_scale == pytest.approx(1.25 / 1.1, rel=0.03)
    assert abs((p.latency or 0.0) - LATENCY) < 0.0015 and abs((p.motor_time_constant or 0.0) - 0.08) < 0.01


def test_simulate_builds_its_plant_from_the_profile(profile_path: Path) -> None:
    cfg = vehicle_config(Method.DMS, "setpoint", Preset.DEFAULT, None, [], str(profile_path))
    plant = build_plant(cfg)
    # the plant keeps the model's mass and carries the vehicle's force and inertia per mass: the
    # vehicle that flew, as far as any command can tell (thrust / mass, inertia / mass, drag / mass)
    prm = plant.dynamics.params
    assert prm.mass == SEED.mass and plant.realism.mass_scale == 1.0
    assert prm.thrust_coefficient / prm.mass == pytest.approx(
        SEED.thrust_coefficient / SEED.mass * 0.95 / 1.1, rel=0.03
    )
    assert prm.inertia_xx / prm.mass == pytest.approx(SEED.inertia_xx / SEED.mass * 1.25 / 1.1, rel=0.03)
    assert plant.realism.motor_tau == pytest.approx(0.08, abs=0.01)
    drag = plant.realism.drag
    assert drag[0] == drag[1] == pytest.approx(CRAZYFLIE_LINEAR_DRAG[0] / 1.1, abs=0.003)
    assert drag[2] == pytest.approx(CRAZYFLIE_LINEAR_DRAG[2] / 1.1, abs=0.002)
    # --set still overrides the profile's
    over = vehicle_config(Method.DMS, "setpoint", Preset.DEFAULT, None, ["plant.motor_tau=0.12"], str(profile_path))
    assert over.plant.motor_tau == 0.12 and over.plant.inertia_scale == cfg.plant.inertia_scale


def test_simulate_on_the_command_line_flies_the_profile(profile_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "sim"
    args = ["simulate", "-t", "hover", "--vehicle", str(profile_path), "--set", "task.max_time=3.0", "--out", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    run = json.loads(next(out.glob("*.json")).read_text())
    assert run["config"]["plant"]["inertia_scale"] == pytest.approx(1.25 / 1.1, rel=0.03)
    assert run["config"]["plant"]["thrust_scale"] == pytest.approx(0.95 / 1.1, rel=0.03)
    assert run["summary"]["inside_box"] and run["summary"]["final_deviation_m"] < 0.05
    bad = runner.invoke(app, ["simulate", "--vehicle", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "x")])
    assert bad.exit_code == 2 and "does not exist" in bad.output and not (tmp_path / "x").exists()


def test_fly_flies_the_vehicle_with_its_profile(profile_path: Path, tmp_path: Path) -> None:
    profile = find_profile(profile=profile_path)
    cfg = load_config("dms", "hover", "default")
    link = PlantLink(PlantCrazyflie(TRUTH), latency=LATENCY)
    options = FlightOptions(rate_hz=50.0, supervisor=SupervisorConfig(hold_time=1.0))
    res = fly(None, cfg, options, link=link, profile=profile, log_path=tmp_path / "hover.jsonl")
    assert res.succeeded and res.thrust_map.startswith("calibrated")
    assert res.thrust_correction == pytest.approx(1.0, abs=0.03)  # the profile's hover command holds it


def test_the_robustness_sweep_flies_the_profile(profile_path: Path, tmp_path: Path) -> None:
    recs = run_sweep(tmp_path / "sweep", trials=1, controllers=["nmpc-dms"], workers=1, vehicle=str(profile_path))
    assert len(recs) == 1 and recs[0]["error"] is None and recs[0]["success"], recs[0].get("stopped")
    spec = recs[0]["spec"]
    assert any(v.startswith("plant.inertia_scale=") for v in spec["vehicle"])
    meta = json.loads((tmp_path / "sweep" / "sweep.json").read_text())
    assert meta["vehicle"]["profile"] == str(profile_path) and meta["vehicle"]["plant"] == spec["vehicle"]
    drawn = draw_trials(1, ["nmpc-dms"], 0)[0].plant_overrides()
    assert "plant.mass_scale=1.0" in recs[0]["spec"]["vehicle"] and "plant.mass_scale=1.0" not in drawn


def test_plant_overrides_from_a_profile() -> None:
    hover = ThrustMap().hover_command_for(SEED.mass, SEED.gravity)
    calibration = VehicleProfile(name="cf", uri="u", hover_command=hover * 1.15)
    mass, thrust = plant_overrides(calibration, SEED)
    assert mass == "plant.mass_scale=1.0" and float(thrust.split("=")[1]) == pytest.approx(1 / 1.15, rel=1e-12)
    identified = calibration.with_values(motor_time_constant=0.05, inertia_scale=1.2, drag_xy=-0.001, drag_z=0.01)
    over = plant_overrides(identified, SEED)
    assert over[2:] == ("plant.motor_tau=0.05", "plant.inertia_scale=1.2", "plant.drag=[0.0, 0.0, 0.01]")
    # a profile identified on another model: J/m is kept
    other = load_params("foerster2015")
    moved = plant_overrides(identified.with_values(model_set="seed_corrected"), other)
    s = float(next(v for v in moved if v.startswith("plant.inertia_scale")).split("=")[1])
    ratio = (SEED.inertia_xx / SEED.mass) / (other.inertia_xx / other.mass) * other.arm_length / SEED.arm_length
    assert s == pytest.approx(1.2 * ratio)
    with pytest.raises(ConfigError, match=r"inertia_scale = -1\.0 must be a positive number"):
        calibration.with_values(inertia_scale=-1.0)
