"""``testbed renders``: contact sheets of the three cameras for every library intersection
and weather variant, to look at.

For each scenario in ``scenarios/library/`` the closed loop runs driver-only from the
ego's entry (after the scenario's seeded warm-up, so traffic is present) until the ego is
12 m before its first stop line (at most 30 s; ``testbed.loop.scene``); that world state
is drawn here under every weather preset.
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
from testbed.scenario import Weather
from testbed.scenario.sensors import CameraConfig
from testbed.sensors.lighting import U8Image
from testbed.sensors.rig import CameraRig
from testbed.sim.mapgeometry import MapGeometry

COLUMNS = ("left", "front", "right")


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


def make_contact_sheets(out: Path, scenes: list[tuple[str, WorldState, MapGeometry]],
                        seed: int = 0) -> list[Path]:
    """Render the ``scenes`` (name, world state, map) and write
    ``contact_sheet_256x192.png`` and ``contact_sheet_128x96.png``; returns the paths."""
    sizes = ((256, 192), (128, 96))
    rows: dict[tuple[int, int], list[tuple[str, dict[str, U8Image]]]] = {s: [] for s in sizes}
    for name, state, geo in scenes:
        for w, h in sizes:
            # No pixel noise on the legible sheet: noise makes the PNG several times larger
            # and is shown on the default-size sheet.
            cfg = replace(CameraConfig(), width_px=w, height_px=h,
                          noise_std=0.0 if w > 128 else CameraConfig().noise_std)
            for weather in Weather:
                rig = CameraRig(geo, cfg, weather, np.random.default_rng(seed))
                rows[(w, h)].append((f"{name} / {weather.value}", rig.capture(state, ())))
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for (w, h), r in rows.items():
        p = out / f"contact_sheet_{w}x{h}.png"
        cv2.imwrite(str(p), cv2.cvtColor(sheet(r), cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_PNG_COMPRESSION, 9])
        written.append(p)
    return written
