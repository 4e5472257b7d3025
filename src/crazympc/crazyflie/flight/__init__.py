"""The flight: NMPC on a (real or virtual) Crazyflie through cflib, under the supervisor.

One period of :func:`fly` (rate ``FlightOptions.rate_hz``, independent of the controller's h):

1. read the latest logged state and battery; the supervisor applies its safety rules and advances
   the phase (:mod:`crazympc.crazyflie.supervisor`);
2. **delay compensation** (:mod:`.prediction`): the measured state is predicted forward, with the
   project's dynamics and the inputs already sent and those of the plan being flown (through the
   motor lag), over its age plus the measured loop latency (80th percentile of the last ten solve
   durations, plus ``link_latency``), to the time the new plan takes effect; its velocity and rates
   are then clipped into a fraction of the OCP's bounds (``box_projection``);
3. the NMPC is solved from that state for the phase's reference (:mod:`.course`: take-off point; the
   task target, approached along a straight-line ramp at ``reference_speed``; a descending landing
   ramp), with the OCP's motor-speed bound lowered to what the thrust map can deliver
   (:mod:`.thrust`), in a worker thread with a deadline of one period (:mod:`.planning`,
   :mod:`.worker`): a late solve
   is not applied in its period; once it has finished its plan becomes the fallback plan and the next
   solve starts at once (a solver slower than the period flies on its late plans, sampled at the
   current time);
4. the input source (fresh solution, previous plan sampled at the current time, hover controller,
   safe landing) is chosen by the supervisor, turned into a ``send_setpoint`` setpoint
   (:mod:`.inputs`, :mod:`crazympc.setpoint`) with the online thrust correction
   (:mod:`crazympc.crazyflie.adaptation`) applied, and sent;
5. one JSON line goes to the flight log (:mod:`crazympc.crazyflie.flightlog`).

The sequence (:mod:`.loop`, :mod:`.session`): connect (with a timeout), wait for the first state,
warm the solver up on it, unlock the thrust with one zero setpoint, TAKEOFF to ``takeoff_height``
above the start, TRACK the configured task's target, HOLD it for ``supervisor.hold_time``, LAND,
motors off, zero setpoints for ``final_zero_time`` (so that the firmware does not lock), close the
link. Ctrl-C is counted by a signal handler while flying (first: land in place; second: motors
off). Any :class:`crazympc.controller.Controller` whose ``nlp.N`` is its number of intervals flies
(``step(x, x_ref) -> ControlStep``), whatever its backend.
"""

from crazympc.crazyflie.flight.prediction import DelayPredictor, Plan, flown_input, on_the_ground
from crazympc.crazyflie.flight.result import FlightResult
from crazympc.crazyflie.flight.session import default_log_path, fly
from crazympc.crazyflie.flight.thrust import flight_config, reachable_input, resolve_thrust_map
from crazympc.flight_options import FlightOptions, SupervisorConfig

__all__ = [
    "DelayPredictor",
    "FlightOptions",
    "FlightResult",
    "Plan",
    "SupervisorConfig",
    "default_log_path",
    "flight_config",
    "flown_input",
    "fly",
    "on_the_ground",
    "reachable_input",
    "resolve_thrust_map",
]
