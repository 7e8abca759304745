"""Every command the README prints runs, as a reader would run it.

The README's ``sh`` code blocks are parsed at collection time, so a block added later is a new test
without touching this file. Each block runs in a fresh environment (no variable of this test run
leaks in: only PATH, HOME, LANG), after ``source scripts/env.sh`` as the README says, in a
temporary copy of the checkout: every top-level entry of the repository is a symbolic link, so the
commands find ``.venv`` and ``scripts`` where the README says they are, and the files they write
(``bags_out/``, ``runs/``, ...) land in the copy. The block runs as one ``bash -e`` script: a
failing command fails the test, with the block's output.

Skipped, with the reason in the skip message: the block for two hosts (network mode: run by
``tests/test_fcc_network.py`` between two network namespaces), the two full set-up commands
(``scripts/demo``, ``scripts/test``: they rebuild the venv and run the demo or this very suite,
minutes each; CI runs ``scripts/test`` itself), and a ``ros2 run`` block when ros2cli is not installed (it needs a full ROS 2
install, which the project does not depend on; with ``ros2`` on PATH the block runs, each line its
own process as in its own terminal).
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest
from conftest import stop_process_groups

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: commands that set everything up from scratch (see the module docstring)
FULL_SETUP = ("scripts/demo", "scripts/test")
#: a block for two hosts (the network mode of actuation_core.dds): run between two network namespaces by
#: tests/test_fcc_network.py, never here (its addresses are not this host's)
TWO_HOSTS = "ACTUATION_DDS_ADDRESS="
#: entries of the checkout not linked into the copy: what the commands write, and git's own
NOT_LINKED = {".git", "bags_out", "runs", "study_out"}


def sh_blocks(text: str) -> list[tuple[int, str]]:
    """``(line number, body)`` of every fenced code block whose info string is ``sh``/``bash``/``shell``."""
    blocks, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        m = re.match(r"^(\s*)(```+|~~~+)\s*(\w+)?\s*$", lines[i])
        if not m:
            i += 1
            continue
        fence, lang, start = m.group(2), (m.group(3) or "").lower(), i + 1
        i += 1
        body = []
        while i < len(lines) and not lines[i].strip().startswith(fence):
            body.append(lines[i])
            i += 1
        i += 1
        if lang in ("sh", "bash", "shell", "console"):
            blocks.append((start, "\n".join(body)))
    return blocks


def commands(body: str) -> list[str]:
    """The commands of a block: comments and blank lines dropped, continuation lines joined."""
    out, cur = [], ""
    for line in body.splitlines():
        s = line.strip()
        if not cur and (not s or s.startswith("#")):
            continue
        if s.endswith("\\"):
            cur += s[:-1] + " "
            continue
        out.append(cur + s)
        cur = ""
    if cur:
        out.append(cur)
    return out


def _params():
    out = []
    for line, body in sh_blocks(README.read_text()):
        cmds = commands(body)
        if not cmds:
            continue
        label = f"README-line-{line}"
        full = [c for c in cmds if any(c.split()[0].endswith(f) for f in FULL_SETUP)]
        marks = []
        if full:
            marks.append(pytest.mark.skip(
                reason=f"{', '.join(full)}: full set-up from scratch (rebuilds .venv, then runs the demo or this "
                       f"whole suite, minutes each); CI runs scripts/test itself"))
        if any(TWO_HOSTS in c for c in cmds):
            marks.append(pytest.mark.skip(
                reason=f"README line {line}: two hosts (network mode); tests/test_fcc_network.py runs this block "
                       f"between two network namespaces joined by a veth pair"))
        out.append(pytest.param(line, cmds, id=label, marks=marks))
    return out


def fresh_copy(tmp: Path) -> Path:
    """A copy of the checkout in which every top-level entry is a symbolic link to the real one."""
    copy = tmp / "checkout"
    copy.mkdir()
    for entry in ROOT.iterdir():
        if entry.name not in NOT_LINKED:
            (copy / entry.name).symlink_to(entry)
    return copy


def fresh_env(home: Path) -> dict[str, str]:
    return {"PATH": "/usr/local/bin:/usr/bin:/bin", "HOME": str(home), "LANG": "C.UTF-8"}


def test_readme_has_sh_blocks():
    """The parser finds the README's commands (a renamed fence would silently drop them all)."""
    cmds = [c for _, body in sh_blocks(README.read_text()) for c in commands(body)]
    assert any(c.startswith(".venv/lib/actuation_bringup/monolithic") for c in cmds), cmds
    assert any(c.startswith("scripts/demo") for c in cmds), cmds


def _run_ros2_block(cmds: list[str], cwd: Path, env: dict[str, str], tmp: Path) -> None:
    """Each ``ros2 run`` line its own process (its own terminal in the README); the run must finish."""
    procs = []
    try:
        for i, c in enumerate(cmds):
            log = open(tmp / f"cmd{i}.log", "wb")
            procs.append((subprocess.Popen(["bash", "-c", f"source scripts/env.sh && {c}"], cwd=cwd, env=env,
                                           stdout=log, stderr=subprocess.STDOUT, start_new_session=True), log))
        deadline = time.monotonic() + 300.0
        logs = [tmp / f"cmd{i}.log" for i in range(len(cmds))]
        while time.monotonic() < deadline:
            if any("finished 5 s" in p.read_text(errors="replace") for p in logs):
                break
            dead = [(c, p.returncode) for c, (p, _) in zip(cmds, procs) if p.poll() is not None]
            assert not dead, f"exited before the run finished: {dead}"
            time.sleep(0.5)
        else:
            pytest.fail("the ros2 run block did not finish 5 s of simulated time in 300 s:\n"
                        + "\n".join(p.read_text(errors="replace")[-2000:] for p in logs))
    finally:
        stop_process_groups(procs)


@pytest.mark.parametrize("line, cmds", _params())
def test_readme_block_runs(line, cmds, tmp_path):
    cwd = fresh_copy(tmp_path)
    env = fresh_env(tmp_path)
    if any(c.split()[0] == "ros2" or c.startswith("P=$(ros2") for c in cmds):
        probe = subprocess.run(["bash", "-c", "source scripts/env.sh && command -v ros2"], cwd=cwd, env=env,
                               capture_output=True, text=True)
        if probe.returncode != 0:
            pytest.skip(f"README line {line}: the ros2 block needs ros2cli (a full ROS 2 install; the project "
                        f"does not depend on it, and it is not on PATH here)")
        started = ("ros2 run", "ros2 launch")  # each its own terminal, until the run has finished
        setup = [c for c in cmds if not c.startswith(started)]
        runs = [" && ".join(setup + [c]) for c in cmds if c.startswith(started)]
        _run_ros2_block(runs, cwd, env, tmp_path)
        return
    # no `set -u`: users type these into interactive shells, and colcon's install/setup.bash reads unset variables
    script = "set -eo pipefail\nsource scripts/env.sh\n" + "\n".join(cmds) + "\n"
    res = subprocess.run(["bash", "-c", script], cwd=cwd, env=env, capture_output=True, text=True, timeout=900,
                         stdin=subprocess.DEVNULL)
    assert res.returncode == 0, (f"README block at line {line} failed (exit {res.returncode}):\n"
                                 + "\n".join(cmds) + f"\n--- stdout\n{res.stdout[-4000:]}\n--- stderr\n"
                                 + res.stderr[-6000:])
