"""``fcc_response``: what an FCC gets from the surface, computed on the monolithic reference (no ROS imports).

Two tables and a plot for docs/fcc_response.md, from the same models and the same demand path
(:class:`sync_controller.demand.FCCDemand`: checks, deadlines, rate limits) as the nodes:

- the closed-loop frequency response from the FCC's demand X_r to the surface position x_d, for each
  controller, *measured* on the monolithic reference (exact discretisation) with small sines
  (``AMPLITUDE``, slow enough that demand.max_rate never acts): gain and phase of the fundamental,
  fitted by least squares over whole periods after the transient; the bandwidth is the first
  frequency where the gain falls below -3 dB (interpolated in log frequency);
- e_f during the safe-state ramps and a persistent jump (the lock-step FCC of
  tests/test_fcc_contract.py), with the default rates and with the rates set so high that the
  demand steps in one period (what the controller did before the rate limiter).

    fcc_response [-o docs/fcc_response.md]      # also writes the .png and .json beside it
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from sync_controller.demand import FCC_SPECS

__all__ = ["AMPLITUDE", "FREQUENCIES", "frequency_response", "bandwidth", "ramp_scenario", "RAMP_SCHEDULE", "main"]

CONTROLLERS = ("pid", "integrated_fuzzy")
#: sine amplitude [m]: at 10 Hz its largest rate is 63 mm/s, below demand.max_rate (0.1 m/s)
AMPLITUDE = 1e-3
FREQUENCIES = (0.1, 0.2, 0.3, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0, 5.0, 7.0, 10.0)
SETTLE = 2.0        # s before the fitted periods (the PI loops' time constant is about 0.2 s)
PERIODS = 3         # whole periods fitted
DT = 1e-3
#: the lock-step FCC's demands: 20 mm, NaN (rejected: SAFE after demand.safe_timeout), 60 mm, -40 mm
RAMP_SCHEDULE = ((0.0, 0.02), (2.0, math.nan), (4.0, 0.06), (6.0, -0.04))
RAMP_WINDOWS = {"safe_entry": (2.5, 4.0), "safe_exit": (4.0, 6.0), "jump": (6.0, 8.0)}
DEFAULTS = {s.name: s.default for s in FCC_SPECS}


def _system(extra: dict | None = None):
    from actuation_bringup.monolithic import System  # noqa: PLC0415

    return System.from_file(None, "step", overrides={"sync_controller": {"demand.source": "topic", **(extra or {})}})


def frequency_response(controller: str, frequencies: Sequence[float] = FREQUENCIES,
                       amplitude: float = AMPLITUDE) -> list[dict]:
    """Gain [-] and phase [deg] of x_d / X_r at each frequency [Hz], measured with sines."""
    from actuation_bringup.monolithic import simulate  # noqa: PLC0415

    system = _system()
    rows = []
    for f in frequencies:
        duration = SETTLE + PERIODS / f
        steps = round(duration / DT)
        demands = [(k * DT, amplitude * math.sin(2 * math.pi * f * k * DT)) for k in range(steps + 1)]
        tr = simulate(system, controller, duration=duration, dt=DT, demands=demands)
        t = tr["t"]
        fit = t >= duration - PERIODS / f - 1e-12
        basis = np.column_stack([np.sin(2 * math.pi * f * t[fit]), np.cos(2 * math.pi * f * t[fit]),
                                 np.ones(fit.sum())])
        (a, b, _), *_ = np.linalg.lstsq(basis, tr["surface_position"][fit], rcond=None)
        (ad, bd, _), *_ = np.linalg.lstsq(basis, tr["demand"][fit], rcond=None)
        response, demand = complex(a, b), complex(ad, bd)   # a sin + b cos = Im((a + i b) e^{i w t})
        h = response / demand
        rows.append({"frequency_Hz": f, "gain": abs(h), "gain_dB": 20 * math.log10(abs(h)),
                     "phase_deg": math.degrees(math.atan2(h.imag, h.real))})
    return rows


def bandwidth(rows: list[dict]) -> float | None:
    """First frequency [Hz] where the gain falls below -3 dB (log-interpolated), None beyond the table."""
    for lo, hi in zip(rows, rows[1:]):
        if lo["gain_dB"] >= -3.0 > hi["gain_dB"]:
            x = (-3.0 - lo["gain_dB"]) / (hi["gain_dB"] - lo["gain_dB"])
            f0, f1 = lo["frequency_Hz"], hi["frequency_Hz"]
            return float(10 ** (math.log10(f0) + x * math.log10(f1 / f0)))
    return None


def ramp_scenario(controller: str, extra: dict | None = None) -> dict:
    """Peak |e_f| [N] and peak demand rate [m/s] in each window of the RAMP_SCHEDULE run (8 s)."""
    from actuation_bringup.monolithic import simulate  # noqa: PLC0415

    def value(t: float) -> float:
        return [x for a, x in RAMP_SCHEDULE if a <= t + 1e-12][-1]

    demands = [(k * DT, value(k * DT)) for k in range(8001)]
    tr = simulate(_system(extra), controller, duration=8.0, dt=DT, demands=demands)
    t, ef = tr["t"], tr["force_fighting"]
    rate = np.abs(np.diff(tr["demand"])) / DT
    out = {}
    for name, (lo, hi) in RAMP_WINDOWS.items():
        inside = (t >= lo) & (t < hi)
        out[name] = {"ef_max_N": float(np.max(np.abs(ef[inside]))), "rate_max_m_s": float(np.max(rate[inside[1:]]))}
    return out


def compute() -> dict:
    response = {c: frequency_response(c) for c in CONTROLLERS}
    stepped = {"demand.max_rate": 10.0, "demand.safe_rate": 10.0}
    return {"amplitude_m": AMPLITUDE, "response": response,
            "bandwidth_Hz": {c: bandwidth(r) for c, r in response.items()},
            "ramps": {c: ramp_scenario(c) for c in CONTROLLERS},
            "stepped": {c: ramp_scenario(c, stepped) for c in CONTROLLERS},
            "rates": {"demand.max_rate": DEFAULTS["demand.max_rate"], "demand.safe_rate": DEFAULTS["demand.safe_rate"]}}


def render(data: dict, plot_name: str) -> str:
    r = data["response"]
    at1 = {c: next(x for x in r[c] if x["frequency_Hz"] == 1.0) for c in CONTROLLERS}
    L = ["# What an FCC gets: closed-loop response and the demand ramps", "",
         "Generated by `fcc_response` (`actuation_bringup/actuation_bringup/fcc_response.py`) on the monolithic "
         "reference; `tests/test_fcc_response.py` fails when this file is out of date.", "",
         "## Frequency response from the demand X_r to the surface position x_d", "",
         f"Measured on the monolithic reference (exact discretisation of the plant, the controllers' code, the "
         f"FCC demand path of the nodes) with sines of {data['amplitude_m'] * 1e3:g} mm (never rate limited: "
         f"at 10 Hz their largest rate is {2 * math.pi * 10 * data['amplitude_m'] * 1e3:.0f} mm/s, below "
         f"`demand.max_rate`), fitted over {PERIODS} whole periods after {SETTLE:g} s; the integrated fuzzy "
         "controller is nonlinear, so its numbers hold for this amplitude. No load.", "",
         "| controller | bandwidth (-3 dB) | gain at 1 Hz | phase at 1 Hz |", "|---|---:|---:|---:|"]
    for c in CONTROLLERS:
        bw = data["bandwidth_Hz"][c]
        L.append(f"| {c} | {'> 10 Hz' if bw is None else f'{bw:.2f} Hz'} | {at1[c]['gain']:.3f} "
                 f"({at1[c]['gain_dB']:.1f} dB) | {at1[c]['phase_deg']:.1f} deg |")
    L += ["", f"![Closed-loop frequency response]({plot_name})", "",
          "| f [Hz] | " + " | ".join(f"{c} gain | {c} phase [deg]" for c in CONTROLLERS) + " |",
          "|---:|" + "---:|---:|" * len(CONTROLLERS)]
    for i, row in enumerate(r[CONTROLLERS[0]]):
        L.append(f"| {row['frequency_Hz']:g} | " + " | ".join(
            f"{r[c][i]['gain']:.3f} | {r[c][i]['phase_deg']:.1f}" for c in CONTROLLERS) + " |")
    rates = data["rates"]
    L += ["", "## Safe state, recovery and a persistent jump", "",
          f"Rates: every accepted demand is followed at `demand.max_rate` = {rates['demand.max_rate']:g} m/s; "
          f"entering SAFE the demand ramps to `demand.safe_position` at `demand.safe_rate` = "
          f"{rates['demand.safe_rate']:g} m/s, and back to the FCC's demand at the same rate.", "",
          "Scenario (the lock-step FCC of `tests/test_fcc_contract.py`, which checks the distributed run against "
          "these numbers): 20 mm from 0 s; rejected (NaN) demands from 2 s, so SAFE from 3 s (ramp 20 mm -> 0, "
          "0.4 s); valid again at 4 s with 60 mm (ramp back, 1.2 s); a persistent jump to -40 mm at 6 s "
          "(100 mm at max_rate, 1 s). Peak |e_f| in each window; *stepped* is the same run with both rates at "
          "10 m/s, i.e. the demand jumping within one control period as before the rate limiter:", "",
          "| controller | SAFE entry (2.5-4 s) | SAFE exit (4-6 s) | jump (6-8 s) |", "|---|---:|---:|---:|"]
    for c in CONTROLLERS:
        ramp, step = data["ramps"][c], data["stepped"][c]
        L.append(f"| {c} | " + " | ".join(f"{ramp[w]['ef_max_N']:.0f} N (stepped {step[w]['ef_max_N']:.0f} N)"
                                           for w in RAMP_WINDOWS) + " |")
    L += ["", "Peak demand rate in each window: " + ", ".join(
        f"{w} {data['ramps'][CONTROLLERS[0]][w]['rate_max_m_s']:g} m/s" for w in RAMP_WINDOWS) + ".", ""]
    return "\n".join(L)


def plot(data: dict, path: Path) -> None:
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, (ax_g, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(6.4, 5.2))
    for c in CONTROLLERS:
        f = [x["frequency_Hz"] for x in data["response"][c]]
        ax_g.semilogx(f, [x["gain_dB"] for x in data["response"][c]], "o-", label=c)
        ax_p.semilogx(f, [x["phase_deg"] for x in data["response"][c]], "o-", label=c)
    ax_g.axhline(-3.0, color="grey", lw=0.8, ls="--")
    ax_g.set_ylabel("gain x_d / X_r [dB]")
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    ax_g.set_title(f"Closed loop, demand to surface position ({data['amplitude_m'] * 1e3:g} mm sines)")
    for ax in (ax_g, ax_p):
        ax.grid(True, which="both", lw=0.4)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="fcc_response", description=__doc__.split("\n\n")[0])
    ap.add_argument("-o", "--output", type=Path, default=Path("docs/fcc_response.md"),
                    help="Markdown file to write; the plot (.png) and the numbers (.json) go beside it")
    a = ap.parse_args(argv)
    data = compute()
    out = a.output
    out.parent.mkdir(parents=True, exist_ok=True)
    png = out.with_suffix(".png")
    plot(data, png)
    out.write_text(render(data, png.name))
    out.with_suffix(".json").write_text(json.dumps(data, indent=2) + "\n")
    print(f"fcc_response: wrote {out}, {png.name}, {out.with_suffix('.json').name}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
