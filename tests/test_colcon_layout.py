"""The whole repository builds with `colcon build` into the layout `ros2 run` expects.

A user with a full ROS 2 Jazzy install builds this repository with colcon; here colcon (colcon-core,
colcon-ros from the venv) builds a copy of every package, `interfaces` (ament_cmake + rosidl, against the
ament_cmake and rosidl wheels of requirements.txt) included, into a temporary build/install/log base.
The tests check, per package: the ament index marker, the installed package.xml, and every console
script of setup.py as an executable under lib/<pkg>/ (where `ros2 run` looks; not in bin/); and that
after `source install/setup.bash` the overlay takes precedence over the venv (ament index, Python
modules, the message libraries).
"""
from __future__ import annotations

import ast
import json
import os
import re
import shutil
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NODE_PACKAGES = ("actuation_core", "bags", "eha_plant", "ha_plant", "surface_plant", "sync_controller")
BUILD_TIMEOUT = 1200  # interfaces (rosidl, C and C++ type supports) takes one to four minutes on 2 cores


def _build_type(pkg_dir: Path) -> str | None:
    try:
        root = ET.parse(pkg_dir / "package.xml").getroot()
    except (OSError, ET.ParseError):
        return None
    bt = root.find("export/build_type")
    return bt.text.strip() if bt is not None and bt.text else "ament_cmake"


def ament_python_packages() -> list[str]:
    return sorted(p.name for p in ROOT.iterdir() if p.is_dir() and (p / "setup.py").is_file()
                  and _build_type(p) == "ament_python")


def console_scripts(setup_py: Path) -> list[tuple[str, str]]:
    """(executable, "module:function") of ``entry_points['console_scripts']`` in a setup.py."""
    tree = ast.parse(setup_py.read_text())
    for call in ast.walk(tree):
        if isinstance(call, ast.Call) and getattr(call.func, "id", None) == "setup":
            for kw in call.keywords:
                if kw.arg == "entry_points":
                    eps = ast.literal_eval(kw.value)
                    out = []
                    for line in eps.get("console_scripts", []):
                        name, target = (x.strip() for x in line.split("=", 1))
                        out.append((name, target))
                    return out
    return []


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory):
    """Build a copy of every package with colcon; return (install base, seconds, log)."""
    pytest.importorskip("colcon_core", reason="colcon is installed by scripts/setup (requirements.txt)")
    base = tmp_path_factory.mktemp("colcon")
    src = base / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "install", "log", "*.pyc")
    for pkg in ament_python_packages() + ["interfaces"]:
        shutil.copytree(ROOT / pkg, src / pkg, ignore=ignore, symlinks=True)
    env = dict(os.environ)
    env["COLCON_HOME"] = str(base / "colcon_home")  # no user defaults.yaml / mixins
    env.pop("COLCON_DEFAULTS_FILE", None)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    cmd = [sys.executable, "-m", "colcon", "--log-base", str(base / "log"), "build",
           "--base-paths", str(src), "--build-base", str(base / "build"), "--install-base", str(base / "install"),
           "--event-handlers", "desktop_notification-", "status-", "terminal_title-"]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, cwd=base, env=env, capture_output=True, text=True, timeout=BUILD_TIMEOUT)
    took = time.monotonic() - t0
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"colcon build failed (exit {proc.returncode}):\n{log[-4000:]}"
    return base / "install", took, log


def _prefix(install: Path, pkg: str) -> Path:
    layout = install / ".colcon_install_layout"
    merged = layout.is_file() and layout.read_text().strip() == "merged"
    return install if merged else install / pkg


def test_node_packages_are_ament_python():
    found = ament_python_packages()
    missing = [p for p in NODE_PACKAGES if p not in found]
    assert not missing, f"not ament_python packages (package.xml <export><build_type>): {missing}"
    for pkg in found:
        assert ET.parse(ROOT / pkg / "package.xml").getroot().findtext("name") == pkg, f"{pkg}: package.xml name"
        assert (ROOT / pkg / "resource" / pkg).is_file(), f"{pkg}: resource/{pkg} marker missing"


def test_colcon_builds_every_package(colcon_install):
    install, took, log = colcon_install
    print(f"colcon build of {len(ament_python_packages()) + 1} packages: {took:.1f} s")
    for pkg in ament_python_packages() + ["interfaces"]:
        assert f"Finished <<< {pkg}" in log, f"colcon did not build {pkg}:\n{log[-2000:]}"


OVERLAY_CHECK = """
import json, os, rclpy
from ament_index_python.packages import get_package_prefix
import interfaces.msg, sync_controller.node
rclpy.init()
node = rclpy.create_node('overlay_check')
pub = node.create_publisher(interfaces.msg.FaultEvent, '/overlay_check', 10)  # loads the C type support
pub.publish(interfaces.msg.FaultEvent(severity=interfaces.msg.FaultEvent.SEVERITY_INVALID))
print(json.dumps({'prefix': {p: get_package_prefix(p) for p in ('interfaces', 'sync_controller', 'surface_plant')},
                  'interfaces': interfaces.msg.__file__, 'sync_controller': sync_controller.node.__file__}))
"""


@pytest.mark.parametrize("shell_setup", ["source scripts/env.sh", ". .venv/bin/activate"])
def test_overlay_takes_precedence_over_the_venv(colcon_install, shell_setup, tmp_path):
    """After `source install/setup.bash` on top of the venv, everything comes from the overlay."""
    from actuation_core.ros import loopback_env  # noqa: PLC0415
    from actuation_bringup.runner import free_domain_id  # noqa: PLC0415

    install, _, _ = colcon_install
    script = tmp_path / "check.py"
    script.write_text(OVERLAY_CHECK)
    env = {k: v for k, v in loopback_env(free_domain_id()).items()
           if k not in ("AMENT_PREFIX_PATH", "PYTHONPATH", "VIRTUAL_ENV", "_ROS_WHEELS_BOOTSTRAP_COMPLETE")}
    cmd = f"cd {ROOT} && {shell_setup} && source {install}/setup.bash && python {script}"
    res = subprocess.run(["bash", "-c", cmd], env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    got = json.loads(res.stdout.strip().splitlines()[-1])
    for pkg, prefix in got["prefix"].items():
        assert Path(prefix).is_relative_to(install), f"{pkg} resolves to {prefix}, not the overlay {install}"
    for key in ("interfaces", "sync_controller"):
        assert Path(got[key]).is_relative_to(install), f"{key} imported from {got[key]}, not the overlay"


def test_pip_check_is_clean():
    """Every declared requirement of what scripts/setup installed is installed (`interfaces` included)."""
    res = subprocess.run([sys.executable, "-m", "pip", "check"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr


def test_interfaces_pins_match_requirements():
    """interfaces/pyproject.toml's build and run requirements are pinned identically in requirements.txt
    (the venv's colcon build uses the latter, pip's isolated build the former)."""
    import tomllib  # noqa: PLC0415

    meta = tomllib.loads((ROOT / "interfaces" / "pyproject.toml").read_text())
    wanted = meta["build-system"]["requires"] + meta["project"]["dependencies"]
    pins = {}
    for line in (ROOT / "requirements.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if "==" in line:
            name, version = line.split("==")
            pins[name.split("[")[0].strip().lower().replace("_", "-")] = version.strip()
    for req in wanted:
        name, version = req.split("==")
        key = name.split("[")[0].strip().lower().replace("_", "-")
        assert pins.get(key) == version.strip(), f"{req} (interfaces/pyproject.toml) is {pins.get(key)!r} in requirements.txt"


@pytest.mark.parametrize("pkg", NODE_PACKAGES)
def test_ros_layout(colcon_install, pkg):
    install, _, _ = colcon_install
    prefix = _prefix(install, pkg)
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / pkg
    assert marker.is_file(), f"ament index marker missing: {marker.relative_to(install)}"
    pxml = prefix / "share" / pkg / "package.xml"
    assert pxml.is_file(), f"package.xml not installed: {pxml.relative_to(install)}"
    assert pxml.read_text() == (ROOT / pkg / "package.xml").read_text()

    site = list(prefix.glob("lib/python3*/site-packages"))
    for name, target in console_scripts(ROOT / pkg / "setup.py"):
        exe = prefix / "lib" / pkg / name
        assert exe.is_file(), f"{pkg}: console script {name} not at {exe.relative_to(install)} (ros2 run looks there)"
        assert os.access(exe, os.X_OK), f"{exe.relative_to(install)} is not executable"
        assert not (prefix / "bin" / name).exists(), f"{pkg}: {name} installed in bin/ (setup.cfg install_scripts?)"
        module = target.split(":", 1)[0]
        rel = Path(*module.split("."))
        # the module is this package's, or one of a package it exec_depends on (actuation_core.entry: every
        # executable arms the stop flag there before importing its own module)
        deps = re.findall(r"<exec_depend>(\w+)</exec_depend>", pxml.read_text())
        sites = site + [s for d in deps if (install / d).is_dir() or _prefix(install, d) == install
                        for s in _prefix(install, d).glob("lib/python3*/site-packages")]
        assert any((s / rel.with_suffix(".py")).is_file() or (s / rel / "__init__.py").is_file() for s in sites), \
            f"{pkg}: console script {name} = {target}, but module {module} is not in the installed package or " \
            f"a package it exec_depends on"
