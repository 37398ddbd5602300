"""Episode outputs: summary.json, timing.json, trace.csv and trajectory.png, published
atomically.

summary.json is deterministic (bit-identical for the same scenario and seed); every
wall-clock figure (stage times, MPC solve times) goes to timing.json instead.

Everything is written into a hidden staging folder beside ``--out`` and moved into place
only when complete, so an interrupted run never leaves a half-written result that looks
finished.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
from matplotlib.collections import LineCollection
from matplotlib.patches import Polygon as PatchPolygon

from testbed.loop.episode import EpisodeResult
from testbed.loop.setup import EpisodeSetup
from testbed.sim.geometry import box_corners

TRACE_COLUMNS = ("time_s", "x_m", "y_m", "heading_rad", "speed_mps", "yaw_rate_radps",
                 "accel_long_mps2", "accel_lat_mps2", "road_wheel_angle_rad",
                 "steering_wheel_angle_rad", "gas", "brake", "cmd_road_wheel_angle_rad",
                 "cmd_accel_mps2", "ttc_s", "n_others", "s_m", "lateral_m", "eyes_on_road")


def trace_csv(result: EpisodeResult) -> str:
    """The state trace as CSV text; floats in repr form so it is bit-exact."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(TRACE_COLUMNS)
    for t in result.ticks:
        e, d, c = t.ego, t.driver, t.control
        w.writerow([repr(float(v)) for v in (
            t.time_s, e.x_m, e.y_m, e.heading_rad, e.speed_mps, e.yaw_rate_radps,
            e.accel_long_mps2, e.accel_lat_mps2, e.road_wheel_angle_rad,
            d.steering_wheel_angle_rad, d.gas, d.brake, c.road_wheel_angle_rad, c.accel_mps2,
            t.ttc_s)] + [str(t.n_others)] + [repr(float(t.extras[k])) for k in (
                "s_m", "lateral_m", "eyes_on_road")])
    return buf.getvalue()


def plot_trajectory(setup: EpisodeSetup, result: EpisodeResult, path: Path) -> None:
    """Top-down map: road surface, other road users' tracks, the ego's path by speed."""
    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    area = setup.route.drivable.context  # type: ignore[attr-defined]
    geoms = getattr(area, "geoms", [area])
    for g in geoms:
        ax.add_patch(PatchPolygon(list(g.exterior.coords), closed=True, fc="#d9d9d9",
                                  ec="#9a9a9a", lw=0.6, zorder=0))
        for hole in g.interiors:
            ax.add_patch(PatchPolygon(list(hole.coords), closed=True, fc="white",
                                      ec="#9a9a9a", lw=0.6, zorder=0))
    # Lane centre lines: SUMO's network only (highway-env's are in the road surface).
    for lane in setup.net.getEdges(withInternal=False) if setup.net is not None else ():
        for ln in lane.getLanes():
            xs, ys = zip(*ln.getShape(), strict=True)
            ax.plot(xs, ys, color="white", lw=0.5, ls=(0, (4, 4)), zorder=1)
    for track in result.others_trace.values():
        if len(track) >= 2:
            xs, ys = zip(*track, strict=True)
            ax.plot(xs, ys, color="#4c72b0", lw=0.6, alpha=0.45, zorder=2)
    rp = setup.route.path.points
    ax.plot(rp[:, 0], rp[:, 1], color="k", lw=0.8, ls="--", zorder=3, label="ego route")
    if result.ticks:
        xy = [(t.ego.x_m, t.ego.y_m) for t in result.ticks]
        speeds = [t.ego.speed_mps for t in result.ticks]
        segs = [[xy[i], xy[i + 1]] for i in range(len(xy) - 1)]
        lc = LineCollection(segs, array=speeds[:-1], cmap="plasma", lw=2.5, zorder=4)
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, shrink=0.7, label="ego speed [m/s]")
    fw = result.final_world
    if fw is not None:
        o = fw.others
        for j in range(len(o)):
            c = box_corners(o.xy_m[j, 0], o.xy_m[j, 1], o.heading_rad[j], o.length_m[j],
                            o.width_m[j])
            hit = o.ids[j] == result.summary["collision_with"]
            ax.add_patch(PatchPolygon(c, closed=True, fc="#c44e52" if hit else "#4c72b0",
                                      ec="k", lw=0.4, zorder=5))
        e = fw.ego
        ax.add_patch(PatchPolygon(box_corners(e.x_m, e.y_m, e.heading_rad, e.length_m,
                                              e.width_m), closed=True, fc="#f0a30a", ec="k",
                                  lw=0.8, zorder=6, label="ego (final)"))
    s = result.summary
    ttc = s["min_ttc_s"]
    ax.set_title(f"{s['scenario']}  seed {s['seed']}  {s['driver_profile']}\n"
                 f"outcome: {s['outcome']}"
                 + (f" with {s['collision_with']}" if s["collision_with"] else "")
                 + f"   min TTC: {ttc if ttc is not None else '-'} s", fontsize=9)
    # Frame the junction the ego crosses, not the whole network.
    route = setup.route
    if route.crossings:
        first = route.crossings[0]
        cx, cy = route.path.point_at(0.5 * (first.s_stop + first.s_exit))
    else:
        cx, cy = float(rp[:, 0].mean()), float(rp[:, 1].mean())
    half = 90.0
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def timing_record(result: EpisodeResult) -> dict[str, object]:
    """What timing.json holds: the wall-clock cost of the episode (differs run to run).

    ``stage_ms``: mean milliseconds per tick of each stage; ``copilot``: the co-pilot's
    own figures (``mpc``: solves, p50_ms, p99_ms, max_ms, mean_ms).
    """
    ticks = max(int(result.timing.get("ticks", 0.0)), 1)
    stages = {k: round(1e3 * v / ticks, 4) for k, v in sorted(result.timing.items())
              if k not in ("ticks", "reset")}
    return {"ticks": int(result.timing.get("ticks", 0.0)),
            "reset_s": round(result.timing.get("reset", 0.0), 4),
            "stage_ms": stages, **result.copilot_timing}


def write_outputs(setup: EpisodeSetup, result: EpisodeResult, out_dir: Path) -> None:
    """Publish summary.json, timing.json, trace.csv and trajectory.png into ``out_dir``."""
    out_dir = out_dir.resolve()
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.partial-", dir=out_dir.parent))
    try:
        (stage / "summary.json").write_text(json.dumps(result.summary, indent=2) + "\n")
        (stage / "timing.json").write_text(json.dumps(timing_record(result), indent=2) + "\n")
        (stage / "trace.csv").write_text(trace_csv(result))
        plot_trajectory(setup, result, stage / "trajectory.png")
        out_dir.mkdir(exist_ok=True)
        for f in sorted(stage.iterdir()):
            with f.open("rb") as fh:
                os.fsync(fh.fileno())
            os.replace(f, out_dir / f.name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
