"""docs/interface.md is generated from the code: it must equal a fresh generation and name everything.

If this fails after you changed a topic, message, service or parameter, regenerate the doc:

    source scripts/env.sh && python scripts/gen_interface_doc.py
"""
from __future__ import annotations

import difflib
import importlib.util
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GENERATOR = ROOT / "scripts" / "gen_interface_doc.py"
DOC = ROOT / "docs" / "interface.md"


@pytest.fixture(scope="module")
def gen():
    spec = importlib.util.spec_from_file_location("gen_interface_doc", GENERATOR)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    try:
        spec.loader.exec_module(mod)
        yield mod
    finally:
        sys.modules.pop(spec.name, None)


@pytest.fixture(scope="module")
def fresh(gen) -> str:
    return gen.generate()


@pytest.fixture(scope="module")
def doc() -> str:
    assert DOC.is_file(), f"{DOC.relative_to(ROOT)} is missing: generate it with `{_regen()}`"
    return DOC.read_text()


def _regen() -> str:
    return "source scripts/env.sh && python scripts/gen_interface_doc.py"


def test_doc_is_up_to_date(doc, fresh):
    if doc != fresh:
        diff = "".join(list(difflib.unified_diff(doc.splitlines(True), fresh.splitlines(True), "docs/interface.md",
                                                 "generated", n=1))[:60])
        pytest.fail(f"docs/interface.md is out of date with the code: regenerate it with `{_regen()}` and commit "
                    f"it.\nFirst differences:\n{diff}", pytrace=False)


def test_every_topic_and_type_is_documented(doc):
    from actuation_core.topics import TOPICS

    for t in TOPICS:
        assert f"| `{t.name}` |" in doc, f"topic {t.name} missing from the topic table"
        assert f"### `{t.type}`" in doc, f"message type {t.type} of {t.name} has no field table"


def test_every_message_field_is_documented(doc):
    for path in sorted((ROOT / "interfaces" / "msg").glob("*.msg")):
        typ = f"interfaces/msg/{path.stem}"
        if f"### `{typ}`" not in doc:
            continue  # a type no topic uses yet
        section = doc.split(f"### `{typ}`", 1)[1].split("\n### ", 1)[0]
        for line in path.read_text().splitlines():
            line = line.split("#", 1)[0].strip()
            if line:
                name = re.split(r"[\s=]+", line)[1]
                assert f"| `{name}` |" in section, f"{typ}: field {name} missing"


def test_every_service_is_documented(doc):
    from actuation_core.topics import SERVICES

    expected = set(SERVICES) | {"/sim/start", "/sim/stop", "/sim/reset", "/controller/select", "/controller/set_mode"}
    for name in sorted(expected):
        assert f"| `{name}` |" in doc, f"service {name} missing from the service table"


def _expected_parameters() -> dict[str, list[str]]:
    """Every parameter of every node, assembled here independently of the generator (from the brief)."""
    from eha_plant.model import SPECS as EHA
    from ha_plant.model import SPECS as HA
    from surface_plant.loads import LOAD_SPECS
    from surface_plant.model import SPECS as SURFACE
    from surface_plant.node import SIM_SPECS
    from sync_controller.specs import PARAMETER_SPECS

    ha = ["ha." + s.name for s in HA]
    eha = ["eha." + s.name for s in EHA]
    return {
        "ha_plant": ha,
        "eha_plant": eha,
        "surface_plant": [s.name for s in SURFACE + LOAD_SPECS + SIM_SPECS],
        "sync_controller": [s.name for s in PARAMETER_SPECS] + ha + eha,
        "recorder": ["output", "topics", "compression", "time_base", "chunk_size", "chunk_interval", "executor",
                     "summary"],
        "fcc_emulator": ["profile", "summary", "start_delay", "wait_for_controller", "lockstep", "source"],
    }


def test_every_parameter_is_documented(doc):
    for node, names in _expected_parameters().items():
        head = f"### `{node}`"
        assert head in doc, f"no parameter section for {node}"
        section = doc.split(head, 1)[1].split("\n### ", 1)[0]
        for name in names:
            assert f"| `{name}` |" in section, f"{node}: parameter {name} missing from its section"


def test_required_parameters_show_the_system_yaml_value(doc):
    from actuation_core.params import load_section
    from ha_plant.model import SPECS

    values = load_section(ROOT / "actuation_core" / "config" / "system.yaml", "ha_plant")
    section = doc.split("### `ha_plant`", 1)[1].split("\n### ", 1)[0]
    for s in SPECS:
        if s.default is None:
            row = next(r for r in section.splitlines() if r.startswith(f"| `ha.{s.name}` |"))
            cells = [c.strip() for c in row.strip("|").split("|")]
            assert cells[2] == "**required**" and float(cells[3]) == pytest.approx(values[f"ha.{s.name}"], rel=1e-5)


def test_fcc_example_compiles(doc):
    blocks = re.findall(r"```python\n(.*?)```", doc.split("## Connect your own FCC", 1)[1], flags=re.S)
    assert blocks, "the FCC section has no Python example"
    compile(blocks[0], "fcc_example.py", "exec")
    assert '"/fcc/demand"' in blocks[0] and "use_sim_time" in blocks[0]
