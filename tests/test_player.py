"""The player as rosbag2's: its services driven by a test client, offsets, remap, QoS overrides, keyboard.

Every call goes through the documented interface: the services of node ``bag_player`` and the
topics it publishes, from a separate process.
"""
from __future__ import annotations

import os
import pty
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from actuation_core.ros import loopback_env, qos
from actuation_bringup.runner import free_domain_id

PY = sys.executable
NS = 1_000_000_000
CLOCK_STEP = 10_000_000   # a /clock and a /surface/state every 10 ms of bag time
DURATION = 3 * NS


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    from actuation_core.ros import to_stamp
    from actuation_core.topics import by_name
    from bags.bagio import BagWriter
    from bags.common import qos_to_dict, table_qos
    from bags.msgdefs import full_definition, type_hash
    from interfaces.msg import SurfaceState

    path = tmp_path_factory.mktemp("player") / "bag"
    w = BagWriter(path)
    ids = {t: w.add_topic(t, by_name(t).type, definition=full_definition(by_name(t).type),
                          type_hash=type_hash(by_name(t).type), qos=[qos_to_dict(table_qos(by_name(t)))])
           for t in ("/clock", "/surface/state")}
    for k in range(DURATION // CLOCK_STEP + 1):
        t = k * CLOCK_STEP
        w.write(ids["/clock"], t, serialize_message(Clock(clock=to_stamp(t))), t)
        st = SurfaceState(seq=k, position=k * 1e-5)
        st.header.stamp = to_stamp(t)
        w.write(ids["/surface/state"], t, serialize_message(st), t, k)
    w.close()
    return path


class Client:
    """A test node: subscribes to what the player publishes, calls its services."""

    def __init__(self, domain: int, state_topic: str = "/surface/state", state_qos=None):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock

        from interfaces.msg import SurfaceState

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain, args=[])
        self.node = Node("player_client", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.clock: list[int] = []
        self.states: list[int] = []
        self.node.create_subscription(Clock, "/clock", lambda m: self.clock.append(m.clock.sec * NS + m.clock.nanosec),
                                      qos("/clock"))
        self.node.create_subscription(SurfaceState, state_topic,
                                      lambda m: self.states.append(m.header.stamp.sec * NS + m.header.stamp.nanosec),
                                      state_qos or qos("/surface/state"))
        self._clients = {}

    def spin(self, seconds: float = 0.0, until=None) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.02)
            if until is not None and until():
                return True
        return until() if until is not None else True

    def call(self, name: str, request=None, timeout: float = 30.0):
        from interfaces.srv import Burst, PlayerState, Seek, SetRate
        from std_srvs.srv import Trigger

        srv = {"set_rate": SetRate, "seek": Seek, "burst": Burst, "get_state": PlayerState}.get(name, Trigger)
        cli = self._clients.get(name) or self._clients.setdefault(name, self.node.create_client(srv, f"/bag_player/{name}"))
        assert cli.wait_for_service(timeout_sec=timeout), f"/bag_player/{name} not available"
        fut = cli.call_async(request if request is not None else srv.Request())
        assert self.spin(timeout, fut.done), f"/bag_player/{name} did not answer"
        return fut.result()

    def close(self):
        import rclpy

        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def start_player(bag: Path, domain: int, *args: str, stdin=subprocess.DEVNULL, log: Path) -> subprocess.Popen:
    fh = open(log, "wb")  # noqa: SIM115
    p = subprocess.Popen([PY, "-m", "bags.play", str(bag), "--no-priority", *args], env=loopback_env(domain),
                         stdout=fh, stderr=subprocess.STDOUT, stdin=stdin, start_new_session=True)
    p._fh = fh  # type: ignore[attr-defined]
    return p


def finish(p: subprocess.Popen, timeout: float = 30.0) -> int:
    try:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
        return p.wait(timeout)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        p._fh.close()  # type: ignore[attr-defined]


def test_services_pause_next_burst_rate_seek_and_clock(bag, tmp_path):
    from builtin_interfaces.msg import Time
    from interfaces.srv import Burst, Seek, SetRate

    dom = free_domain_id()
    c = Client(dom)
    p = start_player(bag, dom, "--start-paused", log=tmp_path / "play.log")
    try:
        st = c.call("get_state")
        assert st.paused and st.rate == 1.0 and st.published == 0
        c.spin(0.5)
        assert c.states == [], "nothing is published while paused"
        assert c.call("play_next").success  # the first message: /clock at 0
        assert c.spin(10.0, lambda: bool(c.clock)) and set(c.clock) == {0} and c.states == []
        b = c.call("burst", Burst.Request(num_messages=5))  # state 0, clock 10 ms, state 10 ms, clock 20, state 20
        assert b.actually_burst == 5
        assert c.spin(10.0, lambda: len(c.states) == 3) and c.states == [0, CLOCK_STEP, 2 * CLOCK_STEP]
        assert c.call("get_state").published == 6
        # playing, at twice the speed
        assert c.call("set_rate", SetRate.Request(rate=2.0)).success
        assert not c.call("set_rate", SetRate.Request(rate=-1.0)).success
        assert c.call("resume").success
        assert c.spin(20.0, lambda: len(c.states) >= 20)
        assert c.call("get_state").rate == 2.0
        assert c.call("pause").success
        c.spin(0.3)
        n_states, t_clock = len(c.states), c.clock[-1]
        c.spin(1.0)
        assert len(c.states) == n_states, "no state while paused"
        repeated = c.clock[-5:]
        assert len(c.clock) > n_states and set(repeated) == {t_clock}, "/clock stays at the paused time"
        # seek while paused: /clock jumps, the player stays paused at the new position
        t_seek = 2 * NS + 5_000_000
        r = c.call("seek", Seek.Request(time=Time(sec=2, nanosec=5_000_000)))
        assert r.success, r.message
        assert c.spin(5.0, lambda: c.clock[-1] == 2 * NS), f"clock after seek {c.clock[-3:]}"
        st = c.call("get_state")
        assert st.paused and st.time.sec * NS + st.time.nanosec == t_seek
        assert not c.call("seek", Seek.Request(time=Time(sec=100))).success
        n = len(c.states)
        assert c.call("toggle_paused").message.startswith("playing")
        assert c.spin(20.0, lambda: len(c.states) >= n + 5)
        assert min(c.states[n:]) >= t_seek, "playback continued from the seek time"
        assert c.call("toggle_paused").message.startswith("paused")
        st = c.call("get_state")
        pos = st.time.sec * NS + st.time.nanosec  # the next message's bag time: a /clock and a state from there on
        left = 2 * ((DURATION - pos) // CLOCK_STEP + 1)
        assert left > 0 and c.call("burst", Burst.Request(num_messages=0)).actually_burst == left  # 0: all the rest
        assert c.call("get_state").published == st.published + left
        assert not c.call("play_next").success, "at the end of the bag"
    finally:
        rc = finish(p)
        c.close()
    assert rc in (0, 130), (tmp_path / "play.log").read_text()


def test_start_offset_duration_remap_and_qos_override(bag, tmp_path):
    dom = free_domain_id()
    from rclpy.qos import DurabilityPolicy, QoSProfile

    c = Client(dom, state_topic="/replayed/state", state_qos=QoSProfile(depth=1000))  # reliable, volatile
    over = tmp_path / "qos.yaml"
    over.write_text("/surface/state:\n  reliability: reliable\n  durability: volatile\n  depth: 50\n")
    p = start_player(bag, dom, "--start-offset", "1.0", "--playback-duration", "0.5", "--remap",
                     "/surface/state:=/replayed/state", "--qos-profile-overrides-path", str(over),
                     "--wait-subscribers", "1", "--rate", "2", log=tmp_path / "play.log")
    try:
        assert c.spin(60.0, lambda: p.poll() is not None or bool(c.node.get_publishers_info_by_topic("/replayed/state")))
        infos = c.node.get_publishers_info_by_topic("/replayed/state")
        assert infos[0].qos_profile.durability == DurabilityPolicy.VOLATILE  # the table says transient_local
        assert c.spin(60.0, lambda: p.poll() is not None)
        c.spin(0.5)
    finally:
        rc = finish(p)
        c.close()
    assert rc == 0, (tmp_path / "play.log").read_text()
    assert c.states, "the remapped topic got the states"
    assert min(c.states) >= 1 * NS and max(c.states) <= 1.5 * NS + 1
    assert len(c.states) == 51  # 1.00 .. 1.50 s every 10 ms


def test_keyboard_space_pauses_on_a_terminal(bag, tmp_path):
    dom = free_domain_id()
    c = Client(dom)
    master, slave = pty.openpty()
    p = start_player(bag, dom, "--rate", "0.5", stdin=slave, log=tmp_path / "play.log")
    os.close(slave)
    try:
        assert not c.call("get_state").paused
        deadline = time.monotonic() + 30
        while "keys:" not in (tmp_path / "play.log").read_text() and time.monotonic() < deadline:
            time.sleep(0.05)
        os.write(master, b" ")
        end = time.monotonic() + 10
        while not c.call("get_state").paused and time.monotonic() < end:
            c.spin(0.1)
        assert c.call("get_state").paused
        os.write(master, b"\x1b[A")  # up: rate +10 %
        c.spin(1.0)
        assert abs(c.call("get_state").rate - 0.55) < 1e-9
        n = c.call("get_state").published
        os.write(master, b"\x1b[C")  # right: next message
        c.spin(1.0)
        assert c.call("get_state").published == n + 1
    finally:
        rc = finish(p)
        os.close(master)
        c.close()
    assert rc in (0, 130), (tmp_path / "play.log").read_text()


@pytest.mark.parametrize("args, words", [
    (["--remap", "surface/state:=/x"], "expected /FROM:=/TO"),
    (["--remap", "/nope:=/x"], "/nope is not a played topic"),
    (["--playback-duration", "-1"], "--playback-duration -1 must be a finite number >= 0"),
    (["--start-offset", "inf"], "--start-offset inf must be a finite number >= 0"),  # before: an OverflowError
    (["--delay", "nan"], "--delay nan must be in [0, 3600] s"),  # before: accepted
    # before: waited forever (a deadline of nan is never passed)
    (["--wait-subscribers", "1", "--wait-timeout", "nan"], "--wait-timeout nan must be in (0, 100000] s"),
    (["--wait-timeout", "3"], "--wait-timeout 3: it bounds --wait-subscribers, which is not given"),  # ignored
])
def test_bad_player_options_are_one_line(bag, args, words):
    p = subprocess.run([PY, "-m", "bags.play", str(bag), *args], env=loopback_env(free_domain_id()),
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and words in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_bad_qos_override_file(bag, tmp_path):
    bad = tmp_path / "q.yaml"
    bad.write_text("/surface/state:\n  durability: sometimes\n")
    p = subprocess.run([PY, "-m", "bags.play", str(bag), "--qos-profile-overrides-path", str(bad)],
                       env=loopback_env(free_domain_id()), capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "durability 'sometimes'" in p.stderr, p.stderr
