"""Bags: recorder (own process), bag format, play timing, recover after SIGKILL, analyze, bad inputs.

Every process started here gets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID of
its own test (never the one of the surrounding shell), so nothing leaves the machine and tests
do not hear each other.
"""
from __future__ import annotations

import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from actuation_core.ros import loopback_env as ros_env
from actuation_core.topics import RECORDED as TOPICS  # what the recorder records by default
from bags.readiness import wait_line

PY = sys.executable
SEQUENCED = [t.name for t in TOPICS if t.sequenced]
_rng = random.Random(os.getpid() ^ int(time.time()))
_used: set[int] = {int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)}


def new_domain() -> int:
    """A DDS domain no other process of this session uses."""
    while True:
        d = _rng.randint(101, 230)
        if d not in _used:
            _used.add(d)
            return d


def start(args: list[str], domain: int, log: Path) -> subprocess.Popen:
    f = open(log, "w")  # noqa: SIM115 - closed with the process
    p = subprocess.Popen(args, env=ros_env(domain), stdout=f, stderr=subprocess.STDOUT)
    p._log = f  # type: ignore[attr-defined]
    return p


def stop(p: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 60.0) -> int:
    if p.poll() is None:
        p.send_signal(sig)
    try:
        rc = p.wait(timeout)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        p._log.close()  # type: ignore[attr-defined]
    return rc


def recorder_cmd(bag: Path, *params: str) -> list[str]:
    cmd = [PY, "-m", "bags.recorder", "--ros-args", "-p", f"output:={bag}", "-p", "use_sim_time:=true"]
    for p in params:
        cmd += ["-p", p]
    return cmd


def tree_hash(path: Path) -> str:
    h = hashlib.sha256()
    files = sorted(path.rglob("*")) if path.is_dir() else [path]
    for f in files:
        if f.is_file():
            h.update(str(f.relative_to(path if path.is_dir() else path.parent)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def read_seqs(bag: Path) -> dict[str, list[int]]:
    """seq of every message per topic, in bag order (-1 for a type without seq)."""
    from rosbags.highlevel import AnyReader

    out: dict[str, list[int]] = {}
    with AnyReader([bag]) as r:
        for c, _, raw in r.messages():
            m = r.deserialize(raw, c.msgtype)
            out.setdefault(c.topic, []).append(int(m.seq) if hasattr(m, "seq") else -1)
    return out


# --------------------------------------------------------------------------------- recording
STEPS = 3000


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A bag of the synthetic publisher (all topics, 1 kHz steps, ~11 k msg/s), recorded by the recorder."""
    d = tmp_path_factory.mktemp("rec")
    bag = d / "synth_bag"
    dom = new_domain()
    rec = start(recorder_cmd(bag), dom, d / "recorder.log")
    try:
        wait_line(rec, d / "recorder.log", "recorder: ready")
        pub = subprocess.run([PY, "-m", "bags.synth", "--rate", "1000", "--steps", str(STEPS),
                              "--wait-subscribers", "1", "--wait-recorder"], env=ros_env(dom), capture_output=True,
                             text=True,
                             timeout=120)
        assert pub.returncode == 0, pub.stderr
        published = json.loads(pub.stdout.strip().splitlines()[-1])
    finally:
        rc = stop(rec)
    assert rc == 0, (d / "recorder.log").read_text()
    return bag, published, (d / "recorder.log").read_text()


def test_recorder_keeps_every_seq_of_every_topic(recorded):
    bag, published, log = recorded
    seqs = read_seqs(bag)
    for name, n in published["counts"].items():
        assert name in seqs, f"{name} missing from the bag"
        if name in SEQUENCED:
            assert seqs[name] == list(range(n)), f"{name}: seqs not 0..{n - 1} in order"
        else:
            assert len(seqs[name]) == n, name
    summary = yaml.safe_load((bag / "recording_summary.yaml").read_text())
    assert summary["messages_lost"] == 0 and summary["missed_at_start"] == 0
    assert summary["messages"] == published["messages"]
    assert "0 lost by seq gaps" in log  # the summary on stderr


def test_bag_layout_is_rosbag2_v9_mcap(recorded):
    bag, published, _ = recorded
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["relative_file_paths"] == [f"{bag.name}_0.mcap"]
    assert meta["message_count"] == published["messages"]
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert set(topics) == {t.name for t in TOPICS}
    for t in TOPICS:
        tm = topics[t.name]["topic_metadata"]
        assert tm["serialization_format"] == "cdr" and tm["type"] == t.type
        assert tm["type_description_hash"].startswith("RIHS01_")
        q = tm["offered_qos_profiles"][0]
        assert q["reliability"] == t.reliability and q["durability"] == t.durability
    assert meta["starting_time"]["nanoseconds_since_epoch"] == 0  # sim time base: bag time = sim time
    assert meta["duration"]["nanoseconds"] == (STEPS - 1) * 1_000_000

    from mcap.reader import make_reader

    with open(bag / f"{bag.name}_0.mcap", "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        assert summary.statistics.message_count == published["messages"]
        assert summary.chunk_indexes and all(ci.message_index_offsets for ci in summary.chunk_indexes)
        assert [m.name for m in summary.metadata_indexes] == ["rosbag2"]
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            qos = yaml.safe_load(ch.metadata["offered_qos_profiles"])
            assert isinstance(qos, list) and qos[0]["reliability"] in ("reliable", "best_effort")
            assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
        for s in summary.schemas.values():
            assert s.encoding == "ros2msg"
            text = s.data.decode()
            assert "MSG: builtin_interfaces/Time" in text
            if s.name != "rosgraph_msgs/msg/Clock":
                assert "MSG: std_msgs/Header" in text
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    with open(bag / f"{bag.name}_0.mcap", "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks and all(c.uncompressed_crc != 0 for c in chunks)  # chunks carry CRCs


CHECK_WITHOUT_PROJECT = textwrap.dedent("""
    import importlib.abc, json, sys
    from pathlib import Path

    class Block(importlib.abc.MetaPathFinder):
        # prove the bag is self-describing: the project's packages and rclpy may not be imported
        def find_spec(self, name, path=None, target=None):
            if name.split('.')[0] in ('interfaces', 'rclpy', 'actuation_core', 'bags', 'rosgraph_msgs',
                                      'std_msgs', 'builtin_interfaces'):
                raise ImportError('blocked: ' + name)
            return None

    sys.meta_path.insert(0, Block())
    from rosbags.highlevel import AnyReader
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag = Path(sys.argv[1])
    counts, seqs = {}, {}
    with AnyReader([bag]) as r:          # no default typestore: only the embedded definitions
        for c, t, raw in r.messages():
            m = r.deserialize(raw, c.msgtype)
            counts[c.topic] = counts.get(c.topic, 0) + 1
            if hasattr(m, 'seq'):
                seqs.setdefault(c.topic, []).append(m.seq)
    mc = {}
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        for schema, channel, message, decoded in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            mc[channel.topic] = mc.get(channel.topic, 0) + 1
            assert decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec == message.log_time \\
                if hasattr(decoded, 'header') else decoded.clock.sec * 10**9 + decoded.clock.nanosec == message.log_time
    print(json.dumps({'rosbags': counts, 'mcap': mc, 'monotonic': all(s == sorted(s) for s in seqs.values())}))
""")


def test_bag_decodes_with_only_its_embedded_definitions(recorded, tmp_path):
    bag, published, _ = recorded
    script = tmp_path / "check.py"
    script.write_text(CHECK_WITHOUT_PROJECT)
    env = {k: v for k, v in ros_env(new_domain()).items() if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH")}
    res = subprocess.run([PY, "-I", str(script), str(bag)], capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["rosbags"] == published["counts"]
    assert out["mcap"] == published["counts"]
    assert out["monotonic"]


def test_recorder_zstd_and_receive_time_base(tmp_path):
    bag = tmp_path / "z"
    dom = new_domain()
    rec = start(recorder_cmd(bag, "compression:=zstd", "time_base:=receive",
                             "topics:=[/clock,/surface/state,/ha/state]"), dom, tmp_path / "r.log")
    try:
        wait_line(rec, tmp_path / "r.log", "recorder: ready")
        t0 = time.time_ns()
        pub = subprocess.run([PY, "-m", "bags.synth", "--rate", "500", "--steps", "500", "--topics",
                              "/clock,/surface/state,/ha/state", "--wait-subscribers", "1", "--wait-recorder"],
                             env=ros_env(dom), capture_output=True, text=True, timeout=60)
        assert pub.returncode == 0, pub.stderr
    finally:
        assert stop(rec) == 0, (tmp_path / "r.log").read_text()
    seqs = read_seqs(bag)
    assert set(seqs) == {"/clock", "/surface/state", "/ha/state"}
    assert seqs["/surface/state"] == list(range(500))
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["starting_time"]["nanoseconds_since_epoch"] >= t0  # wall-clock receive times
    from mcap.reader import make_reader

    with open(bag / "z_0.mcap", "rb") as f:
        assert {ci.compression for ci in make_reader(f).get_summary().chunk_indexes} == {"zstd"}


# ------------------------------------------------------------------------------------ replay
@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_play_reproduces_order_and_timing(tmp_path, rate):
    """Order exactly; timing: the bag's pace (at ``rate``) within 0.5 %, and half of the messages within
    1 ms of their place. A player that ignores the rate, runs as fast as it can or drifts fails this.

    The tail of the timing is the machine's, so it is printed here and measured by bench/bench_bags.py:
    on an idle machine every message came within 0.6-2.4 ms; on a fresh 2-core CI VM the 90th percentile
    was 3.5-5 ms and the player's own sends were up to 16 ms late although it runs SCHED_FIFO.
    """
    from bags.replay_timing import measure, timing_bag

    bag = tmp_path / "timing_bag"
    expected = timing_bag(bag)
    passes = []
    for attempt in range(3):  # a loaded machine may stall one pass
        r = measure(bag, expected, rate, tmp_path, new_domain(), tag=f"_{rate}_{attempt}")
        print(r.line())
        assert r.in_order, "replay changed the message order"
        passes.append((round(r.median_ms, 3), round(r.pace, 5)))
        if r.median_ms < 1.0 and abs(r.pace - 1.0) < 0.005:
            break
    assert any(m < 1.0 and abs(p - 1.0) < 0.005 for m, p in passes), \
        f"replay timing per pass (median deviation [ms], pace) {passes}; limits 1 ms and 1 +- 0.005"


# ----------------------------------------------------------------------------------- recover
def test_recover_after_sigkill(tmp_path):
    bag = tmp_path / "killed"
    dom = new_domain()
    rec = start(recorder_cmd(bag, "chunk_interval:=0.2"), dom, tmp_path / "rec.log")
    pub = None
    try:
        wait_line(rec, tmp_path / "rec.log", "recorder: ready")
        pub = start([PY, "-m", "bags.synth", "--rate", "1000", "--steps", "60000", "--wait-subscribers", "1"],
                    dom, tmp_path / "pub.log")
        mcap = bag / "killed_0.mcap"
        end = time.monotonic() + 60
        while (not mcap.exists() or mcap.stat().st_size < 3_000_000) and time.monotonic() < end:
            time.sleep(0.05)
        assert mcap.stat().st_size >= 3_000_000, "recorder wrote too little"
        rec.send_signal(signal.SIGKILL)  # mid-run, mid-chunk
        rec.wait(10)
    finally:
        stop(rec, signal.SIGKILL)
        if pub is not None:
            stop(pub, signal.SIGKILL)
    assert not (bag / "metadata.yaml").exists()
    before = tree_hash(bag)
    # the unfinished bag is refused by the readers with a hint
    res = subprocess.run([PY, "-m", "bags.analyze", str(bag)], capture_output=True, text=True, env=ros_env(new_domain()))
    assert res.returncode == 2 and "recover" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    out = tmp_path / "killed.recovered"
    res = subprocess.run([PY, "-m", "bags.recover", str(bag), "--json"], capture_output=True, text=True, timeout=120, env=ros_env(new_domain()))
    assert res.returncode == 0, res.stderr
    assert tree_hash(bag) == before, "recover changed its input"
    report = json.loads(res.stdout)
    assert report["output"] == str(out) and (out / "metadata.yaml").is_file()
    assert "messages" in res.stderr and "/surface/state" in res.stderr  # what it recovered, per topic
    seqs = read_seqs(out)
    assert sum(map(len, seqs.values())) == report["messages"] > 10_000
    for name in SEQUENCED:
        s = seqs[name]
        assert s == list(range(len(s))), f"{name}: recovered seqs are not 0..n-1"
    # a second run refuses to overwrite
    res = subprocess.run([PY, "-m", "bags.recover", str(bag)], capture_output=True, text=True, env=ros_env(new_domain()))
    assert res.returncode == 2 and "already exists" in res.stderr


# ----------------------------------------------------------------------------------- analyze
def _run_arrays(kind: str):
    dt = 1e-3
    t = np.round(np.arange(0, 3 + dt / 2, dt), 9)
    load = np.where(t >= 1.0, 15e3 * np.sin(np.pi * (t - 1.0)), 0.0)
    amp0, amp1 = (8350.0, -6800.0) if kind == "pid" else (0.0, -1400.0)
    ef = np.where(t < 1.0, amp0 * np.exp(-t / 0.05), amp1 * np.exp(-(t - 1.0) / 0.05) + 20 * np.sin(30 * t))
    xd = 0.03 * (1 - np.exp(-t / (0.1 if kind == "pid" else 0.07)))
    xh, xe = xd + ef / 2 / 1e8, xd - ef / 2 / 1e8
    ph = 1e6 * np.sin(3 * t) + (0.4e6 if kind == "pid" else 0.1e6)
    pe = 1e6 * np.sin(3 * t)
    ref = 0.03 * (1 - np.exp(-t / 0.08))
    return dict(t=t, load=load, ef=ef, xd=xd, xh=xh, xe=xe, ph=ph, pe=pe, ref=ref, demand=np.full_like(t, 0.03))


def _write_run_bag(path: Path, kind: str, nan_from: float | None = None, ends: dict[str, int] | None = None,
                   load_factor: float = 1.0) -> dict:
    """A bag of a synthetic run (``_run_arrays``); ``nan_from``: every state NaN from that time on [s] (what
    ha.transmission_stiffness 1e300 did before the node refused it); ``ends``: topic -> the last seq recorded;
    ``load_factor``: the load scaled (another task)."""
    from rclpy.serialization import serialize_message

    from bags.bagio import BagWriter
    from bags.common import qos_to_dict, table_qos
    from bags.msgdefs import full_definition, type_hash
    from actuation_core.topics import by_name
    from interfaces.msg import ActuatorState, ControllerState, SurfaceState

    a = _run_arrays(kind)
    a["load"] = a["load"] * load_factor
    if nan_from is not None:
        for key in ("ef", "xd", "xh", "xe", "ph", "pe"):
            a[key] = np.where(a["t"] >= nan_from, np.nan, a[key])
    w = BagWriter(path, compression="lz4", chunk_size=64 * 1024)
    ch = {}
    for name in ("/surface/state", "/ha/state", "/eha/state", "/controller/state"):
        tp = by_name(name)
        ch[name] = w.add_topic(name, tp.type, definition=full_definition(tp.type), type_hash=type_hash(tp.type),
                               qos=[qos_to_dict(table_qos(tp))])
    for k, tk in enumerate(a["t"]):
        ns = int(round(tk * 1e9))
        sec, nsec = divmod(ns, 10**9)
        s = SurfaceState(seq=k, position=a["xd"][k], load=a["load"][k], force_fighting=a["ef"][k],
                         ha_force=a["ef"][k] / 2, eha_force=-a["ef"][k] / 2)
        h = ActuatorState(seq=k, position=a["xh"][k], load_pressure=a["ph"][k])
        e = ActuatorState(seq=k, position=a["xe"][k], load_pressure=a["pe"][k])
        c = ControllerState(seq=k, controller="pid" if kind == "pid" else "integrated_fuzzy", demand=a["demand"][k],
                            reference_position=a["ref"][k])
        for name, m in (("/controller/state", c), ("/surface/state", s), ("/ha/state", h), ("/eha/state", e)):
            if ends and k > ends.get(name, k):
                continue
            m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
            w.write(ch[name], ns, serialize_message(m), ns, k)
    w.close()
    return a


def test_analyze_gives_the_metrics_of_metrics_py(tmp_path):
    from actuation_core.metrics import METRIC_KEYS, reductions, run_metrics

    bags, expected = [], []
    for kind in ("pid", "fuzzy"):
        a = _write_run_bag(tmp_path / f"run_{kind}", kind)
        bags.append(tmp_path / f"run_{kind}")
        expected.append(run_metrics(t=a["t"], force_fighting=a["ef"], load=a["load"], position=a["xd"],
                                    t_controller=a["t"], demand=a["demand"], reference_position=a["ref"],
                                    t_ha=a["t"], ha_load_pressure=a["ph"], t_eha=a["t"], eha_load_pressure=a["pe"]))
    out = tmp_path / "report"
    res = subprocess.run([PY, "-m", "bags.analyze", *map(str, bags), "--output-dir", str(out), "--progress"],
                         capture_output=True, text=True, timeout=180, env=ros_env(new_domain()))
    assert res.returncode == 0, res.stderr
    doc = json.loads((out / "comparison.json").read_text())
    assert [b["label"] for b in doc["bags"]] == ["pid", "integrated_fuzzy"]
    for b, exp in zip(doc["bags"], expected):
        for k in METRIC_KEYS:
            assert b["metrics"][k] == pytest.approx(exp[k], rel=1e-9, abs=1e-12), k
    assert doc["bags"][0]["metrics"]["ef_peak_before_load"] == pytest.approx(8350.0)
    red = reductions(expected[0], expected[1])
    for k in METRIC_KEYS:
        assert doc["reductions_percent"]["integrated_fuzzy"][k] == pytest.approx(red[k], rel=1e-9, abs=1e-9), k
    md = (out / "comparison.md").read_text()
    assert "| pid | nominal | 8350 |" in md and "integrated_fuzzy" in md and "Reduction against `pid`" in md
    # synthetic bags without /run/verdict: judged by their checks alone, and they pass them
    assert doc["verdict"] == "nominal" and md.startswith("# Force fighting comparison\n\n**Verdict: nominal**")
    assert {r["kind"] for r in doc["bags"][0]["verdict"]["reasons"]} == {"no_run_verdict", "no_duration"}
    for png in ("pid.png", "integrated_fuzzy.png", "overlay.png"):
        assert (out / png).stat().st_size > 10_000
    assert "| pid |" in res.stdout  # the table is also printed


# ------------------------------------------------------------------------------- bad inputs
@pytest.mark.parametrize("change, words", [
    ({"load_factor": 0.5}, "its load F_L differs from the baseline's by"),
    ({"ends": {t: 2000 for t in ("/surface/state", "/ha/state", "/eha/state", "/controller/state")}},
     "it lasts 2.000 s of simulated time, the baseline 3.000 s"),
])
def test_analyze_gives_no_reductions_between_two_tasks(tmp_path, change, words):
    """Bags of two tasks (another load, another duration): before, the reductions were printed as if the runs
    compared two controllers on one task. Now the report and stderr say the bag is not comparable and why, and give
    no reductions; the metrics of each bag are still there."""
    _write_run_bag(tmp_path / "pid", "pid")
    _write_run_bag(tmp_path / "fuzzy", "fuzzy", **change)
    out = tmp_path / "report"
    res = subprocess.run([PY, "-m", "bags.analyze", str(tmp_path / "pid"), str(tmp_path / "fuzzy"), "--output-dir",
                          str(out), "--no-plots"], capture_output=True, text=True, timeout=180,
                         env=ros_env(new_domain()))
    doc = json.loads((out / "comparison.json").read_text())
    assert words in doc["not_comparable"]["integrated_fuzzy"], doc["not_comparable"]
    assert set(doc["reductions_percent"]["integrated_fuzzy"].values()) == {None}
    assert doc["bags"][1]["metrics"]["ef_peak_before_load"] is not None
    md = (out / "comparison.md").read_text()
    assert "**`integrated_fuzzy` is not comparable with `pid`**" in md and words in md
    assert "integrated_fuzzy: not comparable with pid" in res.stderr and words in res.stderr, res.stderr


def _one_line_error(res: subprocess.CompletedProcess, *words: str) -> None:
    assert res.returncode != 0, res
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert "Traceback" not in res.stderr
    for w in words:
        assert w in lines[0], lines[0]


@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    (d / "notabag.txt").write_text("hello\n")
    (d / "emptydir").mkdir()
    good = d / "good"
    _write_run_bag(good, "pid")
    trunc = d / "truncated"
    trunc.mkdir()
    (trunc / "metadata.yaml").write_text((good / "metadata.yaml").read_text().replace("good_0.mcap", "truncated_0.mcap"))
    data = (good / "good_0.mcap").read_bytes()
    (trunc / "truncated_0.mcap").write_bytes(data[: len(data) // 2])
    fake = d / "fake.mcap"
    fake.write_bytes(b"not an mcap file at all")
    # a bag without /controller/state
    from bags.bagio import BagWriter
    from bags.msgdefs import full_definition, type_hash

    partial = d / "partial"
    w = BagWriter(partial)
    w.add_topic("/surface/state", "interfaces/msg/SurfaceState",
                definition=full_definition("interfaces/msg/SurfaceState"),
                type_hash=type_hash("interfaces/msg/SurfaceState"))
    w.close()
    return d


@pytest.mark.parametrize("cmd, words", [
    (["analyze", "{d}/notabag.txt"], ["not a bag"]),
    (["analyze", "{d}/emptydir"], ["not a bag"]),
    (["analyze", "{d}/missing_dir"], ["does not exist"]),
    (["analyze", "{d}/truncated"], ["cannot be read"]),
    (["analyze", "{d}/partial"], ["lacks", "/controller/state"]),
    (["analyze", "{d}/good", "--output-dir", "{d}/emptydir"], ["already exists"]),
    (["play", "{d}/good", "--topics", "/no/such/topic"], ["/no/such/topic", "not in bag"]),
    (["play", "{d}/truncated"], ["cannot be read"]),
    (["play", "{d}/good", "--rate", "0"], ["--rate"]),
    (["recover", "{d}/notabag.txt"], ["not an MCAP file"]),
    (["recover", "{d}/fake.mcap"], ["not an MCAP file"]),
    (["recover", "{d}/emptydir"], ["no .mcap file"]),
    (["recover", "{d}/good", "--output", "{d}/emptydir"], ["already exists"]),
])
def test_bad_input_gives_one_clear_line(bad_inputs, cmd, words):
    d = bad_inputs
    before = tree_hash(d)
    args = [a.format(d=d) for a in cmd]
    res = subprocess.run([PY, "-m", f"bags.{args[0]}", *args[1:]], capture_output=True, text=True, timeout=60,
                         env=ros_env(new_domain()))
    _one_line_error(res, *words)
    assert tree_hash(d) == before, "a failing command changed its input"


def test_recover_truncated_bag_keeps_complete_chunks(bad_inputs, tmp_path):
    res = subprocess.run([PY, "-m", "bags.recover", str(bad_inputs / "truncated"), "--output", str(tmp_path / "r")],
                         capture_output=True, text=True, timeout=60, env=ros_env(new_domain()))
    assert res.returncode == 0, res.stderr
    seqs = read_seqs(tmp_path / "r")
    assert seqs["/surface/state"] == list(range(len(seqs["/surface/state"]))) and len(seqs["/surface/state"]) > 100


def test_recover_stops_at_a_damaged_chunk_and_keeps_the_ones_before(bad_inputs, tmp_path):
    """A flipped byte inside a chunk (lz4: its decompression or its CRC fails): the chunks before it are
    kept, nothing after it."""
    from mcap.reader import make_reader

    from bags.recover import recover, scan

    good = bad_inputs / "good" / "good_0.mcap"
    with open(good, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 3
    victim = chunks[len(chunks) // 2]
    data = bytearray(good.read_bytes())
    data[victim.chunk_start_offset + victim.chunk_length - 10] ^= 0xFF  # inside the chunk's records
    (tmp_path / "in").mkdir()
    damaged = tmp_path / "in" / "damaged_0.mcap"
    damaged.write_bytes(bytes(data))
    sc, msgs = scan(damaged)
    assert not sc.complete and sc.chunks == chunks.index(victim)
    assert sc.stopped_at == victim.chunk_start_offset
    assert f"damaged record at byte {victim.chunk_start_offset}" in sc.problem, sc.problem
    rep = recover(tmp_path / "in", tmp_path / "out", quiet=True)
    assert rep["messages"] == len(msgs) > 0
    assert rep["files"][0]["lost_bytes"] == len(data) - victim.chunk_start_offset
    seqs = read_seqs(tmp_path / "out")
    assert seqs["/surface/state"] == list(range(len(seqs["/surface/state"])))


def test_recorder_refuses_existing_output_and_bad_parameters(tmp_path):
    (tmp_path / "exists").mkdir()
    for params, words in ((["output:=" + str(tmp_path / "exists")], ["already exists", str(tmp_path / "exists")]),
                          (["output:=" + str(tmp_path / "n1"), "topics:=[/nope]"], ["/nope"]),
                          (["output:=" + str(tmp_path / "n2"), "compression:=bzip"], ["compression"]),
                          # before: a TypeError / ValueError traceback, 'maybe' taken as true, 1.5 as 1
                          (["output:=" + str(tmp_path / "n3"), "topics:=5"], ["'topics' = 5", "list of topic names"]),
                          (["output:=" + str(tmp_path / "n4"), "chunk_interval:=abc"], ["'chunk_interval'", "number"]),
                          (["output:=" + str(tmp_path / "n5"), "summary:=maybe"], ["'summary'", "true or false"]),
                          (["output:=" + str(tmp_path / "n6"), "chunk_size:=1.5"], ["'chunk_size' = 1.5", "whole"]),
                          ([], ["output"])):
        cmd = [PY, "-m", "bags.recorder", "--ros-args"] + [x for p in params for x in ("-p", p)]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=ros_env(new_domain()))
        _one_line_error(res, *words)
    assert not any((tmp_path / f"n{i}").exists() for i in range(1, 7))
    assert list((tmp_path / "exists").iterdir()) == []


@pytest.mark.parametrize("prog", ["analyze", "play", "recover", "recorder"])
def test_help(prog):
    res = subprocess.run([PY, "-m", f"bags.{prog}", "--help"], capture_output=True, text=True, timeout=60, env=ros_env(new_domain()))
    assert res.returncode == 0, res.stderr
    assert prog in res.stdout and ("usage" in res.stdout or "Parameters" in res.stdout)


def test_columns_fast_path_equals_deserialising(tmp_path):
    """Fields read straight from CDR bytes (grouped by length, mixed layouts, big endian) = rosbags."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from bags.columns import Columns
    from bags.msgdefs import full_definition

    store = get_typestore(Stores.EMPTY)
    for t in ("interfaces/msg/ControllerState", "interfaces/msg/InterfaceMap"):
        store.register(get_types_from_msg(full_definition(t), t))
    CS = store.types["interfaces/msg/ControllerState"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    rng = np.random.default_rng(3)
    fields = ["header.stamp.sec", "header.stamp.nanosec", "seq", "demand", "reference_position", "eha_saturated"]
    col = Columns(store, "interfaces/msg/ControllerState", fields + ["run_id"])
    assert col.eligible
    want, ids = [], []
    RUN_ID = 0xFEDC_BA98_7654_3210
    for k in range(300):
        # same total length, different split between the strings: the group check must notice
        ctrl, mode = [("pid", "active_active"), ("pidx", "active_activ"), ("integrated_fuzzy", "ha_active"),
                      ("", "")][k % 4]
        m = CS(header=Header(stamp=Time(sec=k // 10, nanosec=(k % 10) * 100_000_000), frame_id="x" * (k % 3)),
               seq=k, controller=ctrl, mode=mode, demand=float(rng.normal()), reference_position=float(rng.normal()),
               reference_velocity=0.0, reference_acceleration=0.0, ha_feedforward=0.0, ha_feedback=0.0,
               ha_force_fighting=0.0, eha_feedforward=0.0, eha_feedback=0.0, eha_force_fighting=0.0,
               ha_saturated=False, eha_saturated=bool(k % 2), run_id=RUN_ID + k % 3)
        col.add(bytes(store.serialize_cdr(m, "interfaces/msg/ControllerState", little_endian=k % 7 != 0)))
        want.append([k // 10, (k % 10) * 100_000_000, k, m.demand, m.reference_position, float(k % 2)])
        ids.append(RUN_ID + k % 3)
    got = col.arrays()
    np.testing.assert_array_equal(np.column_stack([got[f] for f in fields]), np.array(want, dtype=float))
    # integers exactly, also the 64-bit run ids that float64 would round (fast and walked messages alike)
    assert got["seq"].dtype == np.uint64 and got["header.stamp.sec"].dtype == np.int64
    assert [int(x) for x in got["run_id"]] == ids
    # a field after a sequence is not read from the bytes
    assert not Columns(store, "interfaces/msg/InterfaceMap", ["command_gain"]).eligible
    assert Columns(store, "interfaces/msg/InterfaceMap", ["force_start"]).eligible


def test_analyze_fast_and_deserialising_paths_agree(recorded, bad_inputs):
    from bags.analyze import load_series

    for bag in (bad_inputs / "good", recorded[0]):
        a, b = load_series(bag, fast=True), load_series(bag, fast=False)
        for k in ("surface", "ha", "eha", "controller"):
            for f, v in a[k].items():
                if f == "name":
                    assert v == b[k][f]
                else:
                    np.testing.assert_array_equal(v, b[k][f], err_msg=f"{k}.{f}")


def test_recorder_status_tells_when_every_publisher_is_matched(tmp_path):
    """/recorder/status lets a runner wait for the DDS match, not only for the graph entry."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from bags.readiness import RecorderWatcher

    dom = new_domain()
    rec = start(recorder_cmd(tmp_path / "b"), dom, tmp_path / "rec.log")
    pub = None
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=dom)
    try:
        wait_line(rec, tmp_path / "rec.log", "recorder: ready")
        node = rclpy.create_node("watch", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        watcher = RecorderWatcher(node)
        names = [t.name for t in TOPICS]
        end = time.monotonic() + 20
        while time.monotonic() < end and watcher.status is None:
            ex.spin_once(timeout_sec=0.1)
        assert watcher.status is not None and watcher.status["matched_publishers"]["/ha/state"] == 0
        pub = start([PY, "-m", "bags.synth", "--steps", "0", "--linger", "30"], dom, tmp_path / "pub.log")
        ok, why = False, ""
        while time.monotonic() < end + 20:
            ex.spin_once(timeout_sec=0.1)
            if node.count_publishers("/ha/state") >= 1:
                ok, why = watcher.matched(node, names)
                if ok:
                    break
        assert ok, why
        assert all(watcher.status["matched_publishers"][t] == 1 for t in names)
    finally:
        if pub is not None:
            stop(pub, signal.SIGKILL)
        stop(rec)
        rclpy.try_shutdown(context=ctx)


def test_analyze_reads_a_bag_of_another_writer(tmp_path):
    """A bag written by rosbags' own writer (like `ros2 bag record`: receive-time log times, definitions
    generated without comments, schemas inside the chunks, no CRCs) gives the same metrics."""
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from bags.analyze import analyze_bag
    from bags.msgdefs import full_definition
    from interfaces.msg import ActuatorState, ControllerState, SurfaceState

    a = _run_arrays("pid")
    ours = tmp_path / "ours"
    _write_run_bag(ours, "pid")
    store = get_typestore(Stores.EMPTY)
    types = {"/surface/state": "interfaces/msg/SurfaceState", "/ha/state": "interfaces/msg/ActuatorState",
             "/eha/state": "interfaces/msg/ActuatorState", "/controller/state": "interfaces/msg/ControllerState"}
    for t in set(types.values()):
        store.register(get_types_from_msg(full_definition(t), t))
    other = tmp_path / "other"
    wall0 = 1_765_000_000 * 10**9
    with Writer(other, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {name: w.add_connection(name, t, typestore=store) for name, t in types.items()}
        for k, tk in enumerate(a["t"]):
            ns = int(round(tk * 1e9))
            sec, nsec = divmod(ns, 10**9)
            msgs = {"/surface/state": SurfaceState(seq=k, position=a["xd"][k], load=a["load"][k],
                                                   force_fighting=a["ef"][k]),
                    "/ha/state": ActuatorState(seq=k, position=a["xh"][k], load_pressure=a["ph"][k]),
                    "/eha/state": ActuatorState(seq=k, position=a["xe"][k], load_pressure=a["pe"][k]),
                    "/controller/state": ControllerState(seq=k, controller="pid", demand=a["demand"][k],
                                                         reference_position=a["ref"][k])}
            for name, m in msgs.items():
                m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
                w.write(conns[name], wall0 + ns + 37_000 * (k % 5), serialize_message(m))
    (_, m_ours), (_, m_other) = analyze_bag(ours), analyze_bag(other)
    from actuation_core.metrics import METRIC_KEYS

    for k in METRIC_KEYS:
        assert m_other[k] == pytest.approx(m_ours[k], rel=1e-12, abs=1e-12), k


# ------------------------------------------------------------------------------ load_trace gaps
def _write_trace_bag(path: Path, n: int = 200, drop: dict | None = None, extra: dict | None = None,
                     run_id: int = 0xABCD_0000_0001) -> None:
    """A bag of every trace topic, steps 0..n-1 at 1 ms, value = step index; ``drop``: {topic: steps left out},
    ``extra``: {topic: [(step, value[, seq[, run id]])]} further messages (a second publisher's, or a stand-in's repeat)."""
    from rclpy.serialization import serialize_message

    from bags.bagio import BagWriter
    from bags.msgdefs import full_definition, type_hash
    from actuation_core.topics import by_name
    from bags.traces import TRACE_TOPICS
    from interfaces.msg import ActuatorCommand, ActuatorState, ControllerState, SurfaceState

    make = {"/surface/state": lambda k, v: SurfaceState(seq=k, position=v, velocity=v, load=v, ha_force=v,
                                                        eha_force=-v),
            "/ha/state": lambda k, v: ActuatorState(seq=k, position=v, velocity=v, load_pressure=v),
            "/eha/state": lambda k, v: ActuatorState(seq=k, position=v, velocity=v, load_pressure=v),
            "/controller/state": lambda k, v: ControllerState(seq=k, demand=v, reference_position=v),
            "/actuators/command": lambda k, v: ActuatorCommand(seq=k, ha_current=v, eha_voltage=v)}
    w = BagWriter(path)
    ch = {t: w.add_topic(t, by_name(t).type, definition=full_definition(by_name(t).type),
                         type_hash=type_hash(by_name(t).type)) for t in TRACE_TOPICS}
    msgs = [(k, t, float(k), k, run_id) for k in range(n) for t in TRACE_TOPICS if k not in (drop or {}).get(t, ())]
    msgs += [(e[0], t, float(e[1]), e[2] if len(e) > 2 else e[0], e[3] if len(e) > 3 else run_id)
             for t, kv in (extra or {}).items() for e in kv]
    for i, (k, t, v, seq, rid) in enumerate(sorted(msgs, key=lambda m: m[0])):
        m = make[t](seq, v)
        m.run_id = rid
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * 1_000_000, 10**9)
        w.write(ch[t], k * 1_000_000, serialize_message(m), k * 1_000_000, i)
    w.close()


def test_load_trace_refuses_lost_samples_and_never_shifts_the_rest(tmp_path):
    """A bag that lost samples (seq gaps) is refused by default with one line naming the topic and the steps;
    with gaps='nan' the trace keeps one sample per step, NaN where the bag has none, so it stays aligned with
    the reference (before: /surface/state's samples were read as they came, a lost one shifted every later
    value by a step, and a lost actuator state gave no sign at all)."""
    import warnings

    from bags.traces import TraceGapError, TraceGapWarning, load_trace

    whole = tmp_path / "whole"
    _write_trace_bag(whole)
    tr = load_trace(whole)
    assert tr["t"].size == 200 and np.array_equal(tr["surface_position"], np.arange(200.0))
    assert np.allclose(tr["t"], np.arange(200) * 1e-3, rtol=0, atol=1e-12)

    lost = tmp_path / "lost"
    _write_trace_bag(lost, drop={"/surface/state": [0, 1, 50, 51, 52], "/eha/state": [120]})
    with pytest.raises(TraceGapError) as e:
        load_trace(lost)
    msg = str(e.value)
    assert "\n" not in msg and "/surface/state misses 5 of 200 samples" in msg and "step 50..52" in msg
    assert "step 0..1" in msg and "/eha/state" in msg
    assert len(e.value.gaps) == 2 and "step 120" in e.value.gaps[1]
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        tr = load_trace(lost, gaps="nan")
    assert [x.category for x in w] == [TraceGapWarning, TraceGapWarning]
    assert tr["t"].size == 200 and np.allclose(tr["t"], np.arange(200) * 1e-3, rtol=0, atol=1e-12)
    pos = tr["surface_position"]
    assert np.isnan(pos[[0, 1, 50, 51, 52]]).all()
    keep = np.setdiff1d(np.arange(200), [0, 1, 50, 51, 52])
    assert np.array_equal(pos[keep], keep.astype(float))              # nothing shifted
    assert np.isnan(tr["eha_position"][120]) and np.isnan(tr["eha_position"]).sum() == 1
    assert np.array_equal(tr["ha_position"], np.arange(200.0))        # a whole topic stays whole

    # a lost command (the controller's topic): refused as well, named
    cmd = tmp_path / "cmd"
    _write_trace_bag(cmd, drop={"/actuators/command": [10]})
    with pytest.raises(TraceGapError, match=r"/actuators/command misses 1 of 200 samples: t = 0.010 s \(step 10\)"):
        load_trace(cmd)
    with pytest.raises(ValueError, match="gaps="):
        load_trace(whole, gaps="ignore")


def test_load_trace_refuses_two_different_samples_of_one_step(tmp_path):
    """A second publisher's sample of a step (another run on the domain) is never taken for the run's; a
    repeat with the same values (a stand-in taking over the step the lost actuator had published) is one."""
    from bags.traces import TraceGapError, load_trace

    repeat = tmp_path / "repeat"
    _write_trace_bag(repeat, extra={"/eha/state": [(100, 100.0)]})
    assert np.array_equal(load_trace(repeat)["eha_position"], np.arange(200.0))
    other = tmp_path / "other"
    _write_trace_bag(other, extra={"/ha/state": [(30, -5.0), (31, -5.0)]})
    with pytest.raises(TraceGapError, match=r"/ha/state holds two different samples of 2 step\(s\)"):
        load_trace(other)
    with pytest.warns(UserWarning):
        tr = load_trace(other, gaps="nan")
    assert np.isnan(tr["ha_position"][[30, 31]]).all() and np.isnan(tr["ha_position"]).sum() == 2
    # a second run's surface samples at the same seqs: the steps are not one run's
    mixed = tmp_path / "mixed"
    _write_trace_bag(mixed, extra={"/surface/state": [(5, 99.0)]})
    with pytest.raises(TraceGapError, match="/surface/state holds two different samples of 1 step"):
        load_trace(mixed)
    # another run's sample with its own seq at a stamp of this one: no step grid at all, refused
    foreign = tmp_path / "foreign"
    _write_trace_bag(foreign, extra={"/surface/state": [(5, 5.0, 700)]})
    with pytest.raises(TraceGapError, match=r"/surface/state: 201 \(stamp, seq\) pairs for 200 stamps"):
        load_trace(foreign)


def test_run_ids_are_read_exactly_and_analyze_names_another_run_s_messages(tmp_path):
    """Run ids are 64 bits: read as uint64 (float64 would make ids that differ in the low bits equal), on the fast
    path and the deserialising one alike; a bag with lock-step messages of two run ids is invalid (other_run)."""
    from bags.analyze import bag_verdict, load_series
    from bags.traces import read_columns

    a, b = 0xABCD_0000_0001 << 16 | 1, 0xABCD_0000_0001 << 16 | 2   # differ in the lowest bit only
    assert float(a) == float(b)
    bag = tmp_path / "two_runs"
    _write_trace_bag(bag, run_id=a, extra={"/eha/state": [(50, 50.0, 50, b)]})
    for fast in (True, False):
        c = read_columns(bag, {"/eha/state": ["run_id", "seq"]}, "test", fast=fast)["/eha/state"]
        assert c["run_id"].dtype == np.uint64 and c["seq"].dtype == np.uint64
        assert sorted(set(int(x) for x in c["run_id"])) == [a, b]
    v = bag_verdict(load_series(bag))
    other = [r for r in v.reasons if r.kind == "other_run"]
    assert v.verdict == "invalid" and len(other) == 1, v.text()
    assert other[0].detail.startswith("/eha/state: messages of 2 run ids:") and f"{b:#x} x1" in other[0].detail



def test_watcher_keeps_the_publishers_the_recorder_lost_while_watching():
    """RecorderWatcher (what the runner's record_unmatched comes from): a drop of a matched count is kept with the
    simulated time while the runner watches (start to finish), not before or after (the nodes leaving)."""
    from std_msgs.msg import String

    from bags.readiness import RecorderWatcher

    class _Node:
        def create_subscription(self, *args, **kwargs):
            return None

    w = RecorderWatcher(_Node())

    def status(**matched):
        w._on(String(data=json.dumps({"matched_publishers": matched})))

    status(**{"/ha/state": 1, "/faults": 4})
    status(**{"/ha/state": 0, "/faults": 4})  # before the start: not watched
    status(**{"/ha/state": 1, "/faults": 4})
    w.watching = lambda: 1.25
    status(**{"/ha/state": 1, "/faults": 3})
    status(**{"/ha/state": 0, "/faults": 3})
    w.watching = None
    status(**{"/ha/state": 0, "/faults": 0})  # after the finish
    assert w.drops == [("/faults", 4, 3, 1.25), ("/ha/state", 1, 0, 1.25)]
    assert w.status == {"matched_publishers": {"/ha/state": 0, "/faults": 0}}
