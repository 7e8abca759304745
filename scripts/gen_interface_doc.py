#!/usr/bin/env python3
"""Generate docs/interface.md, the interface reference, from the code, so the doc cannot drift.

    source scripts/env.sh && python scripts/gen_interface_doc.py          # (re)write docs/interface.md
    source scripts/env.sh && python scripts/gen_interface_doc.py --check  # exit 1 if it is out of date

Sources, all read at generation time:

- topics and their QoS: ``actuation_core.topics.TOPICS`` and the QoS profile every node builds from it
  (``actuation_core.ros.qos``);
- services: ``actuation_core.topics.SERVICES``, completed by ``_SERVICES_NOT_IN_TOPICS`` below for services
  the nodes create but the table lacks (a warning names them), and checked against the
  ``create_service`` calls in the node sources;
- message and service fields: ``interfaces/msg/*.msg`` and ``interfaces/srv/*.srv`` of this repository
  (their comments carry the units), other packages' definitions from the ament index;
- parameters: exactly the ``Spec`` tuples each node passes to ``declare_and_validate`` (the calls are
  read from the node sources and their arguments evaluated in the node module), with the values of
  ``actuation_core/config/system.yaml``; the recorder's from its docstring and its ``_param`` calls;
- the FCC section: ``sync_controller.demand.FCCDemand``'s docstring and ``FCC_SPECS``; its example is the
  README's minimal FCC (section "Connecting your own FCC").

Needs the project venv (the node modules import rclpy). Raises, naming what to update here, when
the code is declared in a way this script does not understand, rather than writing a wrong doc.
"""
from __future__ import annotations

import argparse
import ast
import difflib
import importlib
import inspect
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "interface.md"
SYSTEM_YAML = ROOT / "actuation_core" / "config" / "system.yaml"
REGEN = "source scripts/env.sh && python scripts/gen_interface_doc.py"

#: services the nodes create that ``actuation_core.topics.SERVICES`` does not list (yet):
#: name -> (type, server node, purpose). Entries present in SERVICES are taken from there.
_SERVICES_NOT_IN_TOPICS: dict = {}

#: ROS node name -> module whose source creates the node's parameters and services
NODE_MODULES = {
    "ha_plant": "ha_plant.node",
    "eha_plant": "eha_plant.node",
    "surface_plant": "surface_plant.node",
    "sync_controller": "sync_controller.node",
}
#: processes that create services but declare no parameters through declare_and_validate (their services only)
SERVICE_ONLY_MODULES = {"recorder": "bags.recorder"}
NODE_PURPOSE = {
    "ha_plant": "the HA servo-valve loop, Eqs. (1)-(2)",
    "eha_plant": "the EHA motor-pump loop, Eqs. (3)-(4)",
    "surface_plant": "the control surface, Eq. (5), the air load and the simulation master (/clock, lock-step)",
    "sync_controller": "the controller; it also declares the `ha.`/`eha.` specs as the nominal models of its "
                       "model-based parts (by default the same `/**` values the plants read)",
}
RECORDER_MODULE = "bags.recorder"
#: nodes that declare plain ROS parameters (no Spec), documented in their module docstring as
#: ``Parameters: ``name`` (meaning), ...``
PLAIN_NODES = {"fcc_emulator": ("actuation_bringup.fcc_emulator", "actuation_bringup")}
#: sources whose declare_parameter calls are covered above (the Spec path, the recorder, PLAIN_NODES)
_COVERED = {"actuation_core/actuation_core/ros.py", "bags/bags/recorder.py",
            "actuation_bringup/actuation_bringup/fcc_emulator.py"}

README = ROOT / "README.md"
#: the README section whose first ``python`` block is the minimal FCC (one copy, run by tests/test_fcc_contract.py)
FCC_EXAMPLE_SECTION = "### Connecting your own FCC"


def fcc_example() -> str:
    """The minimal FCC of the README."""
    text = README.read_text()
    if FCC_EXAMPLE_SECTION not in text:
        raise GenError(f"README.md has no section {FCC_EXAMPLE_SECTION!r} (the FCC example is taken from there)")
    blocks = re.findall(r"```python\n(.*?)```", text.split(FCC_EXAMPLE_SECTION, 1)[1].split("\n## ", 1)[0], flags=re.S)
    if not blocks:
        raise GenError(f"README.md, {FCC_EXAMPLE_SECTION!r}: no ```python block (the minimal FCC)")
    return blocks[0]


class GenError(RuntimeError):
    """The code is organised in a way this generator does not understand: fix the generator or the code."""


def _warn(msg: str) -> None:
    print(f"gen_interface_doc: warning: {msg}", file=sys.stderr)


# ------------------------------------------------------------------------------------------- helpers
def cell(x: Any) -> str:
    """Text for a Markdown table cell."""
    return str(x).replace("\\", "\\\\").replace("|", "\\|").replace("\n", " ").strip()


def code(x: Any) -> str:
    s = str(x)
    return f"`` {s} ``" if "`" in s else f"`{s}`"


def table(head: list[str], rows: list[list[Any]]) -> list[str]:
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    out += ["| " + " | ".join(cell(c) for c in r) + " |" for r in rows]
    return out


def fmt_value(v: Any) -> str:
    if v is None:
        return "required"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(fmt_value(x) for x in v) + "]"
    return str(v)


def anchor(text: str) -> str:
    """GitHub's heading anchor."""
    s = re.sub(r"[^\w\- ]", "", text.strip().lower())
    return s.replace(" ", "-")


# ------------------------------------------------------------------------------- .msg / .srv files
@dataclass
class Field:
    type: str
    name: str
    comment: str
    value: str | None = None  # constants only

    @property
    def unit(self) -> str:
        return " or ".join(re.findall(r"\[([^\[\]]+)\]", self.comment))


@dataclass
class Definition:
    name: str          # "interfaces/msg/ActuatorState"
    source: str        # where it was read, relative to the repo or "ament index"
    description: str
    sections: list[tuple[list[Field], list[Field]]] = field(default_factory=list)  # (constants, fields)


_LINE = re.compile(r"^(?P<type>[\w/]+(?:\[[^\]]*\])?)\s+(?P<name>\w+)"
                   r"(?:\s*=\s*(?P<value>[^#]*?))?(?:\s+(?P<default>[^#\s][^#]*?))?\s*(?:#\s?(?P<comment>.*))?$")


def parse_definition(name: str, text: str, source: str) -> Definition:
    parts = re.split(r"^---\s*$", text, flags=re.M)
    desc: list[str] = []
    sections = []
    for i, part in enumerate(parts):
        consts: list[Field] = []
        fields: list[Field] = []
        started = False
        last: Field | None = None
        for raw in part.splitlines():
            line = raw.strip()
            if not line or line.startswith("#"):
                if line.startswith("#") and not started and i == 0:
                    desc.append(line.lstrip("#").strip())
                elif line.startswith("#") and last is not None and raw[:1].isspace():
                    last.comment = f"{last.comment} {line.lstrip('#').strip()}".strip()  # indented continuation
                else:
                    last = None
                continue
            started = True
            m = _LINE.match(line)
            if not m:
                raise GenError(f"{source}: cannot parse line {raw!r}")
            f = last = Field(m["type"], m["name"], (m["comment"] or "").strip(), m["value"])
            (consts if f.value is not None else fields).append(f)
        sections.append((consts, fields))
    description = " ".join(d for d in desc if d).strip()
    return Definition(name, source, description, sections)


def _share_dir(pkg: str) -> Path:
    try:
        from ament_index_python.packages import get_package_share_directory  # noqa: PLC0415

        return Path(get_package_share_directory(pkg))
    except Exception:  # noqa: BLE001 - fall back on the venv prefix
        d = Path(sys.prefix) / "share" / pkg
        if d.is_dir():
            return d
        raise GenError(f"cannot find the definitions of package {pkg!r}: run inside the venv ({REGEN})") from None


def load_definition(type_name: str) -> Definition:
    pkg, sub, cls = type_name.split("/")
    if pkg == "interfaces":
        path = ROOT / "interfaces" / sub / f"{cls}.{sub}"
        source = path.relative_to(ROOT).as_posix()
    else:
        path = _share_dir(pkg) / sub / f"{cls}.{sub}"
        source = f"{pkg} (installed, ament index)"
    if not path.is_file():
        raise GenError(f"definition of {type_name} not found at {path}")
    return parse_definition(type_name, path.read_text(), source)


def render_definition(d: Definition, used_by: list[str]) -> list[str]:
    out = [f"### {code(d.name)}", ""]
    if d.description:
        out += [d.description, ""]
    out += [f"Used by: {', '.join(code(u) for u in used_by)}. Source: {code(d.source)}.", ""]
    labels = ["Request", "Response"] if len(d.sections) == 2 else [""]
    for label, (consts, fields) in zip(labels, d.sections):
        if label:
            out += [f"**{label}**", ""]
        if consts:
            out += table(["constant", "type", "value", "meaning"],
                         [[code(c.name), code(c.type), code(c.value), c.comment] for c in consts]) + [""]
        if fields:
            out += table(["field", "type", "unit", "comment"],
                         [[code(f.name), code(f.type), f.unit, f.comment] for f in fields]) + [""]
        elif not consts:
            out += ["(empty)", ""]
    return out


# --------------------------------------------------------------------------------------- services
def service_sources() -> dict[str, tuple[str, str]]:
    """``create_service`` calls in the node sources: service name -> (type class name, node). The name is a
    literal or a module-level string constant of the same module."""
    found: dict[str, tuple[str, str]] = {}
    for node, modname in {**NODE_MODULES, **SERVICE_ONLY_MODULES}.items():
        mod = importlib.import_module(modname)
        tree = ast.parse(Path(inspect.getsourcefile(mod)).read_text())
        calls = sorted((c for c in ast.walk(tree) if isinstance(c, ast.Call)), key=lambda c: (c.lineno, c.col_offset))
        for call in calls:
            if (isinstance(call.func, ast.Attribute)
                    and call.func.attr == "create_service"):
                arg = call.args[1] if len(call.args) >= 2 else None
                if isinstance(arg, ast.Constant):
                    name = arg.value
                elif isinstance(arg, ast.Name) and isinstance(getattr(mod, arg.id, None), str):
                    name = getattr(mod, arg.id)
                else:
                    raise GenError(f"{modname}: create_service with a non-literal name: {ast.unparse(call)}")
                found[name] = (ast.unparse(call.args[0]), node)
    return found


def services() -> tuple[dict[str, tuple[str, str, str]], list[str]]:
    """Every service: name -> (type, node, purpose); and the names missing from topics.SERVICES."""
    from actuation_core.topics import SERVICES  # noqa: PLC0415

    created = service_sources()
    out: dict[str, tuple[str, str, str]] = {}
    missing = []
    for name in created:  # in node order, then source order
        if name in SERVICES:
            out[name] = tuple(SERVICES[name])
        elif name in _SERVICES_NOT_IN_TOPICS:
            out[name] = _SERVICES_NOT_IN_TOPICS[name]
            missing.append(name)
        else:
            raise GenError(f"{created[name][1]} creates service {name} which neither actuation_core.topics.SERVICES "
                           f"nor _SERVICES_NOT_IN_TOPICS in {Path(__file__).name} describes")
        typ, node, _ = out[name]
        cls, src_node = created[name]
        if typ.rsplit("/", 1)[1] != cls or node != src_node:
            raise GenError(f"service {name}: the table says {typ} on {node}, the source creates {cls} on {src_node}")
    for name in SERVICES:
        if name not in created:
            raise GenError(f"actuation_core.topics.SERVICES lists {name}, but no node creates it")
    if missing:
        _warn("services not in actuation_core.topics.SERVICES (described from this script's table): "
              + ", ".join(missing))
    return out, missing


# ------------------------------------------------------------------------------------- parameters
@dataclass
class Group:
    label: str          # where the specs are defined, e.g. "sync_controller.demand.DEMAND_SPECS"
    prefix: str
    specs: tuple
    live: frozenset = frozenset()   # names (without prefix) the running node applies when set; the rest read-only


def _import_map(tree: ast.Module, modname: str) -> dict[str, str]:
    """Local name -> ``module.name`` for the ``from X import Y [as Z]`` statements of a module."""
    out = {}
    for st in tree.body:
        if isinstance(st, ast.ImportFrom) and st.module and st.level == 0:
            for a in st.names:
                out[a.asname or a.name] = f"{st.module}.{a.name}"
    return out


def _operands(expr: ast.expr) -> list[ast.expr]:
    if isinstance(expr, ast.BinOp) and isinstance(expr.op, ast.Add):
        return _operands(expr.left) + _operands(expr.right)
    return [expr]


def _label(expr: ast.expr, imports: dict[str, str], modname: str) -> str:
    if isinstance(expr, ast.Name):
        return imports.get(expr.id, f"{modname}.{expr.id}")
    if isinstance(expr, ast.Call) and isinstance(expr.func, ast.Name) and not expr.args:
        return imports.get(expr.func.id, f"{modname}.{expr.func.id}") + "()"
    return ast.unparse(expr)


def _declared_groups(modname: str) -> list[Group]:
    """The spec groups module ``modname`` passes to ``declare_and_validate``, in declaration order."""
    mod = importlib.import_module(modname)
    path = Path(inspect.getsourcefile(mod))
    tree = ast.parse(path.read_text())
    imports = _import_map(tree, modname)
    groups = []
    calls = [c for c in ast.walk(tree) if isinstance(c, ast.Call) and isinstance(c.func, ast.Name)
             and c.func.id == "declare_and_validate"]
    for call in sorted(calls, key=lambda c: (c.lineno, c.col_offset)):
        if len(call.args) < 2:
            raise GenError(f"{modname}:{call.lineno}: declare_and_validate without specs")
        prefix, live = "", frozenset()
        for kw in call.keywords:
            if kw.arg == "prefix":
                if not isinstance(kw.value, ast.Constant):
                    raise GenError(f"{modname}:{call.lineno}: non-literal prefix {ast.unparse(kw.value)}")
                prefix = kw.value.value
            elif kw.arg == "live":
                if not isinstance(getattr(mod, "LIVE", None), dict):
                    raise GenError(f"{modname}:{call.lineno}: declare_and_validate(live=...) but the module has no "
                                   f"LIVE table (parameter name -> method) to document")
                live = frozenset(mod.LIVE)
        for op, where, names, label in _spec_operands(call.args[1], mod, imports, modname):
            specs = eval(compile(ast.Expression(op), where, "eval"), names)  # noqa: S307 - project code
            groups.append(Group(label, prefix, tuple(specs), live))
    return groups


def _spec_operands(expr: ast.expr, mod, imports: dict[str, str], modname: str):
    """``(operand, file, namespace, label)`` of each spec group summed in ``expr``; a name imported from a module
    where it is itself a sum (``sync_controller.specs.PARAMETER_SPECS``) is expanded into that sum's groups."""
    for op in _operands(expr):
        label = _label(op, imports, modname)
        if isinstance(op, ast.Name) and "." in label:
            src_mod, _, name = label.rpartition(".")
            inner = importlib.import_module(src_mod)
            tree = ast.parse(Path(inspect.getsourcefile(inner)).read_text())
            value = next((st.value for st in tree.body if isinstance(st, ast.Assign)
                          and any(isinstance(t, ast.Name) and t.id == name for t in st.targets)), None)
            if value is not None and len(_operands(value)) > 1:
                yield from _spec_operands(value, inner, _import_map(tree, src_mod), src_mod)
                continue
        yield op, str(Path(inspect.getsourcefile(mod))), vars(mod), label


def _actuator_groups(modname: str) -> list[Group]:
    """ha_plant/eha_plant: ``ActuatorNode(SPEC)`` declares ``SPEC.specs`` with the prefix ``SPEC.name + '.'``."""
    mod = importlib.import_module(modname)
    from actuation_core import actuator_node  # noqa: PLC0415
    from actuation_core.integrity import RUN_SPECS  # noqa: PLC0415
    from actuation_core.plant_fault import fault_specs  # noqa: PLC0415

    tree = ast.parse(Path(inspect.getsourcefile(actuator_node)).read_text())
    calls = [ast.unparse(c) for c in ast.walk(tree) if isinstance(c, ast.Call) and isinstance(c.func, ast.Name)
             and c.func.id == "declare_and_validate"]
    if calls != ["declare_and_validate(self, spec.specs, prefix=f'{spec.name}.')",
                 "declare_and_validate(self, fault_specs(spec.faults))", "declare_and_validate(self, RUN_SPECS)"]:
        raise GenError(f"actuation_core.actuator_node declares its parameters as {calls}: update "
                       f"_actuator_groups in {Path(__file__).name}")
    spec = mod.SPEC
    imports = _import_map(ast.parse(Path(inspect.getsourcefile(mod)).read_text()), modname)
    label = next((imports.get(n, f"{modname}.{n}") for n, v in vars(mod).items() if v is spec.specs and n != "SPEC"),
                 f"{modname}.SPEC.specs")
    return [Group(label, f"{spec.name}.", tuple(spec.specs)),
            Group("actuation_core.plant_fault.fault_specs(SPEC.faults)", "", fault_specs(spec.faults)),
            Group("actuation_core.integrity.RUN_SPECS", "", RUN_SPECS)]


def node_parameters() -> dict[str, list[Group]]:
    from actuation_core.actuator_node import ActuatorSpec  # noqa: PLC0415

    out = {}
    for node, modname in NODE_MODULES.items():
        mod = importlib.import_module(modname)
        groups = _actuator_groups(modname) if isinstance(getattr(mod, "SPEC", None), ActuatorSpec) \
            else _declared_groups(modname)
        if not groups:
            raise GenError(f"{modname} declares no parameters through declare_and_validate")
        names = [g.prefix + s.name for g in groups for s in g.specs]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise GenError(f"{node} would declare {', '.join(dup)} twice (rclpy refuses that at start)")
        out[node] = groups
    return out


def yaml_values() -> dict[str, dict[str, Any]]:
    from actuation_core.params import load_section  # noqa: PLC0415

    return {node: load_section(SYSTEM_YAML, node) for node in NODE_MODULES}


def recorder_parameters() -> list[tuple[str, Any, str]]:
    """(name, default in the code, its documentation) of every recorder parameter, in declaration order."""
    mod = importlib.import_module(RECORDER_MODULE)
    tree = ast.parse(Path(inspect.getsourcefile(mod)).read_text())
    code_defaults: dict[str, Any] = {}
    calls = sorted((c for c in ast.walk(tree) if isinstance(c, ast.Call)), key=lambda c: (c.lineno, c.col_offset))
    for c in calls:
        if isinstance(c.func, ast.Name) and c.func.id == "_param":
            if len(c.args) != 3 or not isinstance(c.args[1], ast.Constant):
                raise GenError(f"{RECORDER_MODULE}:{c.lineno}: _param call not understood: {ast.unparse(c)}")
            code_defaults[c.args[1].value] = eval(compile(ast.Expression(c.args[2]), "<default>", "eval"),  # noqa: S307
                                                  {"__builtins__": {}, **vars(mod)})  # a module constant as default
    doc = mod.__doc__ or ""
    m = re.search(r"^Parameters\n-+\n(.*?)(?:\n\n(?=\S)(?!\w+ : )|\Z)", doc, flags=re.S | re.M)
    if not m:
        raise GenError(f"{RECORDER_MODULE}: no 'Parameters' section in the docstring")
    entries: dict[str, list[str]] = {}
    current = None
    for line in m.group(1).splitlines():
        h = re.match(r"^(\w+) : (.*)$", line)
        if h:
            current = h.group(1)
            entries[current] = [h.group(2).strip()]
        elif current and line.strip():
            entries[current].append(line.strip())
    if set(entries) != set(code_defaults):
        raise GenError(f"{RECORDER_MODULE}: the docstring documents {sorted(entries)} but the code declares "
                       f"{sorted(code_defaults)}")
    def joined(lines: list[str]) -> str:
        head, rest = lines[0], " ".join(lines[1:])
        return head if not rest else f"{head} {rest}" if head.endswith(",") else f"{head}. {rest}"

    return [(name, default, joined(entries[name])) for name, default in code_defaults.items()]


def plain_parameters(modname: str) -> list[tuple[str, str, str]]:
    """(name, default, meaning) of a node that calls ``declare_parameter("name", default)`` itself."""
    mod = importlib.import_module(modname)
    tree = ast.parse(Path(inspect.getsourcefile(mod)).read_text())
    calls = sorted((c for c in ast.walk(tree) if isinstance(c, ast.Call) and isinstance(c.func, ast.Attribute)
                    and c.func.attr == "declare_parameter"), key=lambda c: (c.lineno, c.col_offset))
    declared = []
    for c in calls:
        if not c.args or not isinstance(c.args[0], ast.Constant):
            raise GenError(f"{modname}:{c.lineno}: declare_parameter with a non-literal name")
        d = c.args[1] if len(c.args) > 1 else None
        try:
            default = code(repr(ast.literal_eval(d))) if d is not None else "**required**"
        except ValueError:
            default = "computed: " + code(ast.unparse(d))
        declared.append((c.args[0].value, default))
    docs = dict(re.findall(r"``(\w+)`` \(([^()]*)\)", " ".join((mod.__doc__ or "").split())))
    undocumented = [n for n, _ in declared if n not in docs]
    if undocumented:
        raise GenError(f"{modname} declares {undocumented} but its docstring's 'Parameters: ``name`` (meaning)' "
                       f"list does not document them")
    return [(n, d, docs[n]) for n, d in declared]


def uncovered_parameter_sources() -> list[str]:
    """Project sources that declare ROS parameters in a way this generator does not read."""
    out = []
    for pkg in sorted(p for p in ROOT.iterdir() if (p / "setup.py").is_file() and (p / p.name).is_dir()):
        for path in sorted((pkg / pkg.name).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel not in _COVERED and re.search(r"\.declare_parameters?\(", path.read_text()):
                out.append(rel)
    return out


def render_node_parameters(node: str, groups: list[Group], yaml_vals: dict[str, Any]) -> tuple[list[str], list[str]]:
    """Lines of the node's parameter section and the required parameters the file lacks."""
    out = [f"### {code(node)}", "", NODE_PURPOSE.get(node, ""), ""]
    missing = []
    for g in groups:
        title = f"`{g.prefix}` + {code(g.label)}" if g.prefix else code(g.label)
        out += [f"From {title}:", ""]
        if not g.specs:
            out += ["(none yet)", ""]
            continue
        rows = []
        for s in g.specs:
            name = g.prefix + s.name
            in_file = yaml_vals.get(name)
            if s.default is None and in_file is None:
                missing.append(f"{node}: {name}")
            rows.append([code(name), s.kind.__name__, fmt_value(s.default) if s.default is not None else "**required**",
                         "" if in_file is None else fmt_value(in_file), s.unit, s.range_text(),
                         "live" if s.name in g.live else "start", s.description])
        out += table(["parameter", "type", "default", "system.yaml", "unit", "accepted", "applies", "meaning"],
                     rows) + [""]
    return out, missing


# ------------------------------------------------------------------------------------------ topics
def qos_columns(t) -> tuple[str, str, str, str]:
    from actuation_core.ros import qos  # noqa: PLC0415
    from rclpy.duration import Infinite  # noqa: PLC0415

    p = qos(t)
    rel = p.reliability.name.lower()
    dur = p.durability.name.lower()
    dl = p.deadline
    ns = dl.nanoseconds if hasattr(dl, "nanoseconds") else int(dl)
    deadline = "none" if ns == 0 or dl == Infinite else f"{ns * 1e-9:g} s"
    return rel, dur, f"{p.history.name.lower()} {p.depth}", deadline


# ------------------------------------------------------------------------------------------ the doc
def integrity_section() -> list[str]:
    """Run ids, what each node accepts, what it reports (actuation_core.integrity, the topic table)."""
    from actuation_core.integrity import FAULT_KINDS, MAX_NODES, MAX_STEP  # noqa: PLC0415
    from actuation_core.ros import Guard  # noqa: PLC0415
    from actuation_core.topics import LOCKSTEP_DEPTH, TOPICS  # noqa: PLC0415

    owners = [[code(t.name), " and ".join(t.publishers)] for t in TOPICS if t.publisher.endswith(("_plant", "controller"))]
    L = [
        "## Run integrity",
        "",
        "Every run has a **run id** (`uint64`), drawn by `surface_plant` at every start: the upper 32 bits identify "
        "the `surface_plant` process (random at its start), the lower 32 bits the run (random at every start). "
        "Every lock-step message carries it (`run_id`), and so do `/sim/status`, the answer of `/sim/start` and "
        "every `/faults` event, so a bag's traffic and events can be told apart by run. A node adopts the id of "
        "the start of a run (`InterfaceTrajectory` with nodes = 0 for the actuators, the first samples of a run "
        "-- seq 0 at t = 0 -- for the controller) if it is in no run yet or the start comes from its own master "
        "(same upper 32 bits); it refuses the start of another master's run (another run on the domain), a second "
        "start of its current run and a start of a run it was in before. The runner gives every node of its run "
        "the same random `run.master_id` (`surface_plant` then uses it as its own id, the others take runs of "
        "that master only, even as their first) and sends it in the `/sim/start` request (another master refuses "
        "the request; its own answers a repeat while the run it started runs with that run's id): runs forced "
        "onto one domain keep their own nodes, and each is reported `invalid` for the other's traffic.",
        "",
        "Within a run each node takes a lock-step message only if it has the run's id, is for the step the node "
        "is at (stamp and `seq`: the exchange is strictly in step, so no genuine message is ever ahead), comes "
        "once, has finite values and the run's layout (nodes per step, step length, at most "
        f"{MAX_NODES} nodes and {MAX_STEP:g} s). Anything else is rejected: counted, the first of each topic and "
        "reason logged with the publishers the graph shows on the topic, and reported on `/faults` "
        "(`rejected_message`, INVALID), then with its count at most once a second; each node logs a summary at "
        "the end of the run. Nothing of it can crash a node, end it or reset a run; discarding keeps the "
        "physics exact (the exchange waits for the genuine message). An actuator holds back a command stamped "
        "ahead of its step and rejects it once it has passed that step (or the run ends), unless it learns "
        "meanwhile that it was stood in for.",
        "",
        f"Once every {Guard.GRAPH_PERIOD:g} s (wall clock), and at every start, each node looks up the publishers "
        "of the topics it publishes; any publisher but these is reported on `/faults` (`foreign_publisher`, "
        "INVALID), once per endpoint and run:",
        "",
    ]
    L += table(["topic", "may be published by (one endpoint each)"], owners)
    L += [
        "",
        "**What it cannot do.** rclpy on Jazzy gives no publisher identity with a message (its `MessageInfo` has "
        "no publisher GID, and the `EventsExecutor` the nodes run cannot deliver `MessageInfo` at all), so a "
        "foreign message that copies this run's id, the step's stamp and `seq`, has finite values and arrives "
        "before the genuine one is taken. Its publisher is in the graph, and reported, so such a run never "
        "passes as nominal. A node that starts while another run on its domain is within its first "
        f"{LOCKSTEP_DEPTH} steps gets that run's start from the transient-local history and may join it unless "
        "its `run.master_id` names its own master (the runner sets it; it also gives each run a domain of its "
        "own).",
        "",
        "**A node that was stood in for does not come back.** Once `surface_plant` takes over a silent actuator "
        "(`sim.peer_timeout`), every trajectory names it in `stood_in`; the actuator, when it resumes, stays "
        "silent until the next run (`stood_in`, DEGRADED); its late messages are ignored by `surface_plant` and "
        "`sync_controller` (the one map it may have been publishing when it stalled can still reach a bag).",
        "",
        "**Non-finite physics.** A node whose own maths gives a non-finite value (state, force map, surface "
        "solution, command) sends nothing more in the run and reports it (`non_finite`, INVALID, naming the node "
        "and the quantity); `surface_plant` then stops the run as FAILED with that reason. The parameter ranges "
        "are finite and physical, so most such values are refused at start (exit code 2).",
        "",
        "Events on `/faults` (`FaultEvent.kind`) and the severity each carries (the run's verdict is the worst "
        "over the run):",
        "",
    ]
    L += table(["kind", "severity", "reported by", "meaning"],
               [[code(k), sev, who, what] for k, (sev, who, what) in FAULT_KINDS.items()])
    return L + [""]


def verdict_section() -> list[str]:
    """The verdicts, their exit codes and every reason kind, from ``actuation_core.verdict``."""
    from actuation_core.verdict import EXIT_CODES, EXIT_USAGE, MEANING, REASONS, VERDICTS  # noqa: PLC0415

    L = [
        "## Run verdicts",
        "",
        "Every run of `run` (`actuation_bringup.runner`) ends with a verdict, the worst over its reasons: every "
        "`/faults` event of the run at its `severity`, and what the runner and the recorder find themselves. "
        "The runner prints it with every reason, publishes it once on `/run/verdict` "
        f"([{code('interfaces/msg/RunVerdict')}](#{anchor(code('interfaces/msg/RunVerdict'))}), recorded in the "
        "bag) and exits with its code. `analyze` checks each bag and reports the same verdicts with the same "
        "exit codes (the worst bag's); a bag without `/run/verdict` (e.g. from `ros2 bag record`) is judged by "
        "its checks alone. Exit code "
        f"{EXIT_USAGE} means bad input or usage: refused before anything ran.",
        "",
    ]
    L += table(["verdict", "exit code", "meaning"], [[code(v), EXIT_CODES[v], MEANING[v]] for v in VERDICTS])
    L += [
        "",
        "Reasons (`RunVerdict.reason_kind`; a reason of level `info` leaves a run nominal):",
        "",
    ]
    L += table(["kind", "level", "found by", "meaning"], [[code(k), lv, who, m] for k, (lv, who, m) in REASONS.items()])
    L += [
        "",
        "Injected faults (`--set NODE.fault.*`, `--kill NODE@T` of an actuator) make a run `degraded`, not "
        "`invalid`. The run id (`RunVerdict.run_id`) is the id the simulation master gives each run at its "
        "start (the `/sim/start` answer; 0 when the run never started); `/faults` events and lock-step messages "
        "that carry another run's id are traffic from outside the run (`invalid`).",
        "",
    ]
    return L


def generate() -> str:
    from actuation_core.topics import LOCKSTEP_DEPTH, TOPICS, by_name  # noqa: PLC0415
    from sync_controller.demand import FCC_SPECS, FCCDemand  # noqa: PLC0415

    srvs, srv_missing = services()
    params = node_parameters()
    yvals = yaml_values()
    rec = recorder_parameters()

    L: list[str] = [
        "# Interface reference",
        "",
        f"<!-- Generated by scripts/gen_interface_doc.py from the code. Do not edit: run `{REGEN}`. -->",
        "",
        "Everything another program needs to talk to the simulator: topics (with QoS), services, message",
        "fields with units, and every parameter of every node. Generated from the code "
        "(`actuation_core/actuation_core/topics.py`, `interfaces/msg`, `interfaces/srv`, the nodes' "
        "parameter specs and `actuation_core/config/system.yaml`); `tests/test_interface_doc.py` fails when "
        f"this file is out of date: regenerate it with `{REGEN}`.",
        "",
        "Conventions: SI units throughout; every `header.stamp` is simulated time (`/clock`, published by "
        "`surface_plant`) unless said otherwise; a `seq` field is incremented by one per message from one "
        "publisher and starts at 0, so a gap is a lost message.",
        "",
        "- [Topics](#topics)",
        "- [Services](#services)",
        "- [Run integrity](#run-integrity)",
        "- [Run verdicts](#run-verdicts)",
        "- [Messages](#messages)",
        "- [Parameters](#parameters)",
        "- [Connect your own FCC](#connect-your-own-fcc)",
        "",
        "## Topics",
        "",
    ]
    rows = []
    for t in TOPICS:
        rel, dur, hist, deadline = qos_columns(t)
        rows.append([code(t.name), f"[{code(t.type)}](#{anchor(code(t.type))})", t.publisher, t.rate, rel, dur,
                     hist, deadline, "yes" if t.sequenced else "no", t.description])
    L += table(["topic", "type", "publisher", "rate", "reliability", "durability", "history", "deadline", "seq",
                "purpose"], rows)
    L += [
        "",
        f"Rates are per simulated second. QoS as every node of the project builds it (`actuation_core.ros.qos`). "
        f"The lock-step topics keep {LOCKSTEP_DEPTH} samples (one second at 1 kHz) with transient-local "
        "durability: a subscriber that matches a moment late at start-up still gets the first samples, and a "
        "briefly slow recorder never loses one. The DDS deadline and liveliness lease of `/ha/state` and "
        "`/eha/state` (wall-clock time) are diagnostics in the controller's log only: the alive flags of "
        "`/controller/status`, the active/passive fallback (`watchdog.periods`) and the FCC deadlines of "
        "`/fcc/demand` act on simulated time (see [Connect your own FCC]"
        "(#connect-your-own-fcc)).",
        "",
        "## Services",
        "",
    ]
    L += table(["service", "type", "server", "purpose"],
               [[code(n), f"[{code(typ)}](#{anchor(code(typ))})", node, purpose]
                for n, (typ, node, purpose) in srvs.items()])
    L += [""]
    if srv_missing:
        L += [f"Not yet in `actuation_core.topics.SERVICES` (described by the generator): "
              f"{', '.join(code(n) for n in srv_missing)}.", ""]
    L += [
        "`/sim/start` begins a new run at t = 0 with a new run id, in any state but RUNNING (also after FINISHED or "
        "FAILED: no `/sim/reset` needed), and answers its id. `duration` 0 runs `sim.duration` (the parameter, "
        "whatever an earlier start asked for); a duration that is not finite or outside `sim.duration`'s range is "
        "refused with a one-line reason naming that range. Until the lock-step graph is complete it fails, naming "
        "every node and topic not connected yet. `/sim/stop` ends a running run early (state FINISHED, message "
        "'stopped by request at ...', a DEGRADED `stopped_early` event on `/faults`). `/sim/reset` while RUNNING "
        "is refused ('call /sim/stop first': a reset would end the run without saying so); otherwise it returns "
        "to WAITING.",
        "",
    ]
    L += integrity_section()
    L += verdict_section()
    L += [
        "## Messages",
        "",
        "`std_msgs/Header header` is `builtin_interfaces/Time stamp` and `string frame_id`.",
        "",
    ]
    used: dict[str, list[str]] = {}
    for t in TOPICS:
        used.setdefault(t.type, []).append(t.name)
    for n, (typ, _, _) in srvs.items():
        used.setdefault(typ, []).append(n)
    for typ, users in used.items():
        L += render_definition(load_definition(typ), users)

    L += [
        "## Parameters",
        "",
        "ROS parameters, SI units. Every node refuses to start (exit code 2) on a missing, non-numeric, NaN or "
        "out-of-range value and names the parameter and its accepted range. Parameters without a default are "
        "required: the project's file `actuation_core/config/system.yaml` (installed as "
        "`share/actuation_core/config/system.yaml`) sets them under `/**` for every node; column "
        "*system.yaml* shows the value that file gives the node. Pass it with `--ros-args --params-file FILE`, "
        "override single values with `-p name:=value`. Column *applies*: `live` parameters can be changed while "
        "the node runs (`ros2 param set`, checked against the same range; a refused value leaves the old one and "
        "says why), `start` ones are read-only (their descriptor says so; set them at start). Every node also has "
        "ROS's own `use_sim_time`, which none of them needs: they take time from the stamps of the messages they get "
        "(`surface_plant` publishes `/clock` for FCCs and tools; the FCC emulator runs with it).",
        "",
    ]
    missing_required = []
    for node, groups in params.items():
        lines, missing = render_node_parameters(node, groups, yvals[node])
        L += lines
        missing_required += missing
    if missing_required:
        _warn("required parameters that system.yaml does not set: " + ", ".join(missing_required))
        L += ["**Required but not set in system.yaml:** " + ", ".join(code(m) for m in missing_required), ""]
    declared = {n: {g.prefix + s.name for g in groups for s in g.specs} for n, groups in params.items()}
    every = set().union(*declared.values())
    unknown = sorted(k for node in yvals for k in yvals[node]
                     if k not in declared[node] and k not in every) if yvals else []
    if unknown:
        _warn("system.yaml sets parameters no node declares: " + ", ".join(sorted(set(unknown))))
        L += ["**system.yaml sets parameters no node declares:** "
              + ", ".join(code(u) for u in sorted(set(unknown))), ""]
    L += [
        f"### {code('recorder')} (package `bags`)",
        "",
        "Records every topic (raw CDR) into a rosbag2/MCAP bag. Parameters as documented in "
        f"`{RECORDER_MODULE}` (defaults from its code):",
        "",
    ]
    L += table(["parameter", "default (code)", "type, accepted values and meaning (docstring)"],
               [[code(n), "**required**" if "(required)" in doc else code(repr(d) if d == "" else fmt_value(d)), doc]
                for n, d, doc in rec])
    L += [""]
    for node, (modname, pkg) in PLAIN_NODES.items():
        mod = importlib.import_module(modname)
        L += [f"### {code(node)} (package `{pkg}`)", "", (mod.__doc__ or "").strip().split("\n\n")[0]
              .replace("\n", " "), ""]
        L += table(["parameter", "default (code)", "meaning (docstring)"],
                   [[code(n), d, m] for n, d, m in plain_parameters(modname)])
        L += [""]
    uncovered = uncovered_parameter_sources()
    if uncovered:
        _warn("sources that declare parameters this doc does not cover: " + ", ".join(uncovered))
        L += ["**Not covered by this reference yet** (they declare ROS parameters the generator does not read): "
              + ", ".join(code(u) for u in uncovered), ""]

    from sync_controller.node import INTAKE_PER_STEP  # noqa: PLC0415

    demand = by_name("/fcc/demand")
    rel, dur, hist, deadline = qos_columns(demand)
    fcc_specs = {s.name: s for s in FCC_SPECS}
    status_def = load_definition("interfaces/msg/ControllerStatus")
    consts = [c for c in status_def.sections[0][0] if c.name.startswith("FCC_")]
    L += [
        "## Connect your own FCC",
        "",
        f"A flight-control computer commands the surface position on {code(demand.name)} "
        f"([{code(demand.type)}](#{anchor(code(demand.type))}): `header.stamp`, `seq`, `position` in m, "
        "`source`).",
        "",
        f"1. Start `sync_controller` with `-p demand.source:=topic` (the default `internal` uses the built-in "
        "step profile and ignores the topic).",
        f"2. Publish with a QoS that matches the controller's subscription ({rel}, {dur}, {hist}): the publisher "
        + ("must be **reliable** (a best-effort publisher does not match a reliable subscription); "
           if rel == "reliable" else "may be reliable or best effort; ")
        + ("volatile or transient-local durability both match. " if dur == "volatile"
           else "its durability must be transient-local. ")
        + f"Give the writer the same depth ({demand.depth}): a keep-last writer drops its oldest "
        "unacknowledged demand when its history is full, and the controller counts it as lost.",
        "3. Run with `use_sim_time:=true` so that the node's clock, its timers and its stamps follow `/clock` "
        "(simulated time, published by `surface_plant`); a wall-clock stamp is rejected with a reason naming "
        "`/clock`. A zero stamp stands for the time of reception.",
        "4. Set `source` to your FCC's name and `seq` to 0, then +1 per demand.",
        "5. Watch `/controller/status` "
        f"([{code('interfaces/msg/ControllerStatus')}](#{anchor(code('interfaces/msg/ControllerStatus'))})): "
        "the FCC state, the FCC in control and its last seq, the demand in use and its target, the counts of "
        "accepted, rejected and lost demands, the last rejection reason and the last rejected source.",
        "6. Start a scripted profile only once the status reports `FCC_OK`: demands sent before DDS discovery "
        "has matched the controller's subscription are lost (measured: up to 0.95 s of simulated time). "
        "Until then, send the profile's first value (the example `fcc_emulator` does this).",
        "",
        f"The controller takes the demands received up to each control step (at most {INTAKE_PER_STEP} per step, "
        f"so a flooding FCC cannot stall the lock-step; the rest wait in its intake of {demand.depth}) and uses "
        "them from that step on: a demand is received at the simulated time of the step that uses it. Rules "
        "(`sync_controller.demand.FCCDemand`):",
        "",
        "> " + "\n> ".join(inspect.getdoc(FCCDemand).splitlines()),
        "",
    ]
    L += table(["parameter of sync_controller", "default", "accepted", "meaning"],
               [[code(s.name), fmt_value(s.default), s.range_text(), s.description] for s in fcc_specs.values()])
    L += [
        "",
        "Deadline behaviour, as reported in `ControllerStatus.fcc` (timeouts in simulated time, counted from "
        "the reception of the last valid demand; the e_f of the ramps and the closed-loop bandwidth are in "
        "[fcc_response.md](fcc_response.md)):",
        "",
    ]
    L += table(["fcc", "value", "meaning"], [[code(c.name), c.value, c.comment] for c in consts])
    L += [
        "",
        "With `demand.lockstep: true` every control step waits for the FCC's demand stamped with its time "
        "(deterministic FCC-in-the-loop; the FCC answers each `/surface/state` sample); for an FCC on another "
        "computer, see the network mode (`actuation_core/actuation_core/dds.py`, README).",
        "",
        "A minimal FCC in Python (rclpy), a 0.02 m sine at 0.5 Hz from `FCC_OK` on (the README's, run by "
        "`tests/test_fcc_contract.py`):",
        "",
        "```python",
        fcc_example().rstrip("\n"),
        "```",
        "",
        "`actuation_bringup/actuation_bringup/fcc_emulator.py` is a fuller example (scripted profile, live force "
        "fighting, summary, lock-step).",
        "",
    ]
    return "\n".join(L)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="do not write; exit 1 if the file is out of date")
    ap.add_argument("--output", type=Path, default=DOC, help=f"default {DOC.relative_to(ROOT)}")
    a = ap.parse_args(argv)
    try:
        text = generate()
    except GenError as exc:
        print(f"gen_interface_doc: ERROR: {exc}", file=sys.stderr)
        return 2
    old = a.output.read_text() if a.output.is_file() else ""
    if a.check:
        if old == text:
            return 0
        sys.stderr.writelines(difflib.unified_diff(old.splitlines(True), text.splitlines(True),
                                                   str(a.output), "generated", n=1))
        print(f"gen_interface_doc: {a.output} is out of date: run `{REGEN}`", file=sys.stderr)
        return 1
    if old != text:
        a.output.parent.mkdir(parents=True, exist_ok=True)
        a.output.write_text(text)
        print(f"gen_interface_doc: wrote {a.output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
