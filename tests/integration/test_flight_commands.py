"""The plain command functions: exit codes and one-line errors; calibration on the simulated link; a
connection that nothing answers fails within its timeout."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from crazympc.config import load_config
from crazympc.crazyflie import link as link_module
from crazympc.crazyflie.calibration import CalibrationError, calibrate
from crazympc.crazyflie.commands import calibrate_command, fly_command, report_flight_command, virtual_cf_command
from crazympc.crazyflie.flight import FlightOptions, flight_config, fly, reachable_input
from crazympc.crazyflie.flightlog import read_flight_log
from crazympc.crazyflie.link import CflibLink
from crazympc.crazyflie.simlink import LinkFaults, SimulatedLink
from crazympc.errors import ConfigError, LinkError
from crazympc.flight_options import SupervisorConfig
from crazympc.runner import build_dynamics
from crazympc.setpoint import ThrustMap, ThrustMapPreset
from crazympc.virtual_cf.vehicle import VehicleConfig

pytestmark = pytest.mark.timeout(60)  # every test here has an outer timeout


@pytest.mark.timeout(30)
def test_bad_arguments_are_one_line_errors_with_exit_code_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert fly_command("udp://127.0.0.1:1", method="rk45", log_dir=tmp_path) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: method must be one of") and err.count("\n") == 1
    assert fly_command("udp://127.0.0.1:1", thrust_preset="calibrated", log_dir=tmp_path, profile_dir=tmp_path) == 2
    assert "calibrate" in capsys.readouterr().err
    assert fly_command("udp://127.0.0.1:1", rate_hz=0.1, log_dir=tmp_path, profile_dir=tmp_path) == 2
    assert "rate_hz" in capsys.readouterr().err
    assert report_flight_command(tmp_path / "missing.jsonl") == 2
    assert "cannot be read" in capsys.readouterr().err
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        assert virtual_cf_command(port=taken.getsockname()[1]) == 2
    assert "cannot bind" in capsys.readouterr().err
    assert virtual_cf_command(port=0, thrust_preset="fw_1999") == 2
    assert "thrust_preset" in capsys.readouterr().err
    assert calibrate_command("udp://127.0.0.1:1", height=-1.0) == 2
    assert "height" in capsys.readouterr().err


@pytest.mark.timeout(60)
def test_connecting_to_nothing_fails_within_the_timeout(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    waits: list[tuple[str, float, bool]] = []  # (what, timeout, timed out): every bounded wait of the link
    bounded = link_module.call_with_timeout

    def recording(fn, timeout, what):  # type: ignore[no-untyped-def]
        try:
            result = bounded(fn, timeout, what)
        except LinkError as exc:
            waits.append((what, timeout, "did not finish" in str(exc)))
            raise
        waits.append((what, timeout, False))
        return result

    monkeypatch.setattr(link_module, "call_with_timeout", recording)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))  # bound, never answers: cflib would wait forever
        uri = f"udp://127.0.0.1:{silent.getsockname()[1]}"
        with pytest.raises(LinkError, match="did not finish within 2 s"):
            CflibLink(uri).connect(timeout=2.0)
        # the connection was one wait bounded by the timeout, and it was the timeout that ended it
        assert waits == [(f"connecting to {uri}", 2.0, True)]
        waits.clear()
        assert fly_command(uri, timeout=2.0, log_dir=tmp_path, profile_dir=tmp_path) == 2
        assert waits[0] == (f"connecting to {uri}", 2.0, True)
        assert all(timeout <= 5.0 for _, timeout, _ in waits)  # closing is bounded too
    err = capsys.readouterr().err
    assert err.startswith("error: connecting to udp://127.0.0.1:") and "virtual-cf" in err
    (log_path,) = tmp_path.glob("*.jsonl")
    log = read_flight_log(log_path)
    assert log.header is not None and log.errors and "did not finish" in log.errors[0]


def test_the_ocp_input_bound_follows_the_thrust_map() -> None:
    cfg = load_config("dms", "setpoint", "fair")
    dyn = build_dynamics(cfg)
    fw09 = ThrustMap(ThrustMapPreset.FW_2025_09)
    limited = flight_config(cfg, dyn, fw09, 1.05)
    # 60000 with fw >= 2025.09 is 0.44 N in all: 18.0 krpm per motor at 5 % headroom, below the model's 22
    assert limited.ocp.u_max == pytest.approx(reachable_input(dyn, fw09, 1.05), abs=1e-4)
    assert 17.5 < limited.ocp.u_max < 18.5
    assert flight_config(cfg, dyn, ThrustMap(thrust_max=0.5), 1.05) is cfg  # strong motors: unchanged
    with pytest.raises(ConfigError, match="not enough to climb"):
        flight_config(cfg, dyn, ThrustMap(thrust_max=0.08), 1.05)


@pytest.mark.timeout(60)
def test_calibration_measures_the_hover_command_and_fly_uses_it(tmp_path: Path) -> None:
    # the vehicle runs firmware <= 2025.02 (its map 23 % stronger than fw_2025_09's) and is 15 % heavier
    vehicle = VehicleConfig(mass=0.033 * 1.15, thrust_preset="fw_2025_02")  # type: ignore[arg-type]
    true_hover = ThrustMap(ThrustMapPreset.FW_2025_02).hover_command_for(0.033 * 1.15)
    link = SimulatedLink(vehicle, latency=0.005, uri="udp://127.0.0.1:19850")
    res = calibrate(None, link=link, profile_dir=tmp_path, log_path=tmp_path / "cal.jsonl")
    assert res.path == tmp_path / "udp-127.0.0.1-19850.toml"
    assert res.profile.hover_command == pytest.approx(true_hover, rel=0.01)
    assert res.profile.samples >= 50 and res.stop_reason.startswith("landed")
    assert link.sent[-1][1].thrust == 0 and link.sim.vehicle.on_ground
    assert not read_flight_log(tmp_path / "cal.jsonl").truncated
    cfg = load_config("dms", "hover", "fair")
    link = SimulatedLink(vehicle, latency=0.005)
    flight = fly(
        None,
        cfg,
        FlightOptions(rate_hz=20.0, supervisor=SupervisorConfig(hold_time=1.0)),  # IPOPT: a low rate
        link=link,
        profile=res.profile,
        log_path=tmp_path / "hover.jsonl",
    )
    assert flight.thrust_map.startswith("calibrated") and flight.succeeded, [t.reason for t in flight.transitions]
    assert flight.thrust_correction == pytest.approx(1.0, abs=0.03)


@pytest.mark.timeout(60)
def test_a_calibration_that_cannot_hover_is_an_error(tmp_path: Path) -> None:
    link = SimulatedLink(VehicleConfig(), LinkFaults(stale_from=1.0), latency=0.005)
    with pytest.raises(CalibrationError, match="steady samples"):
        calibrate(None, link=link, profile_dir=tmp_path)
    assert not list(tmp_path.glob("*.toml")) and link.sent[-1][1].thrust == 0


def test_the_command_defaults_are_the_option_classes_defaults() -> None:
    from crazympc.crazyflie import commands
    from crazympc.flight_options import CalibrationOptions

    opts = commands._flight_options(None, None, None, None, None, None)
    assert opts == FlightOptions() and opts.rate_hz == 50.0  # FlightOptions' and SupervisorConfig's own
    section = FlightOptions(rate_hz=30.0, supervisor=SupervisorConfig(hold_time=3.0, battery_min=3.3))
    opts = commands._flight_options(section, None, 2.0, 4.0, None, "fw_2025_02")
    assert (opts.rate_hz, opts.connect_timeout, opts.thrust_preset) == (30.0, 4.0, ThrustMapPreset.FW_2025_02)
    assert opts.supervisor == SupervisorConfig(hold_time=2.0, battery_min=3.3)  # given arguments override
    assert commands.FLY_PRESET == "default" and CalibrationOptions().height == 0.3
    cfg = load_config("dms", "setpoint", "default", overrides=["flight.rate_hz=25", "flight.supervisor.hold_time=2"])
    assert cfg.flight == FlightOptions(
        rate_hz=25.0, supervisor=SupervisorConfig(hold_time=2.0)
    )  # [flight] from TOML/--set


@pytest.mark.timeout(60)
def test_a_send_to_a_vanished_vehicle_returns_and_reports_the_link_lost(tmp_path: Path) -> None:
    """cflib's link statistics would ping from a thread of their own, and a failed send would join that
    thread while holding the lock it waits for (crazympc.crazyflie.link.CflibLink.connect): the link
    never starts it, so a send after the vehicle is gone returns and the loss is reported."""
    import threading

    from crazympc.setpoint import RpytSetpoint
    from crazympc.virtual_cf.server import VirtualCrazyflie

    vcf = VirtualCrazyflie(VehicleConfig(), port=0).start()
    link = CflibLink(vcf.uri, cache_dir=tmp_path / "toc")
    try:
        link.connect(timeout=10.0)
        assert not [t for t in threading.enumerate() if t.name == "ping_thread"]
        vcf.stop()
        done = threading.Event()

        def send() -> None:
            for _ in range(50):  # the first datagrams may go out; a later one is refused
                link.send_setpoint(RpytSetpoint(0.0, 0.0, 0.0, 0))
                if link.lost is not None:
                    break
            done.set()

        threading.Thread(target=send, name="test-sender", daemon=True).start()
        assert done.wait(20.0), "the send never returned"
        assert link.lost is not None
    finally:
        link.close(timeout=3.0)
        vcf.stop()
