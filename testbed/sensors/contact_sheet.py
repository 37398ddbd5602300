"""``testbed renders``: contact sheets of the three cameras for every library intersection
and weather variant, to look at.

For each scenario in ``scenarios/library/`` the closed loop runs driver-only from the
ego's entry (after the scenario's seeded warm-up, so traffic is present) until the ego is
12 m before its first stop line (at most 30 s); that world state is drawn under every
weather preset.
Rows: intersection x weather; columns: left, front, right. Two sheets are written: one at
a legible size (256x192 per camera, without pixel noise to keep the PNG small) and one at
the default size (128x96, the full sensor model), which is what the predictor gets.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from testbed.datatypes import WorldState
from testbed.scenario import LIBRARY_DIR, Weather
from testbed.sensors.camera import CameraConfig
from testbed.sensors.lighting import U8Image
from testbed.sensors.rig import CameraRig
from testbed.sim.mapgeometry import MapGeometry

SCENARIO_DIR = LIBRARY_DIR.parent / "library"
COLUMNS = ("left", "front", "right")


def recorded_states(path: Path, seed: int, ticks: int, until_stop_m: float | None = None
                    ) -> tuple[list[WorldState], MapGeometry]:
    """World states of a driver-only run from the ego's entry, and the map.

    Args:
        ticks: how many ticks at most.
        until_stop_m: stop early once the ego is this close to its first stop line.
    """
    from testbed.drivers import MODELS
    from testbed.loop.setup import prepare
    from testbed.sim.dynamics import DEFAULT_VEHICLE, powertrain

    setup = prepare(path, seed=seed)
    # the episode runner's streams (children 0 and 1 of the seed), so the scene is the
    # one `testbed run` shows at that time
    world_ss, driver_ss = np.random.SeedSequence(setup.seed).spawn(2)
    world_rng, driver_rng = np.random.default_rng(world_ss), np.random.default_rng(driver_ss)
    driver = MODELS.get("human")(setup.driver, setup.route, driver_rng, setup.scenario.step_s)
    stop = setup.route.crossings[0].s_stop
    with setup.make_world(world_rng) as world:
        states = [world.reset()]
        for _ in range(ticks):
            inp = driver.act(states[-1])
            if until_stop_m is not None and stop - driver.s_m <= until_stop_m:
                break
            states.append(world.step(powertrain(inp, states[-1].ego.speed_mps,
                                                DEFAULT_VEHICLE)))
        return states, world.geometry


def scene(path: Path, seed: int, seconds: float, until_stop_m: float | None = None
          ) -> tuple[WorldState, MapGeometry]:
    """The world state ``seconds`` after the ego entered (or when it is ``until_stop_m``
    from its first stop line, if sooner), and the map."""
    from testbed.scenario import load_scenario

    step = load_scenario(path).step_s
    states, geo = recorded_states(path, seed, round(seconds / step), until_stop_m)
    return states[-1], geo


def _label(img: U8Image, text: str) -> None:
    (w, h), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.35, 1)
    cv2.rectangle(img, (0, 0), (w + 6, h + 6), (0, 0, 0), -1)
    cv2.putText(img, text, (3, h + 3), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1,
                cv2.LINE_AA)


def sheet(rows: list[tuple[str, dict[str, U8Image]]], gap: int = 2) -> U8Image:
    """Stack rows of (label, images by camera) into one RGB image, columns left-front-right."""
    lines = []
    for label, imgs in rows:
        h = imgs["front"].shape[0]
        sep = np.full((h, gap, 3), 255, np.uint8)
        parts = [imgs[c] for c in COLUMNS]
        line = np.concatenate([parts[0], sep, parts[1], sep, parts[2]], axis=1)
        _label(line, label)
        lines.append(line)
        lines.append(np.full((gap, line.shape[1], 3), 255, np.uint8))
    return np.concatenate(lines[:-1], axis=0)


def make_contact_sheets(out: Path, seed: int = 0, seconds: float = 30.0,
                        until_stop_m: float = 12.0, scenarios: list[Path] | None = None
                        ) -> list[Path]:
    """Render and write ``contact_sheet_256x192.png`` and ``contact_sheet_128x96.png``
    (one per intersection at each size, then the joint sheets); returns the paths."""
    paths = scenarios or sorted(SCENARIO_DIR.glob("*.yaml"))
    sizes = ((256, 192), (128, 96))
    rows: dict[tuple[int, int], list[tuple[str, dict[str, U8Image]]]] = {s: [] for s in sizes}
    for path in paths:
        state, geo = scene(path, seed, seconds, until_stop_m)
        for w, h in sizes:
            # No pixel noise on the legible sheet: noise makes the PNG several times larger
            # and is shown on the default-size sheet.
            cfg = replace(CameraConfig(), width_px=w, height_px=h,
                          noise_std=0.0 if w > 128 else CameraConfig().noise_std)
            for weather in Weather:
                rig = CameraRig(geo, cfg, weather, np.random.default_rng(seed))
                rows[(w, h)].append((f"{path.stem} / {weather.value}", rig.capture(state, ())))
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for (w, h), r in rows.items():
        p = out / f"contact_sheet_{w}x{h}.png"
        cv2.imwrite(str(p), cv2.cvtColor(sheet(r), cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_PNG_COMPRESSION, 9])
        written.append(p)
    return written
