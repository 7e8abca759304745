"""MCAP files in log-time order: the recorder's reorder window, checked with the mcap reader and `mcap doctor`.

Before the window, `mcap doctor --strict-message-order` found 9839 errors in a recorded run (messages
written up to 180 ms out of log-time order with ``time_base: sim``, 94 ms with ``receive``).
"""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from bags.bagio import BagWriter

ROOT = Path(__file__).resolve().parents[1]


def mcap_cli() -> str | None:
    """The `mcap` Go CLI when it is around (shared/tools beside the checkout, or on PATH); never a dependency."""
    for parent in ROOT.parents:
        cand = parent / "shared" / "tools" / "bin" / "mcap"
        if cand.is_file():
            return str(cand)
    return shutil.which("mcap")


def file_order_log_times(path: Path) -> list[int]:
    """Log times of every message in the order they stand in the file (chunk by chunk)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]


def out_of_order(times: list[int]) -> list[tuple[int, int, int]]:
    """(index, log time, latest before it) of every message older than one written before it."""
    bad, latest = [], -1
    for i, t in enumerate(times):
        if t < latest:
            bad.append((i, t, latest))
        latest = max(latest, t)
    return bad


def check_doctor(mcap_file: Path) -> None:
    cli = mcap_cli()
    if cli is None:
        return
    p = subprocess.run([cli, "doctor", "--strict-message-order", str(mcap_file)], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0 and "error" not in (p.stdout + p.stderr).lower(), p.stdout[-3000:] + p.stderr[-3000:]


def test_writer_puts_late_messages_in_order_and_counts_what_the_window_cannot(tmp_path):
    w = BagWriter(tmp_path / "b", reorder_window=100)
    cid = w.add_topic("/x", "std_msgs/msg/String", definition="string data", type_hash="RIHS01_" + "0" * 64)
    arrivals = [0, 50, 30, 120, 90, 200, 150, 300, 290, 500, 10]  # 10 comes 490 ns late: beyond the window
    for i, t in enumerate(arrivals):
        if t == 10:
            w.flush()  # what the recorder does every chunk_interval: writes out all older than the window
        w.write(cid, t, b"\x00\x01\x00\x00" + bytes([i]), t, i)
    assert w.max_lateness_ns == 490
    w.close()
    times = file_order_log_times(w.mcap_path)
    assert sorted(times) == sorted(arrivals), "every message written, none dropped"
    # the ones within the window in log-time order; 10 came when 0..300 were out already: written next
    assert times == [0, 30, 50, 90, 120, 150, 200, 290, 300, 10, 500]
    assert w.order_violations == 1 and out_of_order(times) == [(9, 10, 300)]


def test_writer_places_a_late_message_among_many_held_and_keeps_arrival_order_on_ties(tmp_path):
    """The held list is kept sorted on insertion, searched from its tail first (bagio._LATE_TAIL): a message
    later than the tail, one within it, and messages with equal log times all come out in (log time, arrival)
    order."""
    from mcap.reader import make_reader

    from bags import bagio

    w = BagWriter(tmp_path / "b", reorder_window=10**9)
    cid = w.add_topic("/x", "std_msgs/msg/String", definition="string data", type_hash="RIHS01_" + "0" * 64)
    n = 3 * bagio._LATE_TAIL
    arrivals = [10 * i for i in range(n)] + [5, 10 * (n - 3) + 1, 10 * (n - 1), 0]  # far, near, two ties
    for i, t in enumerate(arrivals):
        w.write(cid, t, b"\x00\x01\x00\x00" + i.to_bytes(2, "little"), t, i)
    w.close()
    with open(w.mcap_path, "rb") as f:
        got = [(m.log_time, int.from_bytes(m.data[4:6], "little"))
               for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert got == sorted((t, i) for i, t in enumerate(arrivals))
    assert w.order_violations == 0 and w.max_lateness_ns == 10 * (n - 1) - 0


def test_writer_without_window_writes_as_they_come(tmp_path):
    w = BagWriter(tmp_path / "b")
    cid = w.add_topic("/x", "std_msgs/msg/String", definition="string data", type_hash="RIHS01_" + "0" * 64)
    for t in (0, 20, 10):
        w.write(cid, t, b"\x00\x01\x00\x00", t)
    w.close()
    assert file_order_log_times(w.mcap_path) == [0, 20, 10] and w.order_violations == 1


def test_recorded_run_is_in_log_time_order(distributed):
    """The distributed square-load run recorded by the recorder (time_base sim): every chunk and the file in order."""
    bag = distributed("square")
    mcap_file = next(bag.glob("*.mcap"))
    times = file_order_log_times(mcap_file)
    assert len(times) > 10000
    bad = out_of_order(times)
    assert not bad, f"{len(bad)} messages out of log-time order, first {bad[:5]}"
    summary = yaml.safe_load((bag / "recording_summary.yaml").read_text())
    assert summary["order_violations"] == 0
    assert 0 <= summary["max_lateness_s"] < summary["reorder_window_s"]
    check_doctor(mcap_file)


@pytest.mark.parametrize("time_base", ["receive"])
def test_receive_time_base_is_in_order(tmp_path, time_base):
    """With time_base receive (as ros2 bag record) the synthetic publisher's traffic is in order too."""
    from test_bags import PY, new_domain, recorder_cmd, start, stop
    from actuation_core.ros import loopback_env
    from bags.readiness import wait_line

    bag = tmp_path / "r"
    dom = new_domain()
    rec = start(recorder_cmd(bag, f"time_base:={time_base}"), dom, tmp_path / "r.log")
    try:
        wait_line(rec, tmp_path / "r.log", "recorder: ready")
        pub = subprocess.run([PY, "-m", "bags.synth", "--rate", "1000", "--steps", "2000", "--wait-subscribers", "1",
                              "--wait-recorder"], env=loopback_env(dom), capture_output=True, text=True, timeout=120)
        assert pub.returncode == 0, pub.stderr
    finally:
        assert stop(rec) == 0, (tmp_path / "r.log").read_text()
    mcap_file = next(bag.glob("*.mcap"))
    bad = out_of_order(file_order_log_times(mcap_file))
    assert not bad, f"{len(bad)} messages out of order, first {bad[:5]}"
    check_doctor(mcap_file)
