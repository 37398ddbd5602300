"""``testbed run --mode assisted``: the co-pilot in the loop, its summary, timing and log."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from testbed.cli import main
from testbed.errors import InputError
from testbed.logs import channel_counts, read_log
from testbed.loop.assist import copilot_config
from testbed.scenario import AssistanceConfig, Mode, load_scenario

REPO = Path(__file__).resolve().parents[1]
SIGNALISED = REPO / "scenarios" / "library" / "four_way_signalised.yaml"
#: Topics written once per tick in every mode, and the co-pilot's decision in assisted.
PER_TICK = ("/ego/pose", "/tf", "/ego/state", "/world/road_users", "/driver/input",
            "/control/applied", "/sensors/can", "/sensors/imu", "/sensors/gnss",
            "/sensors/past_trajectory", "/sensors/faults", "/episode/metrics",
            "/copilot/decision")
COPILOT_KEYS = {"predictor", "interventions", "intervention_s", "intervention_magnitude",
                "warnings", "first_intervention_s", "first_warning_s", "mpc"}


def _distracted(tmp_path: Path, **assistance: object) -> Path:
    raw = yaml.safe_load(SIGNALISED.read_text())
    raw["driver"] = {"profile": "distracted"}
    raw["sensors"] = {"cameras": False}
    raw["network"] = {"library": "four_way_signalised"}
    if assistance:
        raw["assistance"] = assistance
    path = tmp_path / "distracted.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_paired_with_mode_is_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                       ) -> None:
    out = tmp_path / "out"
    rc = main(["run", str(SIGNALISED), "--paired", "--mode", "assisted", "--out", str(out)])
    assert rc == 2
    assert "--paired" in capsys.readouterr().err
    assert not out.exists()


def test_model_needs_assisted_mode_and_an_existing_file(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(["run", str(SIGNALISED), "--model", "m.pt", "--out", str(out)]) == 2
    assert main(["run", str(SIGNALISED), "--mode", "assisted", "--model",
                 str(tmp_path / "missing.pt"), "--out", str(out)]) == 2
    assert not out.exists()


@pytest.mark.parametrize(("key", "value"), [("p_on", 0.0), ("p_on", 1.5),
                                            ("ttc_on_s", -1.0), ("mpc_deadline_s", 0.0),
                                            ("min_confidence", 2.0), ("bogus", 1)])
def test_bad_assistance_settings_name_the_field(tmp_path: Path, key: str, value: object
                                                ) -> None:
    path = _distracted(tmp_path, mode="assisted", **{key: value})
    with pytest.raises(InputError) as err:
        load_scenario(path)
    assert key in str(err.value)
    assert str(path) in str(err.value)


def test_missing_model_in_scenario_is_bad_input(tmp_path: Path) -> None:
    path = _distracted(tmp_path, mode="assisted", model="nowhere.pt")
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2


def test_gate_settings_keep_release_on_the_safe_side() -> None:
    cfg = copilot_config(AssistanceConfig(p_on=0.05, ttc_on_s=3.0), 0.1)
    assert cfg.gate.p_off < cfg.gate.p_on == 0.05
    assert cfg.gate.ttc_off_s > cfg.gate.ttc_on_s == 3.0
    assert cfg.mpc.deadline_s is None  # deterministic by default
    assert copilot_config(AssistanceConfig(mpc_deadline_s=0.05), 0.1).mpc.deadline_s == 0.05
    gate = copilot_config(AssistanceConfig(p_within_ttc_s=1.5, onset_ticks=2), 0.1).gate
    assert (gate.p_within_ttc_s, gate.onset_ticks) == (1.5, 2)
    # The trained predictor has its own gate; the scenario's thresholds override it too.
    from testbed.control.gate import DEFAULT_GATE, MODEL_GATE

    assert MODEL_GATE != DEFAULT_GATE
    assert copilot_config(AssistanceConfig(), 0.1, trained=True).gate == MODEL_GATE
    assert copilot_config(AssistanceConfig(), 0.1).gate == DEFAULT_GATE
    assert copilot_config(AssistanceConfig(p_within_ttc_s=1.5), 0.1,
                          trained=True).gate.p_within_ttc_s == 1.5
    for bad in ({"p_within_ttc_s": 0.0}, {"onset_ticks": 0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            AssistanceConfig(**bad)  # type: ignore[arg-type]


def test_a_model_other_than_the_tuned_one_is_told_its_gate_was_not_tuned(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from testbed.loop.assist import untuned_gate_note
    from testbed.predict.model import TrajectoryModel

    shipped = Path(__file__).parents[1] / "results" / "models" / "default.pt"
    # MODEL_GATE_TUNED_FOR must follow the shipped model: a retrained default.pt needs its
    # gate tuned again (testbed tune-gate), and then the new digest written there
    assert untuned_gate_note(shipped) is None
    other = tmp_path / "retrained.pt"
    TrajectoryModel().save(other)
    note = untuned_gate_note(other)
    assert note is not None
    assert "retrained.pt" in note
    assert "tune-gate" in note
    # the commands that take a model say so on stderr, before anything runs (not
    # tune-gate, which is what tunes one)
    from testbed.cli.common import _model_file

    assert _model_file(str(other)) == str(other.resolve())
    assert "retrained.pt is not the model the co-pilot's gate was tuned for" in \
        capsys.readouterr().err
    _model_file(str(other), gate_note=False)
    _model_file(str(shipped))
    assert capsys.readouterr().err == ""


@pytest.fixture(scope="module")
def assisted_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The same assisted episode twice, each in its own process."""
    root = tmp_path_factory.mktemp("assisted")
    scenario = _distracted(root)
    cache = root / "cache"
    outs = []
    for label, hashseed in (("a", "0"), ("b", "4242")):
        env = dict(os.environ, TESTBED_CACHE=str(cache), MPLBACKEND="Agg",
                   PYTHONHASHSEED=hashseed)
        out = root / label
        proc = subprocess.run([sys.executable, "-m", "testbed.cli", "run", str(scenario),
                               "--seed", "0", "--mode", "assisted", "--out", str(out)],
                              env=env, capture_output=True, text=True, timeout=600,
                              check=False)
        assert proc.returncode == 0, proc.stderr
        outs.append(out)
    return outs[0], outs[1]


@pytest.mark.slow
def test_assisted_summary_has_the_copilot_figures(assisted_runs: tuple[Path, Path]) -> None:
    s = json.loads((assisted_runs[0] / "summary.json").read_text())
    assert s["mode"] == "assisted"
    assert set(s) >= COPILOT_KEYS
    assert s["predictor"] == "odometry-ctrv"
    assert set(s["mpc"]) == {"solves", "iterations", "failures", "fallbacks", "shifted",
                             "soft"}
    assert s["mpc"]["solves"] == round(s["intervention_s"] / s["step_s"])
    assert (s["interventions"] > 0) == (s["intervention_s"] > 0)
    assert "p50_ms" not in json.dumps(s)  # wall clock stays out of the summary
    t = json.loads((assisted_runs[0] / "timing.json").read_text())
    assert set(t["mpc"]) == {"solves", "p50_ms", "p99_ms", "max_ms", "mean_ms", "solve_ms"}
    assert t["mpc"]["solves"] == s["mpc"]["solves"]
    assert t["stage_ms"]["copilot"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["summary.json", "trace.csv", "episode.mcap"])
def test_assisted_is_byte_identical_for_the_same_seed(assisted_runs: tuple[Path, Path],
                                                      name: str) -> None:
    a, b = ((p / name).read_bytes() for p in assisted_runs)
    assert a
    assert a == b


@pytest.mark.slow
def test_assisted_log_has_decisions_every_tick(assisted_runs: tuple[Path, Path]) -> None:
    path = assisted_runs[0] / "episode.mcap"
    summary = read_log(path).summary
    assert summary is not None
    counts = channel_counts(path)
    for topic in PER_TICK:
        assert counts[topic] == summary["ticks"], topic
    assert counts.get("/copilot/intervention", 0) == summary["mpc"]["solves"]
    log = read_log(path, topics=["/copilot/decision", "/copilot/intervention"])
    decisions = log.messages["/copilot/decision"]
    assert {d["action"] for _, d in decisions} <= {"pass", "warn", "intervene"}
    assert all(t == d["time_s"] for t, d in decisions)
    assert {"p_collision", "min_ttc_s", "confidence", "inputs"} <= set(decisions[0][1])
    for _, iv in log.messages.get("/copilot/intervention", []):
        assert iv["magnitude"] >= 0
        assert set(iv["driver"]) == set(iv["applied"]) == {"road_wheel_angle_rad",
                                                           "accel_mps2"}


def test_readme_assistance_example_is_valid() -> None:
    from testbed.scenario import scenario_from_mapping

    readme = (REPO / "README.md").read_text()
    block = readme.split("## Assisted mode", 1)[1].split("```yaml\n", 1)[1].split("```", 1)[0]
    raw = yaml.safe_load(SIGNALISED.read_text())
    raw.update(yaml.safe_load(block))
    sc = scenario_from_mapping(raw, "README.md")
    assert sc.assistance.p_on == 0.9
    assert sc.assistance.mpc_deadline_s is None


@pytest.mark.slow
def test_a_trained_model_file_predicts_for_the_copilot(tmp_path: Path) -> None:
    """The predictor is pluggable: with a model file the co-pilot runs the
    TrajectoryModel (here an untrained one) and the summary says so."""
    from testbed.loop.episode import run_episode
    from testbed.loop.setup import prepare
    from testbed.predict.model import TrajectoryModel

    model = tmp_path / "m.pt"
    TrajectoryModel().save(model)
    raw = yaml.safe_load(_distracted(tmp_path).read_text())
    raw["duration_s"] = 4.0
    path = tmp_path / "short.yaml"
    path.write_text(yaml.safe_dump(raw))
    setup = prepare(path, seed=1, mode=Mode.ASSISTED, model=model)
    s = run_episode(setup).summary
    assert str(s["predictor"]).startswith("model:m.pt:")
    assert s["ticks"] == 40
