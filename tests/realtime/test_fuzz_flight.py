"""One link, one pilot, judged in flight: the real cflib client flies the virtual Crazyflie to a hover
point while another local socket floods the server with random datagrams; the flight ends as the same
flight without them does.

The virtual Crazyflie serves in a child process (so that the server's counters can be read at the end),
the fuzz comes from a second child process (loopback only, bounded in count and time), and the flight
is crazympc's own flight loop through cflib (``fly``, as in test_flight_e2e.py). A fuzz-free control
flight in the same test sets the outcome the fuzzed flight must match.
"""

from __future__ import annotations

import json
import select
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from crazympc.config import load_config
from crazympc.crazyflie.flight import FlightOptions, FlightResult, fly
from tests.realtime.test_flight_e2e import check_log

pytestmark = pytest.mark.realtime

TARGET = (-0.5, 0.5, 0.5)
RTI = ["solver.backend=rti"]
FUZZ_COUNT = 40_000  # datagrams, at most
FUZZ_SECONDS = 6.0  # and at most this long
FUZZ_RATE = 10_000  # datagrams per second, paced in chunks

# The server: a virtual Crazyflie on a free loopback port; each stdin line "report" gets its counters,
# the firmware's parameters and setpoint counts, and the true state back as one JSON line.
_SERVER = r"""
import dataclasses, json, sys
from crazympc.virtual_cf.server import VirtualCrazyflie
vcf = VirtualCrazyflie(port=0).start()
print(json.dumps({"port": vcf.port}), flush=True)
for line in sys.stdin:
    if line.strip() != "report":
        break
    snap = vcf.snapshot()
    fw = vcf.sim.firmware
    print(json.dumps({
        "stats": dataclasses.asdict(vcf.stats),
        "firmware": dataclasses.asdict(fw.stats),
        "params": fw.params,
        "state": snap.state.tolist(),
        "on_ground": snap.on_ground,
        "motor_commands": snap.motor_commands.tolist(),
    }), flush=True)
vcf.stop()
"""

# The fuzz: random datagrams to 127.0.0.1:PORT from one socket, a third raw bytes, a third valid headers
# with random payloads, a third well-formed requests with random values (setpoints, NaN included;
# parameter writes; log control; connect requests; stop setpoints). Prints how many it sent.
_FUZZ = r"""
import json, socket, struct, sys, time
import numpy as np
port, count, rate, seed = (int(a) for a in sys.argv[1:5])
seconds = float(sys.argv[5])
rng = np.random.default_rng(seed)

def header(port, channel):
    return bytes(((port << 4) | 0x0C | channel,))

def structured():
    kind = int(rng.integers(0, 6))
    if kind == 0:
        values = rng.uniform(-90, 90, 3)
        if rng.random() < 0.2:
            values[int(rng.integers(0, 3))] = float("nan")
        return header(3, 0) + struct.pack("<fffH", *values, int(rng.integers(0, 65536)))
    if kind == 1:
        return header(2, 2) + struct.pack("<H", int(rng.integers(0, 40))) + rng.bytes(int(rng.integers(1, 5)))
    if kind == 2:
        return header(5, 1) + bytes((int(rng.choice([2, 3, 4, 5, 6])), int(rng.integers(0, 4)))) + rng.bytes(3)
    if kind == 3:
        return header(15, 1) + b"\x00"
    if kind == 4:
        return header(7, 0) + b"\x00"
    return header(7, 0) + struct.pack("<Bffff", int(rng.choice([1, 5, 7, 10])), *rng.uniform(-2, 2, 4))

sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.connect(("127.0.0.1", port))
sock.setblocking(False)
sent = probes = 0
chunk = 200
start = time.monotonic()
while sent < count and time.monotonic() - start < seconds:
    for _ in range(min(chunk, count - sent)):
        pick = rng.random()
        if pick < 1 / 3:
            data = rng.bytes(int(rng.integers(0, 41)))
        elif pick < 2 / 3:
            data = header(int(rng.integers(0, 16)), int(rng.integers(0, 4))) + rng.bytes(int(rng.integers(0, 31)))
        else:
            data = structured()
        try:
            sock.send(data)
        except (BlockingIOError, ConnectionRefusedError):
            continue
        sent += 1
        probes += data == b"\xff"
    while True:  # the server answers nothing but probes; drop what came back
        try:
            sock.recv(64)
        except (BlockingIOError, ConnectionRefusedError):
            break
    time.sleep(max(0.0, start + sent / rate - time.monotonic()))
print(json.dumps({"sent": sent, "probes": probes, "seconds": time.monotonic() - start}), flush=True)
"""


class _Server:
    """The virtual Crazyflie in a child process, with its counters readable at the end."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _SERVER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1
        )
        self.port = int(self._line(30.0)["port"])
        self.uri = f"udp://127.0.0.1:{self.port}"

    def _line(self, timeout: float) -> dict[str, Any]:
        assert self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        if not ready:
            pytest.fail(f"the virtual Crazyflie process did not answer within {timeout} s")
        return json.loads(self.proc.stdout.readline())

    def report(self) -> dict[str, Any]:
        assert self.proc.stdin is not None
        self.proc.stdin.write("report\n")
        self.proc.stdin.flush()
        return self._line(10.0)

    def close(self) -> None:
        try:
            if self.proc.stdin is not None:
                self.proc.stdin.close()
            self.proc.wait(5.0)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait(5.0)


def _fuzz_when_airborne(port: int, log_path: Path, seed: int, out: dict[str, Any]) -> threading.Thread:
    """Start the fuzz once the flight takes off (the client then holds the link), in a child process."""

    def run() -> None:
        deadline = time.monotonic() + 90.0
        while time.monotonic() < deadline:
            if log_path.exists() and '"phase":"takeoff"' in log_path.read_text():
                break
            time.sleep(0.02)
        else:
            return
        args = [str(port), str(FUZZ_COUNT), str(FUZZ_RATE), str(seed), str(FUZZ_SECONDS)]
        done = subprocess.run(
            [sys.executable, "-c", _FUZZ, *args], capture_output=True, text=True, timeout=FUZZ_SECONDS + 30
        )
        out.update(json.loads(done.stdout) if done.returncode == 0 else {"error": done.stderr[-2000:]})

    thread = threading.Thread(target=run, name="fuzz", daemon=True)
    thread.start()
    return thread


def _flight(
    tmp_path: Path, flight_cache: Path, name: str, fuzz_seed: int | None
) -> tuple[FlightResult, dict[str, Any], dict[str, Any]]:
    """Fly to TARGET, hold, land; with ``fuzz_seed``, flooded from another socket while airborne."""
    cfg = load_config("dms", "setpoint", "fair", overrides=RTI)
    log_path = tmp_path / f"{name}.jsonl"
    fuzz: dict[str, Any] = {}
    server = _Server()
    try:
        fuzzer = None if fuzz_seed is None else _fuzz_when_airborne(server.port, log_path, fuzz_seed, fuzz)
        res = fly(server.uri, cfg, FlightOptions(rate_hz=50.0), log_path=log_path, cache_dir=flight_cache)
        if fuzzer is not None:
            fuzzer.join(FUZZ_SECONDS + 40)
            assert not fuzzer.is_alive(), "the fuzz did not end"
        report = server.report()
    finally:
        server.close()
    return res, report, fuzz


def _check_flight(res: FlightResult, report: dict[str, Any]) -> None:
    """What the e2e flights assert: reached, held and landed within 0.05 m, at rest, motors off."""
    assert res.succeeded and res.exit_code == 0, [tr.reason for tr in res.transitions]
    assert res.reached and res.held and res.landed
    assert res.deviation_at_land is not None and res.deviation_at_land <= 0.05
    assert res.hold_max_deviation is not None and res.hold_max_deviation <= 0.05
    state = report["state"]
    assert abs(state[0] - TARGET[0]) < 0.1 and abs(state[1] - TARGET[1]) < 0.1
    assert report["on_ground"] and state[2] == 0.0 and not any(report["motor_commands"])
    stats = report["stats"]
    for counter in ("malformed", "unexpected", "nonfinite_setpoints", "rejected_params", "errors"):
        assert stats[counter] == 0, (counter, stats)
    assert stats["takeovers"] == 1  # the flight's client took the link once, and nobody else did


@pytest.mark.timeout(400)
def test_a_flood_from_another_socket_does_not_change_the_flight(tmp_path: Path, flight_cache: Path) -> None:
    control, quiet, _ = _flight(tmp_path, flight_cache, "control", fuzz_seed=None)
    _check_flight(control, quiet)  # multiple shooting's set-point flight through cflib, as flown without fuzz
    check_log(control.log_path, control)
    assert quiet["stats"]["foreign"] == 0 and quiet["stats"]["probes"] == 0

    fuzzed, loud, fuzz = _flight(tmp_path, flight_cache, "fuzzed", fuzz_seed=20261217)
    assert "error" not in fuzz, fuzz.get("error")
    assert fuzz["sent"] >= 20_000, fuzz  # tens of thousands of datagrams while the client flew
    _check_flight(fuzzed, loud)  # the flight ends as the control flight does: same hover point, same tolerance
    stats = loud["stats"]
    # every fuzz datagram the server read was foreign (probes answered, nothing else): none was applied
    assert stats["foreign"] + stats["probes"] == fuzz["sent"], (stats, fuzz)
    assert stats["probes"] == fuzz["probes"]
    assert loud["params"] == quiet["params"]  # no parameter write of the fuzz took
    assert loud["firmware"]["stop_setpoints"] == quiet["firmware"]["stop_setpoints"] == 0
    fw = loud["firmware"]
    assert stats["setpoints"] == fw["rpyt_setpoints"] + fw["stop_setpoints"] + fw["notify_stops"]
    print(
        f"control: deviation at land {control.deviation_at_land:.4f} m, hold max {control.hold_max_deviation:.4f} m;"
        f" fuzzed: {fuzzed.deviation_at_land:.4f} m, {fuzzed.hold_max_deviation:.4f} m;"
        f" fuzz {fuzz['sent']} datagrams in {fuzz['seconds']:.1f} s, foreign {stats['foreign']},"
        f" probes {stats['probes']}; landed at {quiet['state'][:2]} and {loud['state'][:2]}"
    )
