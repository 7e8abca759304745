"""A burst of stop signals (SIGINT, SIGTERM, SIGHUP, close together: launch's SIGINT then SIGTERM, a double
Ctrl-C, a parent's death signal during a stop) ends a process as one signal does: exit 0, the bag finalised.

Before the stop flag was lock-free (actuation_core.stop.Flag), a second signal arriving while the handler held
``threading.Event``'s lock ran the handler again inside it, which waited forever for that lock: main's CI of
6023315 had a recorder and ha_plant deadlocked in ``_on_signal`` after the runner's SIGKILL.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from actuation_core.ros import loopback_env
from actuation_bringup.runner import free_domain_id, resolve_executable

#: signals sent as fast as a process can (alternating kinds, so that one is always pending anew)
BURST = 200_000
SENDER = """
import os, signal, sys
pid, n = int(sys.argv[1]), int(sys.argv[2])
kinds = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
try:
    for i in range(n):
        os.kill(pid, kinds[i % 3])
except ProcessLookupError:
    pass
"""


def burst(p: subprocess.Popen) -> None:
    subprocess.run([sys.executable, "-c", SENDER, str(p.pid), str(BURST)], timeout=120, check=True)


def wait_ready(p: subprocess.Popen, log, text: str, timeout: float = 120.0) -> None:
    end = time.monotonic() + timeout
    while text not in log.read_text(errors="replace"):
        assert p.poll() is None and time.monotonic() < end, log.read_text(errors="replace")[-2000:]
        time.sleep(0.05)


def stopped_by_a_burst(argv: list[str], log, ready: str, delay: float) -> tuple[int, str]:
    """Start ``argv``, wait for ``ready`` in its log, ``delay`` s more, then the burst: its exit code and log."""
    with open(log, "wb") as fh:
        p = subprocess.Popen(argv, env=loopback_env(free_domain_id()), stdout=fh, stderr=subprocess.STDOUT)
        try:
            wait_ready(p, log, ready)
            time.sleep(delay)
            burst(p)
            code = p.wait(timeout=30)
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
    return code, log.read_text(errors="replace")


@pytest.mark.parametrize("attempt", range(3))
def test_a_burst_of_signals_stops_the_recorder_cleanly_and_the_bag_is_finalised(tmp_path, attempt):
    bag = tmp_path / "bag"
    code, text = stopped_by_a_burst([str(resolve_executable("bags", "recorder")), "--ros-args", "-p",
                                     f"output:={bag}"], tmp_path / "recorder.log", "ready: recording", 0.2 * attempt)
    assert code == 0, (code, text[-3000:])
    assert (bag / "metadata.yaml").is_file(), text[-3000:]
    assert "_on_signal" not in text, text[-3000:]


@pytest.mark.parametrize("attempt", range(3))
def test_a_burst_of_signals_stops_a_node_cleanly(tmp_path, attempt):
    from actuation_core.params import default_params_file

    code, text = stopped_by_a_burst([str(resolve_executable("ha_plant", "ha_plant")), "--ros-args", "--params-file",
                                     str(default_params_file())], tmp_path / "ha_plant.log", "model ready",
                                    0.2 * attempt)
    assert code == 0, (code, text[-3000:])
    assert "still running" not in text and "_on_signal" not in text, text[-3000:]
