"""The launch files of actuation_bringup: checked statically without launch, and run where ros2 launch exists.

Static: every file parses; every package and executable resolves through the ament index (as
``ros2 launch`` resolves them); every parameter file exists for every value of its arguments (each
scenario); every ``$(var X)`` / ``LaunchConfiguration`` is a declared argument; every parameter a
launch file sets is one its node declares; the Python and XML files declare the same arguments with
the same defaults and start the same nodes. Run: with ``ros2`` on PATH (a full ROS 2 install; the
project does not depend on it), each file is launched for a short run, recorded, and stopped with
SIGINT as Ctrl-C does: launch must not escalate to SIGTERM.
"""
from __future__ import annotations

import ast
import os
import re
import shutil
import signal
import subprocess
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from actuation_core.ros import loopback_env
from actuation_bringup.runner import free_domain_id, resolve_executable
from actuation_bringup.scenarios import FILE_SCENARIOS as SCENARIOS

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "actuation_bringup" / "launch"
PY_FILE, XML_FILE = LAUNCH / "system.launch.py", LAUNCH / "system.launch.xml"


def share(pkg: str) -> Path:
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory(pkg))


def declared_parameters(node: str) -> set[str]:
    """The parameter names node ``node`` declares (from its specs, the same ones the node declares)."""
    from actuation_core.params import Spec  # noqa: F401

    if node == "surface_plant":
        from ha_plant.model import SPECS as HA
        from eha_plant.model import SPECS as EHA
        from surface_plant.loads import LOAD_SPECS
        from surface_plant.model import SPECS
        from surface_plant.node import SIM_SPECS

        return {s.name for s in SPECS + LOAD_SPECS + SIM_SPECS} | {"ha." + s.name for s in HA} | \
            {"eha." + s.name for s in EHA} | {"use_sim_time"}
    if node == "sync_controller":
        from sync_controller.specs import PARAMETER_SPECS

        return {s.name for s in PARAMETER_SPECS} | {"use_sim_time", "ha.*", "eha.*"}
    if node == "recorder":
        return {"output", "topics", "compression", "time_base", "chunk_size", "chunk_interval", "executor",
                "summary", "reorder_window", "use_sim_time"}
    if node == "fcc_emulator":
        return {"profile", "summary", "start_delay", "wait_for_controller", "use_sim_time"}
    return {"use_sim_time"}


# ------------------------------------------------------------------------------------- XML file
def xml_model() -> tuple[dict[str, str], list[dict]]:
    root = ET.parse(XML_FILE).getroot()
    assert root.tag == "launch"
    args = {a.get("name"): a.get("default") for a in root.findall("arg")}
    nodes = [{"pkg": n.get("pkg"), "exec": n.get("exec"), "name": n.get("name"),
              "params": [(p.get("name"), p.get("value"), p.get("from")) for p in n.findall("param")],
              "cond": n.get("if") or n.get("unless")} for n in root.findall("node")]
    return args, nodes


def substitute(text: str, args: dict[str, str], **values: str) -> str:
    def var(m):
        name = m.group(1)
        assert name in args, f"$(var {name}) is not a declared argument of {XML_FILE.name}"
        return values.get(name, args[name])

    text = re.sub(r"\$\(var (\w+)\)", var, text)
    text = re.sub(r"\$\(find-pkg-share (\w+)\)", lambda m: str(share(m.group(1))), text)
    assert "$(" not in text, f"unresolved substitution in {text!r}"
    return text


def test_xml_launch_file_resolves():
    args, nodes = xml_model()
    assert nodes
    for arg, default in args.items():
        substitute(default, args)  # defaults resolve (find-pkg-share of an installed package)
    for n in nodes:
        resolve_executable(n["pkg"], n["exec"])
        if n["cond"] is not None:
            substitute(n["cond"], args)
        for name, value, source in n["params"]:
            if source is not None:
                for scenario in SCENARIOS:
                    path = Path(substitute(source, args, scenario=scenario))
                    assert path.is_file(), f"{n['name']}: parameter file {path} (scenario {scenario}) is missing"
            else:
                assert name in declared_parameters(n["name"]), f"{n['name']} does not declare parameter {name!r}"
                substitute(value, args)


# ---------------------------------------------------------------------------------- Python file
def py_model() -> tuple[dict[str, str], list[dict]]:
    tree = ast.parse(PY_FILE.read_text())
    args: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "ARGUMENTS" for t in node.targets):
            for elt in node.value.elts:
                name = elt.elts[0].value
                default = elt.elts[1]
                args[name] = default.value if isinstance(default, ast.Constant) else ast.unparse(default)
    nodes = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "Node":
            kw = {k.arg: k.value for k in node.keywords}
            nodes.append({"pkg": kw["package"].value, "exec": kw["executable"].value, "name": kw["name"].value,
                          "params": ast.unparse(kw.get("parameters", ast.List(elts=[]))),
                          "cond": ast.unparse(kw["condition"]) if "condition" in kw else None})
    used = {n.slice.value for n in ast.walk(tree) if isinstance(n, ast.Subscript) and isinstance(n.value, ast.Name)
            and n.value.id == "var"}
    unknown = used - set(args)
    assert not unknown, f"{PY_FILE.name} uses undeclared launch arguments {unknown}"
    for n in ast.walk(tree):
        if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "FindPackageShare":
            share(n.args[0].value)
    return args, nodes


def test_python_launch_file_resolves():
    args, nodes = py_model()
    for n in nodes:
        resolve_executable(n["pkg"], n["exec"])
        for name in re.findall(r"'([\w.]+)':", n["params"]):
            assert name in declared_parameters(n["name"]), f"{n['name']} does not declare parameter {name!r}"
    assert (share("actuation_core") / "config" / "system.yaml").is_file()
    for scenario in SCENARIOS:
        assert (share("actuation_core") / "config" / "scenarios" / f"{scenario}.yaml").is_file()


def test_python_and_xml_launch_the_same_system():
    pa, pn = py_model()
    xa, xn = xml_model()
    assert list(pa) == list(xa), "the same arguments, in the same order"
    for name in pa:
        if "find-pkg-share" not in xa[name]:
            assert pa[name] == xa[name], f"argument {name}: default {pa[name]!r} (py) vs {xa[name]!r} (xml)"
    key = lambda n: (n["pkg"], n["exec"], n["name"])  # noqa: E731
    assert sorted(map(key, pn)) == sorted(map(key, xn))


def test_launch_files_are_installed():
    for f in (PY_FILE, XML_FILE):
        installed = share("actuation_bringup") / "launch" / f.name
        assert installed.is_file(), f"{installed} (share/<pkg>/launch)"


# ------------------------------------------------------------------------------------------- run
@pytest.mark.parametrize("launch_file", [PY_FILE.name, XML_FILE.name])
def test_ros2_launch_runs_and_stops_clean(launch_file, tmp_path):
    ros2 = shutil.which("ros2")
    if ros2 is None:
        pytest.skip("ros2 launch is not installed (a full ROS 2 install; the project does not depend on it): "
                    "the launch files are checked statically above")
    domain = free_domain_id()
    bag = tmp_path / "bag"
    env = loopback_env(domain)
    log = tmp_path / "launch.log"
    with open(log, "wb") as fh:
        p = subprocess.Popen([ros2, "launch", "actuation_bringup", launch_file, "scenario:=step", "duration:=0.5",
                              "record:=true", f"bag:={bag}"], env=env, stdout=fh, stderr=subprocess.STDOUT,
                             start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        try:
            deadline = time.monotonic() + 240
            while "finished 0.5 s" not in log.read_text(errors="replace"):
                assert p.poll() is None, log.read_text()[-3000:]
                assert time.monotonic() < deadline, log.read_text()[-3000:]
                time.sleep(0.2)
            time.sleep(1.0)
            p.send_signal(signal.SIGINT)  # Ctrl-C
            rc = p.wait(30)
        finally:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    text = log.read_text(errors="replace")
    assert rc == 0, text[-3000:]
    assert not re.search(r"SIGTERM|failed to terminate|Traceback|FATAL|process has died", text), text[-3000:]
    assert (bag / "metadata.yaml").is_file()
