"""Bag tools benchmark: recorder sustained rate without loss, analyze throughput vs a plain rosbags loop.

1. Recorder: the synthetic publisher (bags.synth, every lock-step topic of the system once per
   step, 11 messages per step) is ramped in steps per second; at each rate the recorder (its own
   process, as the runner starts it) records for a few seconds and the bag is checked for every
   seq. The highest rate with nothing lost on the topics with a history of at least 1000 (the
   lock-step topics, and /fcc/demand with 5000) is the sustained rate without loss. Losses on
   topics the table gives a shorter history are shown apart: there the publisher's own history
   overwrites samples after that many messages of delay, whatever the recorder does. Optionally with N background
   processes that each keep a core busy for a fraction of the time (the plant nodes of a run).
2. Analyze: ``bags.analyze.load_series`` + metrics on the largest lossless bag, side by side with a
   plain rosbags read loop (AnyReader.messages + deserialize) over the same bag, all topics and the
   four topics analyze reads. Prints messages per second and ratios.
3. Replay timing: ``bags.replay_timing`` (play to a probe process) at rate 1 and 2, a few passes each:
   the distribution of the receive-time deviations from the bag's timing, and the player's pace.

Not a test: numbers depend on the machine and its load. Every process gets
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and its own ROS_DOMAIN_ID.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchargs import count, number

PY = sys.executable


def _env(domain: int) -> dict[str, str]:
    from actuation_core.ros import loopback_env

    return loopback_env(domain)


def _burn(duty: float, stop_at: float) -> None:  # pragma: no cover - background load
    period = 0.01
    while time.time() < stop_at:
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < duty * period:
            pass
        time.sleep((1 - duty) * period)


def _cpu_seconds(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/stat") as f:
            parts = f.read().rsplit(")", 1)[1].split()
        return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")
    except OSError:
        return float("nan")


def record_once(tmp: Path, steps_per_s: float, seconds: float, domain: int, extra: tuple[str, ...] = ()) -> dict:
    """One recorder run at ``steps_per_s``; returns published/recorded counts and losses."""
    bag = tmp / f"bag_{int(steps_per_s)}_{domain}"
    log = tmp / f"rec_{int(steps_per_s)}_{domain}.log"
    with open(log, "w") as f:
        rec = subprocess.Popen([PY, "-m", "bags.recorder", "--ros-args", "-p", f"output:={bag}",
                                "-p", "summary:=false", *[x for p in extra for x in ("-p", p)]],
                               env=_env(domain), stdout=f, stderr=subprocess.STDOUT)
    try:
        from bags.readiness import wait_line

        wait_line(rec, log, "recorder: ready")
        cpu0 = _cpu_seconds(rec.pid)
        t0 = time.monotonic()
        steps = int(steps_per_s * seconds)
        pub = subprocess.run([PY, "-m", "bags.synth", "--rate", str(steps_per_s), "--steps", str(steps),
                              "--wait-subscribers", "1", "--wait-recorder", "--linger", "1.0"], env=_env(domain), capture_output=True,
                             text=True, timeout=seconds * 10 + 60)
        cpu1, t1 = _cpu_seconds(rec.pid), time.monotonic()
        if pub.returncode != 0:
            raise SystemExit(f"bench: synthetic publisher failed: {pub.stderr}")
        p = json.loads(pub.stdout.strip().splitlines()[-1])
    finally:
        rec.send_signal(signal.SIGINT)
        rec.wait(120)
    import yaml

    from actuation_core.topics import LOCKSTEP_DEPTH, TOPICS

    s = yaml.safe_load((bag / "recording_summary.yaml").read_text())
    deep = {t.name for t in TOPICS if t.depth >= LOCKSTEP_DEPTH}
    lost_by_topic = {}
    for name, n_pub in p["counts"].items():
        d = s["topics"].get(name, {"count": 0})
        lost_by_topic[name] = max(0, n_pub - d["count"]) + d.get("missing", 0)
    lost = sum(v for k, v in lost_by_topic.items() if k in deep)
    shallow = {k: v for k, v in lost_by_topic.items() if k not in deep and v}
    return {"steps_per_s": steps_per_s, "target_msg_s": p["messages"] / seconds if seconds else 0,
            "published": p["messages"], "pub_rate": p["rate"], "recorded": s["messages"], "lost": lost,
            "lost_shallow": shallow,
            "recorder_cpu": (cpu1 - cpu0) / (t1 - t0) if t1 > t0 else float("nan"), "bag": bag}


def recorder_ramp(tmp: Path, rates: list[float], seconds: float, load: int, duty: float) -> tuple[list[dict], dict | None]:
    burners = []
    if load:
        stop_at = time.time() + 3600
        burners = [mp.Process(target=_burn, args=(duty, stop_at), daemon=True) for _ in range(load)]
        for b in burners:
            b.start()
    rows, best = [], None
    try:
        for r in rates:
            row = record_once(tmp, r, seconds, random.randint(101, 230))
            ok = row["lost"] == 0 and row["pub_rate"] >= 0.95 * row["target_msg_s"]
            row["ok"] = ok
            rows.append(row)
            print(f"  {r:7.0f} steps/s: published {row['published']:7d} at {row['pub_rate']:8.0f} msg/s, recorded "
                  f"{row['recorded']:7d}, lost {row['lost']:6d}, recorder CPU {100 * row['recorder_cpu']:5.1f} %"
                  + (f" (depth<{1000} topics lost {row['lost_shallow']})" if row["lost_shallow"] else "")
                  + ("" if ok else "  <- loss or publisher below target"), flush=True)
            if row["lost"] == 0 and (best is None or row["pub_rate"] > best["pub_rate"]):
                best = row
            if row["lost"] > 0:
                break
    finally:
        for b in burners:
            b.terminate()
    return rows, best


def analyze_throughput(bag: Path, repeats: int = 3) -> dict:
    from rosbags.highlevel import AnyReader

    from bags.analyze import NEEDED, load_series, series_metrics

    def plain(topics):
        t0 = time.perf_counter()
        n = 0
        with AnyReader([bag]) as r:
            conns = [c for c in r.connections if topics is None or c.topic in topics]
            for c, _, raw in r.messages(connections=conns):
                r.deserialize(raw, c.msgtype)
                n += 1
        return n, time.perf_counter() - t0

    def ours():
        t0 = time.perf_counter()
        s = load_series(bag, progress=False)
        series_metrics(s)
        return s["messages"], time.perf_counter() - t0

    files = sorted(bag.glob("*.mcap"))

    def scan_ours():
        from bags.bagio import scan_mcap_raw

        t0 = time.perf_counter()
        n = sum(1 for f in files for _ in scan_mcap_raw(f, NEEDED))
        return n, time.perf_counter() - t0

    def scan_mcap_library():
        # the mcap library's record stream (chunks decompressed, CRCs checked), same topics
        from mcap.records import Channel, Message
        from mcap.stream_reader import StreamReader

        t0 = time.perf_counter()
        n = 0
        wanted = set(NEEDED)
        for f in files:
            topic_of = {}
            with open(f, "rb") as fh:
                for rec in StreamReader(fh, validate_crcs=True).records:
                    if isinstance(rec, Message):
                        n += topic_of.get(rec.channel_id) in wanted
                    elif isinstance(rec, Channel):
                        topic_of[rec.id] = rec.topic
        return n, time.perf_counter() - t0

    res = {}
    for name, fn in (("plain_all", lambda: plain(None)), ("plain_needed", lambda: plain(NEEDED)),
                     ("analyze", ours), ("scan_ours", scan_ours), ("scan_mcap", scan_mcap_library)):
        best = min((fn() for _ in range(repeats)), key=lambda x: x[1])
        res[name] = {"messages": best[0], "seconds": best[1], "msg_s": best[0] / best[1]}
    with AnyReader([bag]) as r:
        res["bag_messages"] = sum(c.msgcount for c in r.connections)
    return res


def replay_timing(tmp: Path, passes: int) -> None:
    from bags.replay_timing import measure, timing_bag

    bag = tmp / "timing_bag"
    expected = timing_bag(bag)
    print(f"bench_bags: replay timing, {len(expected)} messages 0.6-6 ms apart, play -> probe process, "
          f"{passes} passes per rate", flush=True)
    for rate in (1.0, 2.0):
        rows = [measure(bag, expected, rate, tmp, 180 + i, tag=f"_{rate}_{i}") for i in range(passes)]
        for r in rows:
            print("  " + r.line())
        med = {k: sorted(getattr(r, k) for r in rows)[len(rows) // 2] for k in ("median_ms", "p90_ms", "p99_ms",
                                                                             "max_ms", "send_max_ms")}
        print(f"  rate {rate:g}, median over passes: deviation median {med['median_ms']:.3f} ms, 90th "
              f"{med['p90_ms']:.3f} ms, 99th {med['p99_ms']:.3f} ms, max {med['max_ms']:.3f} ms; send max "
              f"{med['send_max_ms']:.3f} ms; all in order: {all(r.in_order for r in rows)}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=number(0.1, 3600, " s"), default=4.0,
                    help="seconds of publishing per rate (default 4)")
    ap.add_argument("--rates", default="1000,2000,3000,4000,5000,6000",
                    help="steps per second to try, comma-separated (x ~11 messages per step)")
    ap.add_argument("--load", type=count(0, 64), default=4,
                    help="background busy processes in the loaded ramp (default 4)")
    ap.add_argument("--duty", type=number(0.0, 1.0), default=0.4, help="fraction of time each background process spins")
    ap.add_argument("--no-idle", action="store_true", help="skip the ramp without background load")
    ap.add_argument("--replay-passes", type=count(0, 1000), default=5,
                    help="replays per rate for the timing (default 5; 0: skip)")
    a = ap.parse_args(argv)
    try:
        rates = [number(1.0, 1e5, " steps per second")(x) for x in a.rates.split(",") if x.strip()]
    except argparse.ArgumentTypeError as exc:
        ap.error(f"--rates: {exc}")
    if not rates:
        ap.error("--rates: no rate given")
    out = {}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        best_bag = None
        ramps = ([("idle machine", 0)] if not a.no_idle else []) + \
            ([(f"{a.load} background processes at {100 * a.duty:.0f} % CPU each", a.load)] if a.load else [])
        for title, load in ramps:
            print(f"bench_bags: recorder ramp, {title} ({os.cpu_count()} cores)", flush=True)
            rows, best = recorder_ramp(tmp, rates, a.seconds, load, a.duty)
            out[title] = best["pub_rate"] if best else 0.0
            if best is not None and (best_bag is None or best["recorded"] > best_bag[1]):
                best_bag = (best["bag"], best["recorded"])
        for title, rate in out.items():
            print(f"bench_bags: recorder max sustained rate without loss, {title}: {rate:,.0f} msg/s "
                  f"({rate / 12000:.2f} x the system's 12 topics x 1 kHz)")
        if best_bag is not None:
            print(f"bench_bags: analyze throughput on {best_bag[0].name} ({best_bag[1]} messages)", flush=True)
            r = analyze_throughput(best_bag[0])
            pa, pn, an = r["plain_all"], r["plain_needed"], r["analyze"]
            print(f"  plain rosbags loop, all topics      : {pa['msg_s']:10,.0f} msg/s ({pa['messages']} msgs, "
                  f"{pa['seconds']:.2f} s)")
            print(f"  plain rosbags loop, the 4 topics    : {pn['msg_s']:10,.0f} msg/s ({pn['messages']} msgs, "
                  f"{pn['seconds']:.2f} s)")
            print(f"  analyze (read 4 topics + metrics)   : {an['msg_s']:10,.0f} msg/s ({an['messages']} msgs, "
                  f"{an['seconds']:.2f} s)")
            print(f"  ratio analyze / plain loop, same 4 topics: {an['msg_s'] / pn['msg_s']:.2f}")
            print(f"  ratio time(plain loop, whole bag) / time(analyze): {pa['seconds'] / an['seconds']:.2f} "
                  f"(analyze skips the other topics)")
            so, sm = r["scan_ours"], r["scan_mcap"]
            print(f"  raw scan of the 4 topics, bags.bagio.scan_mcap_raw: {so['msg_s']:10,.0f} msg/s; "
                  f"mcap.StreamReader: {sm['msg_s']:10,.0f} msg/s; ratio {so['msg_s'] / sm['msg_s']:.2f}")
        if a.replay_passes > 0:
            replay_timing(tmp, a.replay_passes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
