"""The benchmarks (bench/run, README "Benchmarks") refuse a bad option with the option and its limit, exit 2,
before they start anything: before, `--repeats 0` ended in an IndexError after a run, `--duration nan` in a
ValueError traceback, `--duration 0` in "no breakdown" after starting twelve processes, all with exit 1."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"

CASES = [
    ("bench_floor.py", ["--repeats", "0"], "--repeats: '0': expected a whole number in [1, "),
    ("bench_floor.py", ["--duration", "nan"], "--duration: 'nan': expected a finite number in [0.2, 3600] s"),
    ("bench_floor.py", ["--duration", "0.05"], "--duration: '0.05': expected a finite number in [0.2, 3600] s"),
    ("bench_rtf.py", ["--duration", "-1"], "--duration: '-1': expected a finite number in [0.01, 3600] s"),
    ("bench_rtf.py", ["--repeats", "two"], "--repeats: 'two': expected a whole number"),
    ("bench_bags.py", ["--rates", "1000,fast"], "--rates: 'fast': expected a finite number in [1, 100000]"),
    ("bench_bags.py", ["--rates", ","], "--rates: no rate given"),
    ("bench_bags.py", ["--duty", "1.5"], "--duty: '1.5': expected a finite number in [0, 1]"),
    ("bench_bags.py", ["--seconds", "inf"], "--seconds: 'inf': expected a finite number"),
    ("bench_study.py", ["--samples", "0"], "--samples: '0': expected a whole number in [1, "),
    ("bench_identify.py", ["--repeats", "-3"], "--repeats: '-3': expected a whole number in [1, "),
]


@pytest.mark.parametrize("script,args,message", CASES, ids=[f"{c[0]} {' '.join(c[1])}" for c in CASES])
def test_bench_refuses_a_bad_option(script, args, message, tmp_path):
    p = subprocess.run([sys.executable, str(BENCH / script), *args], capture_output=True, text=True, timeout=120,
                       cwd=tmp_path)
    assert p.returncode == 2, p.stdout[-2000:] + p.stderr[-2000:]
    assert message in p.stderr and "Traceback" not in p.stderr, p.stderr[-2000:]
    assert p.stdout == "", "nothing measured, nothing printed as a result"
