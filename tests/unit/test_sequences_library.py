"""The shipped library: every file loads, validates and expands against the default Ratings()."""

from __future__ import annotations

from sequences import expand, library, library_names, library_text, validate
from sequences.models import CHANNELS
from sequences.steps import BeginPoint, SetDecoupling, StepResponse, ThermalHold
from service.bench import port
from service.bench.port import Ratings

EXPECTED = {
    "efficiency_map",
    "efficiency_map_4q",
    "identify_and_tune",
    "step_speed",
    "step_torque",
    "temperature_rise",
}


def test_the_library_lists_the_standard_sequences() -> None:
    assert set(library_names()) == EXPECTED
    assert "efficiency_map" in library_text("efficiency_map")


def test_every_library_sequence_validates_and_expands() -> None:
    for name, seq in library().items():
        assert seq.name == name
        validate(seq, Ratings())
        steps = list(expand(seq, Ratings()))
        assert isinstance(steps[0], SetDecoupling)
        assert any(isinstance(s, BeginPoint) for s in steps)


def test_map_sizes() -> None:
    lib = library()
    kinds = lambda name: [  # noqa: E731
        s.kind for s in expand(lib[name], Ratings()) if isinstance(s, BeginPoint)
    ]
    assert kinds("efficiency_map").count("map") == 100
    assert kinds("efficiency_map").count("reference") == 5  # start, after 25, 50, 75, 100
    four = [s for s in expand(lib["efficiency_map_4q"], Ratings()) if isinstance(s, BeginPoint)]
    gen = [b for b in four if b.kind == "map" and b.quadrant == "generating"]
    assert len(gen) == 100
    assert all((b.torque_nm or 0) < 0 < (b.speed_rpm or 0) for b in gen)


def test_step_files_run_none_p12_full() -> None:
    for name in ("step_torque", "step_speed"):
        steps = list(expand(library()[name], Ratings()))
        modes: list[str] = []
        mode = "none"
        for s in steps:
            if isinstance(s, SetDecoupling):
                mode = s.mode
            if isinstance(s, StepResponse):
                modes.append(mode)
        assert modes == ["none", "none", "p12", "p12", "full", "full"]
        kind = {"step_torque": "torque", "step_speed": "speed"}[name]
        assert {s.kind for s in steps if isinstance(s, StepResponse)} == {kind}


def test_temperature_rise_holds_1500_rpm_25_nm() -> None:
    steps = list(expand(library()["temperature_rise"], Ratings()))
    (begin,) = [s for s in steps if isinstance(s, BeginPoint)]
    assert (begin.kind, begin.speed_rpm, begin.torque_nm) == ("thermal", 1500.0, 25.0)
    (hold,) = [s for s in steps if isinstance(s, ThermalHold)]
    assert hold.criteria.max_gradient_k_per_h == 2.0 and hold.criteria.interval_s == 900.0


def test_channel_names_match_the_bench_port() -> None:
    assert CHANNELS == port.CHANNELS


def test_documents_round_trip_through_json() -> None:
    """The service stores ``model_dump(mode="json")`` with each run and parses it again."""
    import json

    from sequences import parse_sequence

    for seq in library().values():
        for exclude_none in (False, True):
            doc = json.loads(json.dumps(seq.model_dump(mode="json", exclude_none=exclude_none)))
            again = parse_sequence(doc)
            assert again == seq
            assert list(expand(again, Ratings())) == list(expand(seq, Ratings()))


def test_the_examples_in_the_language_reference_are_valid() -> None:
    import re
    from pathlib import Path

    from sequences import load_sequence

    doc = Path(__file__).parents[2] / "docs" / "sequences.md"
    blocks = re.findall(r"```yaml\n(.*?)```", doc.read_text(), flags=re.S)
    assert len(blocks) >= 4
    for block in blocks:
        text = block if block.startswith("name:") else f"name: doc\nversion: 1\nsteps:\n{block}"
        validate(load_sequence(text), Ratings())
