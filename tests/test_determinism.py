"""Two identical lock-step runs give identical message contents in their bags."""
from __future__ import annotations

from mcap.reader import make_reader

from actuation_bringup.runner import RunConfig, run_scenario

# content depends on the wall clock (real-time factor, status timer; the verdict's informational reasons such
# as a DDS deadline missed on a loaded machine): not part of the simulation
WALL_CLOCK_TOPICS = {"/sim/status", "/controller/status", "/recorder/status", "/run/verdict"}


def contents(bag, run_id: int | None = None):
    """Every message's log time and bytes per topic (but WALL_CLOCK_TOPICS), with the run's id zeroed: a run id
    is random (actuation_core.integrity), one per run, in every lock-step message and /faults event. Without
    ``run_id``, the bag's /run/verdict gives it."""
    from bags.traces import read_columns  # noqa: PLC0415

    if run_id is None:
        verdicts = read_columns(bag, {"/controller/state": ["demand"]}, "the run id", decode=["/run/verdict"])
        run_id = int(verdicts["/run/verdict"]["messages"][-1].run_id)
    assert run_id, f"{bag}: no run id"
    rid = run_id.to_bytes(8, "little")   # CDR, little endian
    out = {}
    mcap = next(bag.glob("*.mcap"))
    with open(mcap, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.topic not in WALL_CLOCK_TOPICS:
                data = bytes(message.data).replace(rid, bytes(8))
                out.setdefault(channel.topic, []).append((message.log_time, data))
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
