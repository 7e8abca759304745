"""Two identical lock-step runs give identical message contents in their bags."""
from __future__ import annotations

from mcap.reader import make_reader

from sync_controller.runner import RunConfig, run_scenario

# content depends on the wall clock (real-time factor, status timer; the verdict's informational reasons such
# as a DDS deadline missed on a loaded machine): not part of the simulation
WALL_CLOCK_TOPICS = {"/sim/status", "/controller/status", "/recorder/status", "/run/verdict"}


def contents(bag, run_id: int):
    """Per topic, (log time, CDR bytes) of every message; the run id (random at every start, in every lock-step
    message) is blanked: everything else must be the same to the byte."""
    out = {}
    mcap = next(bag.glob("*.mcap"))
    rid = run_id.to_bytes(8, "little")
    assert run_id
    with open(mcap, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.topic not in WALL_CLOCK_TOPICS:
                out.setdefault(channel.topic, []).append((message.log_time, bytes(message.data).replace(rid, bytes(8))))
    return {topic: sorted(msgs) for topic, msgs in out.items()}


def test_identical_runs_give_identical_bags(tmp_path):
    bags = []
    for i in range(2):
        bag = tmp_path / f"run{i}"
        res = run_scenario(RunConfig(scenario="sine", duration=2.0, record=bag, out_dir=tmp_path, quiet=True))
        assert res.ok, res.text()
        bags.append(contents(bag, res.run_id))
    a, b = bags
    assert set(a) == set(b)
    assert len(a["/surface/state"]) == 2001
    for topic in a:
        assert a[topic] == b[topic], f"{topic} differs between two identical runs"
