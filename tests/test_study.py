"""The ``study`` command: a small grid on a LocalCluster of 2 workers writes its table, JSON and plots;
a seed reproduces a Monte Carlo study; a worker killed mid-study loses nothing; bad study files are
refused naming the entry. Driven as a user would: the installed executable, in its own process."""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from actuation_bringup.study import StudyError, load_spec, make_cases

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / ".venv" / "lib" / "actuation_bringup" / "study"
SMALL = ROOT / "actuation_bringup" / "config" / "study_small.yaml"


def study(*args: str, timeout: float = 600.0) -> subprocess.CompletedProcess:
    exe = [str(STUDY)] if STUDY.exists() else [sys.executable, "-m", "actuation_bringup.study"]
    return subprocess.run(exe + list(args), capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL)


def rows(path: Path) -> list[dict]:
    with open(path) as fh:
        return [{k: v for k, v in r.items() if k != "seconds"} for r in csv.DictReader(fh)]


def write_spec(tmp: Path, text: str) -> Path:
    p = tmp / "spec.yaml"
    p.write_text(text)
    return p


MC = """design: monte_carlo
scenarios: [square]
controllers: [pid, robust]
duration: 1.2
seed: 11
samples: 5
parameters:
  ha_leakage: {keys: [ha_plant.ha.cylinder.leakage], uniform: [0.9, 1.1]}
  K_q: {keys: [ha_plant.ha.servo_valve.flow_gain], uniform: [0.9, 1.1]}
"""


@pytest.fixture(scope="module")
def small_grid(tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "small"
    res = study("run", str(SMALL), "-o", str(out), "--workers", "2")
    assert res.returncode == 0, res.stderr[-3000:]
    return out, res


def test_small_grid_writes_table_json_and_plots(small_grid):
    out, res = small_grid
    table = rows(out / "cases.csv")
    spec = load_spec(SMALL)
    cases = make_cases(spec)
    assert len(cases) <= 20
    assert len(table) == len(cases) * len(spec.scenarios) * len(spec.controllers)
    doc = json.loads((out / "study.json").read_text())
    assert doc["workers"] == 2 and doc["cases"] == len(cases)
    assert {r["case"] for r in table} == {c.id for c in cases}
    for name in ("distribution.png",):
        assert (out / name).stat().st_size > 10_000
    robust = [r for r in table if r["controller"] == "robust"]
    pid = {r["case"]: r for r in table if r["controller"] == "pid"}
    assert all(float(r["reduction"]) > 50.0 for r in robust)           # it does what it is for, on every plant
    assert all(float(pid[r["case"]]["reduction"]) == 0.0 for r in robust)  # the baseline is its own reference
    # the summary printed is the JSON's
    s = doc["summary"]["square/robust"]
    assert f"min {s['reduction_min']:.1f} %" in res.stdout


def test_oat_writes_tornado(tmp_path):
    spec = write_spec(tmp_path, """design: oat
scenarios: [square]
controllers: [pid, robust]
duration: 1.2
parameters:
  K_q: {keys: [ha_plant.ha.servo_valve.flow_gain], levels: [0.8, 1.2]}
  inductance: {keys: [eha_plant.eha.motor.model_inductance], values: [true]}
""")
    res = study("run", str(spec), "-o", str(tmp_path / "oat"), "--workers", "1", "--no-progress")
    assert res.returncode == 0, res.stderr[-3000:]
    assert (tmp_path / "oat" / "tornado.png").stat().st_size > 10_000
    cases = {r["case"] for r in rows(tmp_path / "oat" / "cases.csv")}
    assert cases == {"nominal", "K_q@0.8", "K_q@1.2", "inductance=True"}
    # every row says what the fault monitor did: nothing on these plants, and how close it came
    table = rows(tmp_path / "oat" / "cases.csv")
    assert {r["monitor_detections"] for r in table} == {"0"} and {r["mode_final"] for r in table} == {"active_active"}
    assert all(0.0 <= float(r[f"{k}_margin"]) < 1.0 for r in table for k in ("ha_flow", "ha_valve", "eha_torque"))


def test_a_plant_fault_in_a_study_is_found_by_the_monitor(tmp_path):
    """Issue 11's valve jam as a study case: the monitor isolates the HA and goes to A/P with the EHA."""
    spec = write_spec(tmp_path, """design: oat
scenarios: [square]
controllers: [pid, robust]
duration: 2.3
parameters:
  ha_valve_jam: {values: [{ha_plant.fault.kind: valve_jam, ha_plant.fault.time: 2.0}]}
  surface_mass: {keys: [surface_plant.surface.mass], levels: [1.1]}
""")
    res = study("run", str(spec), "-o", str(tmp_path / "jam"), "--workers", "1", "--no-progress")
    assert res.returncode == 0, res.stderr[-3000:]
    table = {(r["case"], r["controller"]): r for r in rows(tmp_path / "jam" / "cases.csv")}
    for c in ("pid", "robust"):
        jam = table["ha_valve_jam", c]
        assert jam["fault_kind"] == "valve_jam" and jam["detection_actuator"] == "ha" and jam["isolated"] == "True"
        assert 0.0 < float(jam["detection_latency"]) <= 0.05 and jam["mode_final"] == "eha_active"
        assert float(jam["ef_over_active_load"]) <= 1.1
        for case in ("nominal", "surface_mass@1.1"):
            assert table[case, c]["monitor_detections"] == "0" and table[case, c]["fault_kind"] == ""
    # the robustness report says where the monitor changed the operating mode (e_f is then no force fighting)
    res = study("report", str(tmp_path / "jam"), "-o", str(tmp_path / "report.md"))
    assert res.returncode == 0, res.stderr[-3000:]
    jam_line = next(line for line in (tmp_path / "report.md").read_text().splitlines() if line.startswith("| ha_valve_jam"))
    assert "the fault monitor switched to active/passive: pid square at 2.0" in jam_line and "robust square" in jam_line
    assert not any("active/passive" in line for line in (tmp_path / "report.md").read_text().splitlines()
                   if line.startswith(("| nominal", "| surface_mass")))


def test_monte_carlo_is_reproducible_for_a_seed(tmp_path):
    spec = load_spec(write_spec(tmp_path, MC))
    assert [c.changes for c in make_cases(spec)] == [c.changes for c in make_cases(spec)]
    other = load_spec(tmp_path / "spec.yaml", seed=12)
    assert [c.changes for c in make_cases(other)] != [c.changes for c in make_cases(spec)]
    a = study("run", str(tmp_path / "spec.yaml"), "-o", str(tmp_path / "a"), "--workers", "2", "--no-progress")
    b = study("run", str(tmp_path / "spec.yaml"), "-o", str(tmp_path / "b"), "--workers", "1", "--no-progress")
    assert a.returncode == 0 and b.returncode == 0, a.stderr[-2000:] + b.stderr[-2000:]
    ra, rb = rows(tmp_path / "a" / "cases.csv"), rows(tmp_path / "b" / "cases.csv")
    assert len(ra) == 12 and ra == rb  # same plants, same numbers, whatever the number of workers


def test_a_killed_worker_loses_nothing(tmp_path):
    """SIGKILL one of the two workers of an existing cluster while the study runs on it: the cases
    finished before are kept as they were, the lost tasks are resubmitted, the study completes with
    every case once and the same numbers as an undisturbed run."""
    from distributed import Client, LocalCluster

    spec = write_spec(tmp_path, MC.replace("samples: 5", "samples: 15").replace("duration: 1.2", "duration: 3.0"))
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                           host="127.0.0.1")
    client = Client(cluster)
    out = tmp_path / "killed"
    proc = None
    try:
        pids = client.run(os.getpid)
        exe = [str(STUDY)] if STUDY.exists() else [sys.executable, "-m", "actuation_bringup.study"]
        proc = subprocess.Popen(exe + ["run", str(spec), "-o", str(out), "--scheduler", cluster.scheduler_address,
                                       "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        ckpt = out / "cases.jsonl"
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            if ckpt.exists() and len(ckpt.read_text().splitlines()) >= 2:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the study finished before a worker could be killed: make it longer"
        before = ckpt.read_text().splitlines()
        victim = sorted(pids.values())[0]
        os.kill(victim, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=600)
        assert proc.returncode == 0, stderr[-3000:]
        after = ckpt.read_text().splitlines()
        assert after[:len(before)] == before          # finished cases kept as they were
        keys = [tuple(json.loads(line)[k] for k in ("case", "scenario")) for line in after]
        assert len(keys) == len(set(keys)) == 16      # every case exactly once
        assert len(before) < 16
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        client.close()
        cluster.close()
    undisturbed = study("run", str(spec), "-o", str(tmp_path / "ref"), "--workers", "2", "--no-progress")
    assert undisturbed.returncode == 0
    key = lambda r: (r["case"], r["controller"])  # noqa: E731
    assert sorted(rows(out / "cases.csv"), key=key) == sorted(rows(tmp_path / "ref" / "cases.csv"), key=key)


@pytest.mark.parametrize("text, message", [
    ("design: sweep\nparameters: {a: {levels: [1]}}\n", "'design' = 'sweep'"),
    ("design: oat\nparameters:\n  x: {keys: [ha_plant.ha.no_such], levels: [0.9]}\n", "ha_plant.ha.no_such"),
    ("design: oat\nparameters:\n  x: {keys: [ha_plant.ha.cylinder.leakage], levels: [-1]}\n", "positive factors"),
    ("design: monte_carlo\nsamples: 3\nparameters:\n  x: {keys: [ha_plant.ha.cylinder.leakage], levels: [1.1]}\n",
     "uniform"),
    ("design: oat\nparameters:\n  jam: {values: [{ha_plant.fault.kind: melt}]}\n", "fault.kind"),
    ("design: oat\ncontrollers: [pid, lqr]\nparameters:\n  x: {keys: [ha_plant.ha.cylinder.leakage], levels: [1]}\n",
     "controller 'lqr'"),
])
def test_bad_study_files_are_refused_naming_the_entry(tmp_path, text, message):
    spec = write_spec(tmp_path, text)
    with pytest.raises(StudyError, match=message.replace("(", r"\(").replace("[", r"\[")):
        make_cases(load_spec(spec))
    res = study("run", str(spec), "-o", str(tmp_path / "out"))
    assert res.returncode == 2 and message in res.stderr
    assert not (tmp_path / "out" / "cases.csv").exists()


@pytest.mark.parametrize("args, message", [
    (["--retries", "-1"], "--retries -1: expected 0 or more"),
    (["--workers", "0"], "--workers 0: expected at least 1"),
    (["--samples", "5"], "--samples 5: only a monte_carlo study draws plants"),  # before: ignored, 10 plants run
    # before: an OSError traceback after the connect timeout, exit 1
    (["--scheduler", "tcp://127.0.0.1:9"], "--scheduler tcp://127.0.0.1:9: no Dask scheduler reached there"),
    (["--scheduler", "nonsense::"], "--scheduler nonsense::: no Dask scheduler reached there"),
    # before: ignored (the given cluster has its own workers)
    (["--workers", "4", "--scheduler", "tcp://127.0.0.1:9"], "--workers 4 with --scheduler"),
])
def test_bad_options_are_refused_in_one_line(tmp_path, args, message):
    res = study("run", str(SMALL), "-o", str(tmp_path / "out"), "--no-progress", *args, timeout=120)
    assert res.returncode == 2, res.stderr
    assert message in res.stderr.strip().splitlines()[-1] and "Traceback" not in res.stderr, res.stderr
    assert not (tmp_path / "out").exists()


def test_report_of_a_missing_or_broken_study_is_one_line(tmp_path):
    """`study report` on a folder without study.json, or with a broken one: before, a ValueError / KeyError
    traceback, exit 1."""
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "study.json").write_text('{"rows": []}')
    for folder, words in ((tmp_path / "none", "no study.json"), (broken, "not a finished study's result")):
        res = study("report", str(folder), "-o", str(tmp_path / "r.md"), timeout=120)
        assert res.returncode == 2, res.stderr
        last = res.stderr.strip().splitlines()[-1]
        assert last.startswith("study: report: ") and words in last and "Traceback" not in res.stderr, res.stderr
    assert not (tmp_path / "r.md").exists()


def test_an_existing_output_is_not_overwritten(small_grid):
    out, _ = small_grid
    before = (out / "cases.jsonl").read_text()
    res = study("run", str(SMALL), "-o", str(out), "--workers", "1")
    assert res.returncode == 2 and "--resume" in res.stderr
    assert (out / "cases.jsonl").read_text() == before
    resumed = study("run", str(SMALL), "-o", str(out), "--resume", "--workers", "1", "--no-progress")
    assert resumed.returncode == 0 and "0 tasks to run" in resumed.stderr


def test_rerun_a_case_distributed(tmp_path):
    """--rerun: the chosen plant again with every node its own process (actuation_bringup.runner); the
    study reports the distance to its reference and succeeds only within the bounds."""
    spec = write_spec(tmp_path, """design: oat
scenarios: [square]
controllers: [pid, robust]
duration: 2.0
parameters:
  K_q: {keys: [ha_plant.ha.servo_valve.flow_gain], levels: [0.8]}
""")
    res = study("run", str(spec), "-o", str(tmp_path / "out"), "--workers", "1", "--no-progress",
                "--rerun", "K_q@0.8")
    assert res.returncode == 0, res.stderr[-3000:]
    rerun = json.loads((tmp_path / "out" / "rerun.json").read_text())
    assert [(r["case"], r["controller"]) for r in rerun] == [("K_q@0.8", "pid"), ("K_q@0.8", "robust")]
    for r in rerun:
        assert r["ok"] and r["within_bounds"], r
        assert r["max_ef_error"] < 20.0 and r["max_position_error"] < 1e-6, r
    bad = study("run", str(spec), "-o", str(tmp_path / "out2"), "--workers", "1", "--no-progress",
                "--rerun", "no_such_case")
    assert bad.returncode == 2 and "no_such_case" in bad.stderr
    assert not (tmp_path / "out2").exists()  # refused before anything ran


def test_a_partial_study_is_summarised_and_reported_as_incomplete(small_grid, tmp_path):
    """What a stopped study finished can be tabulated and reported, and both say it is incomplete."""
    out, _ = small_grid
    part = tmp_path / "part"
    part.mkdir()
    lines = (out / "cases.jsonl").read_text().splitlines()
    (part / "cases.jsonl").write_text("\n".join(lines[:4]) + "\n" + lines[4][:20])  # and a torn last line
    res = study("run", str(SMALL), "-o", str(part), "--summarise")
    assert res.returncode == 1 and "INCOMPLETE: 4 of 10" in res.stderr and "incomplete record" in res.stderr
    doc = json.loads((part / "study.json").read_text())
    assert doc["complete"] is False and doc["tasks_done"] == 4 and len(rows(part / "cases.csv")) == 8
    full = study("run", str(SMALL), "-o", str(out), "--summarise")
    assert full.returncode == 0
    assert json.loads((out / "study.json").read_text())["complete"] is True


def test_resuming_with_another_study_is_refused(small_grid, tmp_path):
    """Case ids (nominal, grid-..., mc-00001) are the same for another seed, duration or controller set: a
    --resume with another study file would report the old plants' rows as the new study's."""
    out, _ = small_grid
    before = (out / "cases.jsonl").read_text()
    other = write_spec(tmp_path, SMALL.read_text() + "\nduration: 0.7\n" if "duration:" not in SMALL.read_text()
                       else "\n".join(("duration: 0.7" if line.startswith("duration:") else line)
                                      for line in SMALL.read_text().splitlines()) + "\n")
    res = study("run", str(other), "-o", str(out), "--resume", "--workers", "1", "--no-progress")
    assert res.returncode == 2, res.stderr
    assert "written by another study (it differs in duration)" in res.stderr and "new output folder" in res.stderr
    assert (out / "cases.jsonl").read_text() == before
