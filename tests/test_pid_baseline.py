"""The PID baseline on the monolithic plant reproduces the paper's PID rows (Tables 6 and 7) within 5 %."""
from __future__ import annotations

import numpy as np
import pytest

from actuation_bringup.monolithic import System, simulate

PAPER = {"square": (8350.0, -6800.0), "sine": (8350.0, -4430.0)}


@pytest.mark.parametrize("scenario", ["square", "sine"])
def test_pid_rows_of_tables_6_and_7(scenario):
    tr = simulate(System.from_file(None, scenario), "pid", duration=5.0)
    t, ef = tr["t"], tr["force_fighting"]
    before = np.abs(ef[t < 1.0]).max()
    under = ef[tr["load"] != 0.0]  # while the load acts (the square wave is off half of the time)
    extremum = under[np.argmax(np.abs(under))]
    initial, loaded = PAPER[scenario]
    assert before == pytest.approx(initial, rel=0.05)
    assert extremum == pytest.approx(loaded, rel=0.05)
    # and the surface reaches the 30 mm demand
    assert tr["surface_position"][np.searchsorted(t, 0.99)] == pytest.approx(0.03, abs=1.5e-3)
