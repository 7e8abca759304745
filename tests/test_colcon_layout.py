"""The ament_python packages build with `colcon build` into the layout `ros2 run` expects.

A user with a full ROS 2 Jazzy install builds this repository with colcon; here colcon (colcon-core,
colcon-ros from the venv) builds a copy of the node packages into a temporary build/install/log base,
and the test checks, per package: the ament index marker, the installed package.xml, and every console
script of setup.py as an executable under lib/<pkg>/ (where `ros2 run` looks; not in bin/).

The `interfaces` package (ament_cmake + rosidl) is not built: colcon's cmake build needs a full ROS
install (ament_cmake on CMAKE_PREFIX_PATH through setup files the PyPI wheels do not ship). It is not
copied into the workspace either, so colcon treats it as an external dependency instead of demanding its
install/interfaces/share/interfaces/package.sh (what --packages-skip would do).
"""
from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NODE_PACKAGES = ("actuation_core", "bags", "eha_plant", "ha_plant", "surface_plant", "sync_controller")
BUILD_TIMEOUT = 300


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
    """Build a copy of the ament_python packages with colcon; return (install base, seconds, log)."""
    pytest.importorskip("colcon_core", reason="colcon is installed by scripts/setup (requirements.txt)")
    base = tmp_path_factory.mktemp("colcon")
    src = base / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "install", "log", "*.pyc")
    for pkg in ament_python_packages():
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
    print(f"colcon build of {len(ament_python_packages())} packages: {took:.1f} s")
    for pkg in ament_python_packages():
        assert f"Finished <<< {pkg}" in log, f"colcon did not build {pkg}:\n{log[-2000:]}"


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
        assert any((s / rel.with_suffix(".py")).is_file() or (s / rel / "__init__.py").is_file() for s in site), \
            f"{pkg}: console script {name} = {target}, but module {module} is not in the installed package"
