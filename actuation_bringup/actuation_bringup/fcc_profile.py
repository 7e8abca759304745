"""Scripted demand profiles for the example FCC emulator (no ROS imports).

A profile is a YAML file::

    rate: 100.0              # demands per simulated second [Hz]
    segments:                # played one after the other
      - {type: hold, duration: 0.5}                      # keep the last position
      - {type: step, position: 0.02, duration: 1.5}      # jump, then hold
      - {type: ramp, position: -0.01, duration: 1.0}     # linear to position
      - {type: sine_sweep, amplitude: 0.005, f0: 0.5, f1: 4.0, duration: 3.0}
                                                        # linear chirp about the last position

Positions in metres, times in seconds, frequencies in hertz.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from actuation_core.params import yaml_value

__all__ = ["Segment", "Profile", "ProfileError", "load_profile", "config_file"]

KINDS = ("hold", "step", "ramp", "sine_sweep")


class ProfileError(ValueError):
    """The profile file is not valid; the message names the segment and field."""


@dataclass(frozen=True)
class Segment:
    kind: str
    duration: float
    position: float = 0.0
    amplitude: float = 0.0
    f0: float = 0.0
    f1: float = 0.0


@dataclass(frozen=True)
class Profile:
    rate: float
    segments: tuple[Segment, ...]

    @property
    def duration(self) -> float:
        return sum(s.duration for s in self.segments)

    def table(self) -> tuple[list[float], list[float]]:
        """The profile sampled at its rate as a piecewise-constant table (times, values), changes only."""
        times, values = [], []
        for k in range(int(math.floor(self.duration * self.rate + 1e-9)) + 1):
            v = self(k / self.rate)
            if not values or v != values[-1]:
                times.append(k / self.rate)
                values.append(v)
        return times, values

    def __call__(self, t: float) -> float:
        """Demanded position [m] at ``t`` seconds from the profile's start."""
        x = 0.0
        t0 = 0.0
        for s in self.segments:
            start = x
            if s.kind in ("step", "ramp"):
                x = s.position
            if t < t0 + s.duration or s is self.segments[-1]:
                tau = min(max(t - t0, 0.0), s.duration)
                if s.kind == "ramp":
                    return start + (s.position - start) * tau / s.duration
                if s.kind == "sine_sweep":
                    k = (s.f1 - s.f0) / s.duration
                    return start + s.amplitude * math.sin(2 * math.pi * (s.f0 * tau + 0.5 * k * tau * tau))
                return x
            t0 += s.duration
        return x


def _num(seg: dict, key: str, where: str, default: float | None = None, positive: bool = False) -> float:
    v = seg.get(key, default)
    if v is None:
        raise ProfileError(f"{where}: '{key}' is missing")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ProfileError(f"{where}: '{key}' = {v!r} is not a finite number")
    if positive and v <= 0:
        raise ProfileError(f"{where}: '{key}' = {v!r} must be > 0")
    return float(v)


def config_file(name: str) -> Path:
    """``actuation_bringup/config/<name>``, in the source tree or the installed share folder."""
    here = Path(__file__).resolve().parent
    for candidate in (here.parent / "config" / name, here.parents[3] / "share" / "actuation_bringup" / "config" / name):
        if candidate.is_file():
            return candidate
    from ament_index_python.packages import get_package_share_directory  # noqa: PLC0415

    return Path(get_package_share_directory("actuation_bringup")) / "config" / name


def load_profile(path: str | Path) -> Profile:
    """Read and check a profile file."""
    try:
        doc: Any = yaml_value(Path(path).read_text())  # 1e3 a number, as in parameter files
    except (OSError, yaml.YAMLError) as exc:
        raise ProfileError(f"profile {path}: cannot be read: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("segments"), list) or not doc["segments"]:
        raise ProfileError(f"profile {path}: expected a mapping with a non-empty 'segments' list")
    rate = _num(doc, "rate", f"profile {path}", 100.0, positive=True)
    segs = []
    for i, seg in enumerate(doc["segments"]):
        where = f"profile {path}, segment {i + 1}"
        if not isinstance(seg, dict) or seg.get("type") not in KINDS:
            raise ProfileError(f"{where}: 'type' must be one of {', '.join(KINDS)}")
        kind = seg["type"]
        segs.append(Segment(kind=kind, duration=_num(seg, "duration", where, positive=True),
                            position=_num(seg, "position", where) if kind in ("step", "ramp") else 0.0,
                            amplitude=_num(seg, "amplitude", where) if kind == "sine_sweep" else 0.0,
                            f0=_num(seg, "f0", where, positive=True) if kind == "sine_sweep" else 0.0,
                            f1=_num(seg, "f1", where, positive=True) if kind == "sine_sweep" else 0.0))
    return Profile(rate=rate, segments=tuple(segs))
