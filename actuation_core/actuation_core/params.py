"""Parameter specifications, validation and loading (no ROS imports).

Every physical parameter of the project is described once by a :class:`Spec`
(name, unit, accepted range, meaning). The same specs serve the ROS nodes
(declared as ROS parameters with ranges), the monolithic reference run (read
straight from the YAML file), the interface documentation and the tests.

Parameter files use the ROS 2 ``--params-file`` layout::

    ha_plant:
      ros__parameters:
        servo_valve:
          opening_gain: 3.04e-3

Nested keys are flattened with dots (``servo_valve.opening_gain``), exactly as
ROS 2 does.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

__all__ = ["Spec", "ParameterError", "validate", "load_section", "read_parameter_file", "flatten", "subtree",
           "default_params_file", "yaml_value", "MAX_SIM_TIME", "check_sections"]

#: the longest simulated time a run may have [s] (sim.duration's upper limit): every simulated-time
#: parameter (fault and load times) lies in [0, MAX_SIM_TIME]
MAX_SIM_TIME = 1e5


class ParameterError(ValueError):
    """A parameter is missing, not a number, or outside its accepted range."""


@dataclass(frozen=True)
class Spec:
    """One parameter: dotted name, SI unit, accepted range and meaning.

    Parameters
    ----------
    name : str
        Dotted ROS parameter name, e.g. ``"cylinder.area"``.
    unit : str
        SI unit, ``"-"`` for dimensionless.
    low, high : float
        Accepted range. ``low_open``/``high_open`` make the bound exclusive.
    description : str
        Meaning, with the paper's symbol.
    kind : type
        ``float``, ``int``, ``bool`` or ``str``.
    default : Any
        Value used when the parameter is absent; ``None`` means required.
    choices : tuple
        Accepted values for ``str`` parameters.
    """

    name: str
    unit: str
    description: str
    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    kind: type = float
    default: Any = None
    choices: tuple = ()

    def range_text(self) -> str:
        if self.kind is bool:
            return "true or false"
        if self.kind is list:
            lo = "(" if self.low_open else "["
            hi = ")" if self.high_open else "]"
            return f"a list of numbers in {lo}{self.low:g}, {self.high:g}{hi} {self.unit}".rstrip()
        if self.kind is str:
            return "one of " + ", ".join(repr(c) for c in self.choices) if self.choices else "any string"
        lo = "(" if self.low_open else "["
        hi = ")" if self.high_open else "]"
        return f"{lo}{self.low:g}, {self.high:g}{hi} {self.unit}".rstrip()

    def check(self, value: Any, owner: str) -> Any:
        """Return ``value`` converted to the spec's kind, or raise ParameterError."""
        where = f"{owner}: parameter '{self.name}'"
        if value is None:
            if self.default is not None:
                return self.default
            raise ParameterError(f"{where} is missing; expected {self.kind.__name__} in {self.range_text()} ({self.description})")
        if self.kind is bool:
            if isinstance(value, bool):
                return value
            raise ParameterError(f"{where} = {value!r} is not a boolean; expected {self.range_text()}")
        if self.kind is str:
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                raise ParameterError(f"{where} = {value!r} is not accepted; expected {self.range_text()}")
            return value
        if self.kind is list:
            if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
                raise ParameterError(f"{where} = {value!r} is not a list of numbers; expected {self.range_text()}")
            element = Spec(self.name, self.unit, self.description, self.low, self.high, self.low_open, self.high_open)
            return tuple(element.check(v, owner) for v in value)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{where} = {value!r} is not a number; expected {self.range_text()}")
        x = float(value)
        if not math.isfinite(x):
            raise ParameterError(f"{where} = {value!r} is not finite; expected {self.range_text()}")
        below = x <= self.low if self.low_open else x < self.low
        above = x >= self.high if self.high_open else x > self.high
        if below or above:
            raise ParameterError(f"{where} = {value!r} is out of range; expected {self.range_text()} ({self.description})")
        if self.kind is int:
            if x != int(x):
                raise ParameterError(f"{where} = {value!r} is not an integer; expected {self.range_text()}")
            return int(x)
        return x


def positive(name: str, unit: str, description: str, **kw) -> Spec:
    """A strictly positive physical quantity."""
    return Spec(name, unit, description, low=0.0, low_open=True, **kw)


def non_negative(name: str, unit: str, description: str, **kw) -> Spec:
    """A physical quantity that may be zero."""
    return Spec(name, unit, description, low=0.0, **kw)


def validate(specs: Iterable[Spec], values: Mapping[str, Any], owner: str) -> dict[str, Any]:
    """Check ``values`` against ``specs``.

    Returns a dict with one entry per spec (defaults filled in). Raises
    :class:`ParameterError` naming ``owner``, the parameter and its accepted
    range on the first problem.
    """
    return {s.name: s.check(values.get(s.name), owner) for s in specs}


def subtree(values: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """The entries of ``values`` under ``prefix`` (e.g. ``"ha."``), with the prefix removed."""
    return {k[len(prefix):]: v for k, v in values.items() if k.startswith(prefix)}


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Flatten nested mappings into dotted keys, as ROS 2 does for parameter files."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


class _Loader(yaml.SafeLoader):
    """Safe loader that reads floats as YAML 1.2 (and ROS 2) do: ``1e8`` is a number, not a string."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                  |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                  |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                  |[-+]?\.(?:inf|Inf|INF)
                  |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def yaml_value(text: str) -> Any:
    """One value written as in a parameter file (``1e8`` a float, as in ROS 2, not a string)."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - safe loader subclass


def read_parameter_file(path: str | Path) -> dict[str, Any]:
    """The whole ROS 2 parameter file ``path``: node name -> ``{"ros__parameters": {...}}``, nested as written."""
    path = Path(path)
    try:
        doc = yaml.load(path.read_text(), Loader=_Loader)  # noqa: S506 - safe loader subclass
    except (OSError, yaml.YAMLError) as exc:
        raise ParameterError(f"parameter file {path}: cannot be read: {exc}") from None
    if not isinstance(doc, Mapping):
        raise ParameterError(f"parameter file {path}: expected a mapping of node names, got {type(doc).__name__}")
    return dict(doc)


def check_sections(doc: Mapping[str, Any], nodes: Iterable[str], path: str | Path) -> None:
    """Refuse a section of the parameter file ``doc`` (read from ``path``) that is for none of ``nodes``.

    ROS gives a node its own sections (``name``, ``/name``) and the patterns (``/**``); a section under any
    other name reaches no node, without a word, so a misspelt ``ha_plantt`` would run that plant with its
    defaults (and without the fault it asked for). Patterns are left to the caller (their names may be any
    node's). Raises :class:`ParameterError` naming the section and the closest node.
    """
    import difflib  # noqa: PLC0415

    names = sorted(nodes)
    for key in doc:
        name = str(key).strip()
        if "*" in name or name.removeprefix("/") in names:
            continue
        close = difflib.get_close_matches(name.removeprefix("/"), names, n=1, cutoff=0.6)
        raise ParameterError(f"parameter file {path}: section '{key}' is for no node of the run ({', '.join(names)}; "
                             f"'/**' for all): ROS would ignore it without a word"
                             + (f"; did you mean '{close[0]}'?" if close else ""))


def load_section(path: str | Path, node: str, shared: bool = True) -> dict[str, Any]:
    """Read the ``ros__parameters`` of ``node`` from a ROS 2 parameter file.

    Entries under ``/**`` apply to every node and are overridden by the
    node's own section (``shared=False``: the node's own section only).
    """
    path = Path(path)
    doc = read_parameter_file(path)
    values: dict[str, Any] = {}
    for key in (("/**",) if shared else ()) + (node, "/" + node):
        section = doc.get(key)
        if section is None:
            continue
        if not isinstance(section, Mapping) or not isinstance(section.get("ros__parameters", {}), Mapping):
            raise ParameterError(f"parameter file {path}: section '{key}' must hold a 'ros__parameters' mapping")
        values.update(flatten(section.get("ros__parameters", {})))
    return values


def default_params_file() -> Path:
    """The project's parameter file with Table 5 of the paper (installed with actuation_core)."""
    here = Path(__file__).resolve().parent
    for candidate in (here.parent / "config" / "system.yaml",  # source tree / editable install
                      here.parents[3] / "share" / "actuation_core" / "config" / "system.yaml"):
        if candidate.is_file():
            return candidate
    try:  # installed in a ROS prefix
        from ament_index_python.packages import get_package_share_directory  # noqa: PLC0415

        return Path(get_package_share_directory("actuation_core")) / "config" / "system.yaml"
    except Exception as exc:  # pragma: no cover - depends on the install
        raise ParameterError(f"cannot find actuation_core/config/system.yaml: {exc}") from None
