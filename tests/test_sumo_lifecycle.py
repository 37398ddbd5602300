"""SumoWorld start/close lifecycle. libsumo runs one simulation per process, so every
check runs in a fresh ``python -c`` process of its own and reports through its exit
status (an assertion in the script fails it)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "scenarios" / "library" / "four_way_signalised.yaml"

PRELUDE = """\
import sys
from dataclasses import replace
from pathlib import Path

import libsumo
import numpy as np

import testbed.sim.sumo as sumo_mod
from testbed.datatypes import AppliedControl
from testbed.errors import SimulationAlreadyRunning, SimulationError
from testbed.loop.setup import prepare
from testbed.sim.sumo import SumoWorld

setup = prepare(sys.argv[1], cache_dir=Path(sys.argv[2]))
TMP = Path(sys.argv[3])
COAST = AppliedControl(0.0, 0.0)


def make(network=None, seed=0):
    return SumoWorld(setup.scenario, network or setup.network, setup.route, setup.net,
                     seed, np.random.default_rng(0))


def fails(exc_type, fn):
    try:
        fn()
    except exc_type as exc:
        return exc
    raise AssertionError(f"{fn} did not raise {exc_type.__name__}")

"""


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("testbed-cache")


def run_script(body: str, cache_dir: Path, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    code = PRELUDE + textwrap.dedent(body) + "\nprint('SCRIPT-OK')\n"
    proc = subprocess.run([sys.executable, "-c", code, str(SCENARIO), str(cache_dir),
                           str(tmp_path)], cwd=REPO, capture_output=True, text=True,
                          timeout=300, check=False,
                          env=dict(os.environ, TESTBED_CACHE=str(cache_dir)))
    return proc


def assert_ok(proc: subprocess.CompletedProcess[str]) -> None:
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "SCRIPT-OK" in proc.stdout


def test_second_start_refused_then_restart_after_close(cache_dir: Path,
                                                        tmp_path: Path) -> None:
    assert_ok(run_script("""
        w1 = make()
        s = w1.reset()
        assert s.time_s == 0.0
        w2 = make()
        err = fails(SimulationAlreadyRunning, w2.reset)
        assert "already running" in str(err)
        assert isinstance(err, SimulationError)
        # the first simulation is untouched by the refused start
        assert w1.step(COAST).time_s == 0.1
        assert sumo_mod._active is w1
        w1.close()
        w1.close()  # twice is fine
        assert sumo_mod._active is None
        w3 = make(seed=1)
        assert w3.reset().time_s == 0.0
        assert w3.step(COAST).time_s == 0.1
        w3.close()
        w3.close()
    """, cache_dir, tmp_path))


def test_same_world_can_reset_again(cache_dir: Path, tmp_path: Path) -> None:
    assert_ok(run_script("""
        w = make()
        w.reset()
        for _ in range(5):
            w.step(COAST)
        s = w.reset()  # closes and restarts its own simulation
        assert s.time_s == 0.0
        assert w.step(COAST).time_s == 0.1
        w.close()
    """, cache_dir, tmp_path))


def test_context_manager_closes(cache_dir: Path, tmp_path: Path) -> None:
    assert_ok(run_script("""
        with make() as w:
            w.reset()
            w.step(COAST)
        assert sumo_mod._active is None
        fails(SimulationError, lambda: w.step(COAST))
        w2 = make()
        w2.reset()
        w2.close()
    """, cache_dir, tmp_path))


def test_step_and_ego_before_reset_and_after_close(cache_dir: Path, tmp_path: Path) -> None:
    assert_ok(run_script("""
        w = make()
        w.close()  # closing a world that never started is fine
        fails(SimulationError, lambda: w.step(COAST))
        fails(SimulationError, lambda: w.ego)
        w.reset()
        w.close()
        fails(SimulationError, lambda: w.step(COAST))
        make().reset()
    """, cache_dir, tmp_path))


def test_failed_start_bad_net_then_next_start_works(cache_dir: Path, tmp_path: Path) -> None:
    # a well-formed <net> that passes validate_net_file but that SUMO rejects together
    # with the routes (the ego's edges are not in it)
    assert_ok(run_script("""
        bad = TMP / "other.net.xml"
        bad.write_text(
            '<net version="1.20"><edge id="x" from="a" to="b"><lane id="x_0" index="0" '
            'speed="10" length="10" shape="0,0 10,0"/></edge>'
            '<junction id="a" type="dead_end" x="0" y="0" incLanes="" intLanes="" '
            'shape="0,0"/><junction id="b" type="dead_end" x="10" y="0" incLanes="x_0" '
            'intLanes="" shape="10,0"/></net>')
        w = make(replace(setup.network, net_file=bad))
        err = fails(SimulationError, w.reset)
        assert not isinstance(err, SimulationAlreadyRunning)
        assert "failed to start" in str(err)
        assert sumo_mod._active is None
        w.close()
        w.close()
        ok = make()
        assert ok.reset().time_s == 0.0
        ok.step(COAST)
        ok.close()
    """, cache_dir, tmp_path))


def test_failed_start_invalid_option_then_next_start_works(cache_dir: Path,
                                                           tmp_path: Path) -> None:
    assert_ok(run_script("""
        real_start = libsumo.start

        def start_with_bad_option(args, *a, **k):
            return real_start([*args, "--no-such-option", "1"], *a, **k)

        sumo_mod.libsumo.start = start_with_bad_option
        w = make()
        fails(SimulationError, w.reset)
        fails(SimulationError, w.reset)  # and again: still a clean failure
        sumo_mod.libsumo.start = real_start
        assert sumo_mod._active is None
        ok = make()
        assert ok.reset().time_s == 0.0
        ok.step(COAST)
        ok.close()
        # the failed world itself can start once the option is gone
        assert w.reset().time_s == 0.0
        w.close()
    """, cache_dir, tmp_path))


def test_temp_folder_removed_on_close_and_on_failed_start(cache_dir: Path,
                                                          tmp_path: Path) -> None:
    assert_ok(run_script("""
        w = make()
        w.reset()
        folder = Path(w._tmp.name)
        assert (folder / "routes.rou.xml").is_file()
        w.close()
        assert not folder.exists()
        real_start = libsumo.start
        seen = []

        def spy(args, *a, **k):
            seen.append(Path(args[args.index("-r") + 1]).parent)
            return real_start([*args, "--no-such-option", "1"], *a, **k)

        sumo_mod.libsumo.start = spy
        fails(SimulationError, make().reset)
        assert seen and not seen[0].exists()
    """, cache_dir, tmp_path))


# -- regressions of defects found and fixed ----

def test_closing_a_refused_world_leaves_the_running_one_alone(cache_dir: Path,
                                                               tmp_path: Path) -> None:
    assert_ok(run_script("""
        w1 = make()
        w1.reset()
        w2 = make()
        fails(SimulationAlreadyRunning, w2.reset)
        w2.close()
        assert w1.step(COAST).time_s == 0.1
        w1.close()
    """, cache_dir, tmp_path))


def test_run_episode_refused_while_a_world_runs(cache_dir: Path, tmp_path: Path) -> None:
    assert_ok(run_script("""
        from testbed.loop.episode import run_episode

        w1 = make()
        w1.reset()
        fails(SimulationAlreadyRunning, lambda: run_episode(setup))
        assert w1.step(COAST).time_s == 0.1
        w1.close()
    """, cache_dir, tmp_path))


def test_failed_start_message_carries_sumo_reason(cache_dir: Path, tmp_path: Path) -> None:
    assert_ok(run_script("""
        real_start = libsumo.start
        sumo_mod.libsumo.start = lambda args, *a, **k: real_start(
            [*args, "--no-such-option", "1"], *a, **k)
        err = fails(SimulationError, make().reset)
        assert "no-such-option" in str(err), str(err)
    """, cache_dir, tmp_path))
