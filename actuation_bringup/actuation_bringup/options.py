"""Checks of the options a run is given, shared by ``run`` and ``monolithic`` (no ROS imports)."""
from __future__ import annotations

import math

from actuation_core.params import ParameterError
from surface_plant.sim import SIM_SPECS

__all__ = ["control_rate_problem", "option_problem"]


def control_rate_problem(rate: float) -> str | None:
    """Why ``rate`` [Hz] cannot be the control rate, or None.

    The exchange step h = 1 / rate is counted in whole nanoseconds of simulated time by the master and
    must match the controller's period to 1e-12 s; ``exchange.step`` is in (0, 0.1] s and
    ``control_rate`` at most 100 kHz. So the valid rates are 1e9 / n Hz for a whole n in
    [10 000, 100 000 000] ns (10 Hz .. 100 kHz): 1000, 2000, 2500, 4000, 5000, 500, ... but not 3000.
    """
    lo, hi = 10.0, 100000.0
    if not math.isfinite(rate) or rate <= 0:
        return f"must be a positive finite rate; valid rates are 1e9/n Hz for a whole n in [10000, 1e8] ns"
    if not lo <= rate <= hi:
        return (f"out of range: the exchange step 1/rate must be in [1e-5, 0.1] s, so the rate in "
                f"[{lo:g}, {hi:g}] Hz (and 1e9/rate a whole number of ns)")
    n = round(1e9 / rate)
    if abs(1.0 / rate - n * 1e-9) > 1e-12:
        near = sorted({1e9 / n, 1e9 / (n + 1), 1e9 / (n - 1)}, key=lambda r: abs(r - rate))[0]
        return (f"the exchange step 1/{rate:g} s = {1e9 / rate:.3f} ns is not a whole number of nanoseconds "
                f"(simulated time is counted in ns, and the controller's period must match the master's step "
                f"to 1e-12 s): valid rates are 1e9/n Hz for a whole n in [10000, 1e8] ns, e.g. 1000, 2000, "
                f"2500, 4000, 5000; nearest to {rate:g}: {near:.9g} Hz")
    return None


def option_problem(duration: float, control_rate: float, nodes: int, speed: float = 1.0) -> str | None:
    """One line naming the option and its limit (``sim.duration``, ``exchange.nodes``, ``sim.speed``, the control
    rate), or None when all are valid."""
    specs = {s.name: s for s in SIM_SPECS}
    for option, spec, value in (("--duration", specs["sim.duration"], duration),
                                ("--nodes", specs["exchange.nodes"], nodes),
                                ("--speed", specs["sim.speed"], speed)):
        try:
            spec.check(value, "run")
        except ParameterError as exc:
            why = str(exc).split(f"'{spec.name}' = ", 1)[-1].replace(f" ({spec.description})", "")
            return f"{option} {value!r}: {why.split(' ', 1)[1].removeprefix('is ')} ({spec.name})"
    why = control_rate_problem(float(control_rate))
    return f"--control-rate {control_rate:g}: {why}" if why else None
