"""The master's run parameters: exchange step and nodes, duration, pacing, timeouts (no ROS imports).

surface_plant declares them; ``run`` and ``monolithic`` check their options against the same specs.
"""
from __future__ import annotations

from actuation_core.integrity import MAX_NODES, MAX_STEP
from actuation_core.pacing import LAG_POLICIES
from actuation_core.params import MAX_SIM_TIME, Spec, positive

__all__ = ["SIM_SPECS", "run_steps"]

SIM_SPECS = (
    positive("exchange.step", "s", "exchange step h = control period; the controller's rate must match", default=1e-3,
             high=MAX_STEP),
    Spec("exchange.nodes", "-", "interface nodes M per exchange step (accuracy ~ (h/M)^2)", kind=int, low=1,
         high=MAX_NODES, default=10),
    positive("sim.duration", "s", "simulated time of a run", default=5.0, high=MAX_SIM_TIME),
    Spec("sim.pacing", "-", "'fast': as fast as possible; 'realtime': simulated time follows wall time", kind=str,
         choices=("fast", "realtime"), default="fast"),
    positive("sim.speed", "-", "realtime pacing: simulated seconds per wall-clock second", default=1.0, high=100.0),
    positive("sim.max_lag", "s", "realtime pacing: the largest lag (simulated time behind wall-clock time x "
             "sim.speed) the run may have; past it, sim.on_lag decides", default=0.05, high=MAX_SIM_TIME),
    Spec("sim.on_lag", "-", "realtime pacing, a lag past sim.max_lag: 'warn' (log, an INFO realtime_lag event: "
         "the verdict stays nominal), 'degrade' (a DEGRADED realtime_lag event: the run ends degraded), 'stop' "
         "(the same, and the run is stopped there), 'fail' (the run is stopped there and FAILED: verdict failed)", kind=str, choices=LAG_POLICIES, default="degrade"),
    Spec("sim.autostart", "-", "start the first run by itself once every peer is connected (else, and after /sim/reset, wait "
         "for /sim/start)",
         kind=bool, default=False),
    positive("sim.stall_timeout", "s", "wall-clock time without progress after which the run is declared failed",
             default=10.0, high=3600.0),
    positive("sim.peer_timeout", "s", "wall-clock time an actuator's force map may be late, counted from the "
             "controller's command of the step, before the surface takes the actuator over with its damping model "
             "(lost node); long enough that a loaded machine's scheduling pause is never taken for a lost node",
             default=1.5, high=3600.0),
)


def run_steps(duration: float, step: float) -> int:
    """The exchange steps of a run of ``duration`` [s] at ``step`` [s]: at least one (the master's count)."""
    return max(1, round(duration / step))
