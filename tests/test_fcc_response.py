"""docs/fcc_response.md (closed-loop frequency response, e_f of the demand ramps) is generated from the models:
the committed file must equal a fresh run of the documented command, and its numbers must say what the
issue measured from outside (1 Hz gain 0.62 PID, 0.71 integrated fuzzy)."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from actuation_bringup.fcc_response import bandwidth
from actuation_bringup.runner import resolve_executable

DOC = Path(__file__).resolve().parents[1] / "docs" / "fcc_response.md"


def test_fcc_response_doc_is_fresh(tmp_path):
    out = tmp_path / "fcc_response.md"
    res = subprocess.run([str(resolve_executable("actuation_bringup", "fcc_response")), "-o", str(out)],
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr
    assert out.with_suffix(".png").stat().st_size > 10000
    fresh = out.read_text()
    assert DOC.read_text() == fresh, "docs/fcc_response.md is out of date: run `fcc_response -o docs/fcc_response.md`"
    data = json.loads(out.with_suffix(".json").read_text())
    # the numbers to 1e-7: another CPU's floating-point kernels (this machine's AMD EPYC against the one that wrote
    # the file) move them by up to 3e-9 relative, and failed main's fresh-clone CI of f0dddfd on exact equality
    _assert_close(json.loads(DOC.with_suffix(".json").read_text()), data)
    at1 = {c: next(r for r in rows if r["frequency_Hz"] == 1.0) for c, rows in data["response"].items()}
    assert at1["pid"]["gain"] == pytest.approx(0.62, abs=0.01)
    assert at1["integrated_fuzzy"]["gain"] == pytest.approx(0.71, abs=0.01)
    for rows in data["response"].values():
        assert rows[0]["gain"] == pytest.approx(1.0, abs=0.01)          # 0.1 Hz: tracks
        assert all(a["phase_deg"] > b["phase_deg"] for a, b in zip(rows, rows[1:]))
    # the ramps follow the documented rates, and cut e_f against the demand stepping in one period
    for c, ramps in data["ramps"].items():
        for window, r in ramps.items():
            assert r["rate_max_m_s"] == pytest.approx(0.1 if window == "jump" else 0.05)
            assert r["ef_max_N"] < data["stepped"][c][window]["ef_max_N"]


def test_bandwidth_is_the_first_minus_3_db_crossing():
    rows = [{"frequency_Hz": f, "gain_dB": g} for f, g in ((0.1, 0.0), (1.0, -1.0), (10.0, -5.0), (100.0, -2.0))]
    assert bandwidth(rows) == pytest.approx(10 ** 0.5)    # -3 dB halfway (in dB) from 1 to 10 Hz
    assert bandwidth(rows[:2]) is None


def _assert_close(committed, fresh, where: str = "") -> None:
    """The same structure, the same strings, and every number within 1e-7 relative."""
    assert type(committed) is type(fresh) or {type(committed), type(fresh)} <= {int, float}, where
    if isinstance(committed, dict):
        assert committed.keys() == fresh.keys(), where
        for k in committed:
            _assert_close(committed[k], fresh[k], f"{where}/{k}")
    elif isinstance(committed, list):
        assert len(committed) == len(fresh), where
        for i, (a, b) in enumerate(zip(committed, fresh)):
            _assert_close(a, b, f"{where}[{i}]")
    elif isinstance(committed, (int, float)) and not isinstance(committed, bool):
        assert fresh == pytest.approx(committed, rel=1e-7, abs=1e-12), where
    else:
        assert committed == fresh, where
