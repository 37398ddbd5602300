"""The strict scenario loader: the library loads, bad inputs name the file and the field."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from testbed.datatypes import Manoeuvre
from testbed.errors import InputError
from testbed.scenario import (
    Backend,
    Mode,
    Scenario,
    load_scenario,
    scenario_from_mapping,
)

REPO = Path(__file__).resolve().parents[1]
LIBRARY_SCENARIOS = sorted((REPO / "scenarios" / "library").glob("*.yaml"))

BASE = """\
name: t
network: {library: four_way_signalised}
ego: {entry: south, manoeuvre: left}
"""


def write(tmp_path: Path, text: str, name: str = "scenario.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def load_error(path: Path) -> InputError:
    with pytest.raises(InputError) as exc:
        load_scenario(path)
    return exc.value


def assert_names(err: InputError, path: Path, field: str) -> None:
    """The message names the file and the field (and only one message)."""
    text = str(err)
    assert err.source == str(path)
    assert text.startswith(f"{path}: ")
    assert field in text, text
    assert "\n" not in text.strip()


# -- the library -----------------------------------------------------------------------------

def test_library_is_not_empty() -> None:
    assert LIBRARY_SCENARIOS


@pytest.mark.parametrize("path", LIBRARY_SCENARIOS, ids=[p.stem for p in LIBRARY_SCENARIOS])
def test_library_scenario_loads(path: Path) -> None:
    sc = load_scenario(path)
    assert isinstance(sc, Scenario)
    assert sc.name
    assert sc.source == str(path)
    assert sc.base_dir == path.parent
    assert (sc.network.library is None) != (sc.network.file is None)
    assert sc.duration_s > 0
    assert 0.01 <= sc.step_s <= 0.5


def test_minimal_scenario_defaults(tmp_path: Path) -> None:
    sc = load_scenario(write(tmp_path, BASE))
    assert sc.name == "t"
    assert sc.ego.manoeuvre == Manoeuvre.LEFT
    assert sc.ego.exit is None
    assert sc.duration_s == 90.0
    assert sc.step_s == 0.1
    assert sc.seed == 0
    assert sc.backend == Backend.SUMO
    assert sc.assistance.mode == Mode.DRIVER_ONLY
    assert sc.driver.profile == "attentive"
    assert sc.network_file() is None


def test_user_network_file_resolves_against_scenario_dir(tmp_path: Path) -> None:
    path = write(tmp_path, "name: t\nnetwork: {file: nets/x.net.xml}\n"
                           "ego: {entry: a, exit: b}\n")
    sc = load_scenario(path)
    assert sc.network_file() == (tmp_path / "nets" / "x.net.xml").resolve()


def test_int_accepted_for_float_and_nested_values(tmp_path: Path) -> None:
    sc = load_scenario(write(tmp_path, BASE + "duration_s: 30\ntraffic:\n"
                             "  flows: [{entry: north, exit: south, vehs_per_hour: 120}]\n"
                             "  warmup_s: [1, 2]\n"))
    assert sc.duration_s == 30.0
    assert sc.traffic.flows[0].vehs_per_hour == 120.0
    assert sc.traffic.warmup_s == (1.0, 2.0)


# -- bad inputs ------------------------------------------------------------------------------

BAD: list[tuple[str, str, str]] = [
    # (id, YAML appended to BASE or a whole document, field the message must name)
    ("unknown_top_level_key", BASE + "colour: red\n", "colour"),
    ("unknown_nested_key", BASE + "traffic:\n  flows:\n"
     "    - {entry: north, exit: south, vehs_per_hour: 10, foo: 1}\n",
     "traffic.flows[0].foo"),
    ("unknown_key_in_ego", "name: t\nnetwork: {library: four_way_signalised}\n"
     "ego: {entry: south, manoeuvre: left, speed: 3}\n", "ego.speed"),
    ("wrong_type_string_for_number", BASE + "duration_s: abc\n", "duration_s"),
    ("negative_duration", BASE + "duration_s: -5\n", "duration_s"),
    ("zero_duration", BASE + "duration_s: 0\n", "duration_s"),
    ("nan_duration", BASE + "duration_s: .nan\n", "duration_s"),
    ("infinite_duration", BASE + "duration_s: .inf\n", "duration_s"),
    ("negative_density", BASE + "traffic: {density: -1}\n", "density"),
    ("negative_vph", BASE + "traffic: {approach_vph: -10}\n", "approach_vph"),
    ("negative_flow", BASE + "traffic:\n  flows: [{entry: north, exit: south, "
     "vehs_per_hour: -1}]\n", "vehs_per_hour"),
    ("ego_without_exit_or_manoeuvre", "name: t\nnetwork: {library: four_way_signalised}\n"
     "ego: {entry: south}\n", "ego"),
    ("ego_bad_manoeuvre", "name: t\nnetwork: {library: four_way_signalised}\n"
     "ego: {entry: south, manoeuvre: sideways}\n", "ego.manoeuvre"),
    ("ego_negative_speed", "name: t\nnetwork: {library: four_way_signalised}\n"
     "ego: {entry: south, manoeuvre: left, initial_speed_mps: -1}\n", "initial_speed_mps"),
    ("network_both_library_and_file", "name: t\n"
     "network: {library: four_way_signalised, file: x.net.xml}\n"
     "ego: {entry: south, manoeuvre: left}\n", "network"),
    ("network_neither", "name: t\nnetwork: {}\nego: {entry: south, manoeuvre: left}\n",
     "network"),
    ("vehicle_mix_unknown_kind", BASE + "traffic: {vehicle_mix: {bus: 1.0}}\n", "bus"),
    ("vehicle_mix_all_zero", BASE + "traffic: {vehicle_mix: {passenger: 0}}\n",
     "vehicle_mix"),
    ("bool_for_number", BASE + "duration_s: true\n", "duration_s"),
    ("bool_for_nested_number", BASE + "traffic: {approach_vph: false}\n",
     "traffic.approach_vph"),
    ("bool_for_seed", BASE + "seed: true\n", "seed"),
    ("float_for_seed", BASE + "seed: 1.5\n", "seed"),
    ("negative_seed", BASE + "seed: -3\n", "seed"),
    ("string_for_number_in_driver_params", BASE + "driver: {params: {reaction_time_s: x}}\n",
     "driver.params.reaction_time_s"),
    ("step_too_large", BASE + "step_s: 2\n", "step_s"),
    ("warmup_reversed", BASE + "traffic: {warmup_s: [5, 1]}\n", "warmup_s"),
    ("warmup_three_values", BASE + "traffic: {warmup_s: [1, 2, 3]}\n", "traffic.warmup_s"),
    ("turn_split_all_zero", BASE + "traffic: {turn_split: {left: 0, straight: 0, right: 0}}\n",
     "turn_split"),
    ("unknown_fault_kind", BASE + "faults: [{kind: meteor, onset_s: 1, duration_s: 1}]\n",
     "faults[0].kind"),
    ("unknown_backend", BASE + "backend: carla\n", "backend"),
    ("unknown_mode", BASE + "assistance: {mode: autopilot}\n", "assistance.mode"),
    ("unknown_weather", BASE + "weather: {condition: hail}\n", "weather.condition"),
    ("name_not_a_string", "name: 5\nnetwork: {library: four_way_signalised}\n"
     "ego: {entry: south, manoeuvre: left}\n", "name"),
    ("missing_name", "network: {library: four_way_signalised}\n"
     "ego: {entry: south, manoeuvre: left}\n", "name"),
    ("missing_ego", "name: t\nnetwork: {library: four_way_signalised}\n", "ego"),
    ("source_is_not_a_key", BASE + "source: elsewhere.yaml\n", "source"),
    ("list_for_mapping", BASE + "traffic: [1, 2]\n", "traffic"),
]


@pytest.mark.parametrize(("text", "field"), [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_input_names_file_and_field(tmp_path: Path, text: str, field: str) -> None:
    path = write(tmp_path, text)
    err = load_error(path)
    assert_names(err, path, field)


@pytest.mark.parametrize(("text", "field"), [
    (BASE + "colour: red\n", "colour"),
    (BASE + "traffic:\n  flows:\n    - {entry: north, exit: south, vehs_per_hour: 10, "
     "foo: 1}\n", "traffic.flows[0].foo"),
    (BASE + "duration_s: abc\n", "duration_s"),
    (BASE + "traffic: {approach_vph: false}\n", "traffic.approach_vph"),
    (BASE + "driver: {params: {reaction_time_s: x}}\n", "driver.params.reaction_time_s"),
])
def test_error_field_attribute_is_the_dotted_path(tmp_path: Path, text: str,
                                                  field: str) -> None:
    err = load_error(write(tmp_path, text))
    assert err.field == field
    assert str(err) == f"{err.source}: {field}: {err.message}"


def test_unknown_key_reported_as_unknown(tmp_path: Path) -> None:
    err = load_error(write(tmp_path, BASE + "duraton_s: 30\n"))
    assert err.field == "duraton_s"
    assert err.message == "unknown key"


def test_wrong_type_reports_the_value(tmp_path: Path) -> None:
    err = load_error(write(tmp_path, BASE + "duration_s: abc\n"))
    assert "'abc'" in err.message


def test_unknown_key_reported_before_missing_one(tmp_path: Path) -> None:
    # a misspelt required key: the unknown spelling explains the missing one
    err = load_error(write(tmp_path, "nmae: t\nnetwork: {library: four_way_signalised}\n"
                                     "ego: {entry: south, manoeuvre: left}\n"))
    assert err.field == "nmae"
    assert err.message == "unknown key"


@pytest.mark.parametrize("text", ["- a\n- b\n", "just a string\n", "42\n", "", "~\n"],
                         ids=["list", "string", "number", "empty", "null"])
def test_non_mapping_yaml(tmp_path: Path, text: str) -> None:
    path = write(tmp_path, text)
    err = load_error(path)
    assert err.source == str(path)
    assert "mapping" in err.message


@pytest.mark.parametrize("text", [
    "name: t\nnetwork: {library: four_way_signalised\n",   # unclosed flow mapping
    "name: t\n  bad indent: [\n",
    "name: 't\n",                                         # unclosed quote
    "a: b: c\n",
    "\tname: t\n",                                        # tab indentation
])
def test_invalid_yaml_syntax(tmp_path: Path, text: str) -> None:
    path = write(tmp_path, text)
    err = load_error(path)
    assert err.source == str(path)
    assert "not valid YAML" in err.message
    assert str(err).startswith(f"{path}: ")


def test_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "latin1.yaml"
    path.write_bytes(BASE.encode() + "description: caf\xe9\n".encode("latin-1"))
    err = load_error(path)
    assert err.source == str(path)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.yaml"
    err = load_error(path)
    assert err.source == str(path)
    assert "not found" in err.message


def test_directory_is_not_a_scenario_file(tmp_path: Path) -> None:
    err = load_error(tmp_path)
    assert "not found" in err.message


@pytest.mark.parametrize("tag", [
    "!!python/object/apply:os.system [\"touch {marker}\"]",
    "!!python/object/apply:subprocess.call [[\"touch\", \"{marker}\"]]",
    "!!python/object/new:os.system [\"touch {marker}\"]",
    "!!python/name:os.system",
])
def test_python_object_tags_are_refused_and_not_executed(tmp_path: Path, tag: str) -> None:
    marker = tmp_path / "pwned"
    path = write(tmp_path, BASE + "description: " + tag.format(marker=marker) + "\n")
    err = load_error(path)
    assert not marker.exists()
    assert err.source == str(path)
    assert "not valid YAML" in err.message
    # and the same tag at the top level
    path = write(tmp_path, tag.format(marker=marker) + "\n", "top.yaml")
    load_error(path)
    assert not marker.exists()


def test_mapping_api_validates_the_same_way() -> None:
    raw: dict[str, Any] = yaml.safe_load(BASE)
    assert scenario_from_mapping(raw, "x.yaml").source == "x.yaml"
    with pytest.raises(InputError) as exc:
        scenario_from_mapping({**raw, "extra": 1}, "x.yaml")
    assert str(exc.value) == "x.yaml: extra: unknown key"
    with pytest.raises(InputError):
        scenario_from_mapping(["not", "a", "mapping"], "x.yaml")


def test_scenario_is_frozen(tmp_path: Path) -> None:
    sc = load_scenario(write(tmp_path, BASE))
    with pytest.raises(AttributeError):
        sc.duration_s = 5.0  # type: ignore[misc]


# -- regressions of defects found and fixed ----

def test_infinite_warmup_is_rejected(tmp_path: Path) -> None:
    path = write(tmp_path, BASE + "traffic: {warmup_s: [0, .inf]}\n")
    assert_names(load_error(path), path, "warmup_s")


@pytest.mark.parametrize(("text", "field"), [
    (BASE + "duration_s: -5\n", "duration_s"),
    (BASE + "traffic: {density: -1}\n", "traffic.density"),
], ids=["duration_s", "traffic.density"])
def test_value_error_field_attribute_is_the_dotted_path(tmp_path: Path, text: str,
                                                        field: str) -> None:
    assert load_error(write(tmp_path, text)).field == field


def test_unsupported_yaml_value_names_the_field(tmp_path: Path) -> None:
    path = write(tmp_path, BASE + "description: 2024-05-01\n")
    assert_names(load_error(path), path, "description")


def test_readme_scenario_example_is_valid() -> None:
    # the documented example must stay a valid scenario file
    readme = (REPO / "README.md").read_text()
    after = readme.split("Scenario files are YAML", 1)[1]
    block = after.split("```yaml\n", 1)[1].split("```", 1)[0]
    from testbed.scenario import scenario_from_mapping

    sc = scenario_from_mapping(yaml.safe_load(block), "README.md")
    assert sc.faults
    assert sc.sensors.gnss.cep_m == 1.5
