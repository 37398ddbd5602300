"""The battery report: ``DIR/report.html``, one self-contained static page.

:func:`write_report` reads what ``testbed battery`` wrote into ``DIR`` (``battery.json``,
``episodes.parquet``, ``kpis.json`` and ``episodes/<key>/``) and writes the page
atomically (temp file, then ``os.replace``). ``testbed report DIR`` calls it.

The page holds, top to bottom: the battery's header (name, source, model, command,
episode and failure counts), the KPI table (overall and per class, 95% Wilson
intervals), the plots (intervention, nuisance and prevented rates per class; risk and
confidence timelines of selected assisted episodes from their ``/copilot/decision``
topic; the MPC solve-time histogram; predicted samples in blue against the true path
in red at a few frames of one assisted episode), a frame-by-frame replay of the worst
episodes (collisions first; the three camera views and a top-down view, with a slider
and a play button), the worst episodes with the command that reruns each, and the
failed episodes with their cause.

Self-contained: every image is a ``data:`` URI (the camera frames are the log's own
JPEG bytes), the CSS and the few lines of JavaScript are inline, nothing is fetched.
Every string that comes from a battery, a scenario or a row is HTML-escaped
(:func:`esc`); the replay's data sits in ``<script type="application/json">`` blocks
with ``<``, ``>`` and ``&`` written as JSON escapes, and the script puts text into the
page only through ``textContent``.

The predictor is reached through ``testbed.predict``'s public API (this module never
imports torch itself): with a model in ``battery.json``, its samples at the chosen
frames; without one, the odometry (CTRV) stand-in's mean and the risk monitor's spread
draws around it, as the caption says.
"""

from __future__ import annotations

import base64
import bisect
import contextlib
import dataclasses
import html
import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from testbed.datatypes import WorldState
from testbed.errors import InputError
from testbed.fileio import write_atomic
from testbed.logs.reader import read_log
from testbed.metrics.rates import is_rate
from testbed.predict.odometry import OdometryPredictor
from testbed.reports import plots
from testbed.reports.topdown import REPLAY_STYLE, TopDown

REPORT_NAME = "report.html"

#: Replay: episodes shown, frames per episode at most, ticks between frames.
REPLAY_EPISODES = 4
REPLAY_FRAMES = 60
REPLAY_STEP = 5
#: Risk and confidence timelines: assisted episodes shown.
TIMELINE_EPISODES = 4
#: Trajectory figure: frames of one assisted episode.
PREDICTION_FRAMES = 4
#: Worst-episodes table: rows shown.
WORST_ROWS = 20
#: The spread draws of the risk monitor around a prediction without samples.
SPREAD_DRAWS = 64

TOPIC_DECISION = "/copilot/decision"
TOPIC_METRICS = "/episode/metrics"
TOPIC_EGO = "/ego/state"
TOPIC_USERS = "/world/road_users"
CAMERAS = ("front", "left", "right")
_CAMERA_TOPICS = tuple(f"/camera/{c}/compressed" for c in CAMERAS)
_SENSOR_TOPICS = ("/sensors/can", "/sensors/imu", "/sensors/gnss",
                  "/sensors/past_trajectory", "/sensors/faults")

#: KPI columns in this order first; any other key of kpis.json follows, rendered generically.
_KPI_ORDER = ("episodes", "failed_episodes", "pair_collision_rate", "collision_prevented_rate",
              "induced_rate", "intervention_rate", "nuisance_no_collision_rate", "warning_rate",
              "collision_rate", "interventions_per_km", "mpc_p99_ms")


def esc(value: object) -> str:
    """HTML-escaped text of any value (quotes too: safe in attributes)."""
    return html.escape("" if value is None else str(value), quote=True)


def data_uri(data: bytes, mime: str) -> str:
    """A ``data:`` URI of ``data``."""
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def _img(data: bytes | None, mime: str, alt: str, cls: str = "") -> str:
    if data is None:
        return f'<p class="none">{esc(alt)}: no data</p>'
    c = f' class="{esc(cls)}"' if cls else ""
    return f'<img{c} src="{data_uri(data, mime)}" alt="{esc(alt)}">'


def _script_json(obj: object) -> str:
    """JSON safe inside a ``<script>`` element (no ``</script>``, no ``<!--``)."""
    return (json.dumps(obj, separators=(",", ":"), allow_nan=False)
            .replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026"))


# -- inputs ---------------------------------------------------------------------------------

@dataclass
class BatteryResults:
    """What a battery folder holds, read back.

    Attributes:
        out_dir: the folder.
        battery: battery.json (``{}`` if absent).
        kpis: kpis.json (``{}`` if absent).
        rows: episodes.parquet, one dict per unit (``overrides`` decoded from JSON).
    """

    out_dir: Path
    battery: dict[str, Any]
    kpis: dict[str, Any]
    rows: list[dict[str, Any]]

    def episode_dir(self, row: dict[str, Any]) -> Path:
        """The unit's folder: ``DIR/episodes/<key>``, else the row's ``out_dir``."""
        d = self.out_dir / "episodes" / str(row.get("key"))
        if d.is_dir() or not row.get("out_dir"):
            return d
        return Path(str(row["out_dir"]))

    def log_path(self, row: dict[str, Any]) -> Path | None:
        p = self.episode_dir(row) / "episode.mcap"
        return p if p.is_file() else None


def _read_json(path: Path) -> dict[str, Any]:
    if not path.is_file():
        return {}
    try:
        got = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise InputError(str(path), "", f"not readable JSON ({err})") from None
    if not isinstance(got, dict):
        raise InputError(str(path), "", "expected a JSON object")
    return got


def load_results(out_dir: Path) -> BatteryResults:
    """Read a battery folder (``timing.parquet``'s columns, when there, joined into the
    rows by key). Raises InputError when it holds no ``episodes.parquet``."""
    import pyarrow.parquet as pq  # type: ignore[import-untyped]

    out_dir = Path(out_dir)
    table = out_dir / "episodes.parquet"
    if not table.is_file():
        raise InputError(str(out_dir), "", "no episodes.parquet: not a battery output "
                                           "folder (testbed battery ... --out DIR)")
    try:
        rows = pq.read_table(table).to_pylist()
    except Exception as err:  # pyarrow raises several kinds for a damaged file
        raise InputError(str(table), "", f"not a readable parquet file ({err})") from None
    timing = out_dir / "timing.parquet"  # the wall-clock columns, when kept apart
    if timing.is_file():
        try:
            by_key = {t.get("key"): t for t in pq.read_table(timing).to_pylist()}
        except Exception as err:  # as above
            raise InputError(str(timing), "", f"not a readable parquet file ({err})") from None
        for r in rows:
            for k, v in by_key.get(r.get("key"), {}).items():
                r.setdefault(k, v)
    for r in rows:
        ov = r.get("overrides")
        if isinstance(ov, str):
            with contextlib.suppress(ValueError):
                r["overrides"] = json.loads(ov)
    return BatteryResults(out_dir, _read_json(out_dir / "battery.json"),
                          _read_json(out_dir / "kpis.json"), rows)


# -- selection ------------------------------------------------------------------------------

def _finite(v: object) -> float | None:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    return float(v) if math.isfinite(v) else None


def _ttc_key(row: dict[str, Any]) -> float:
    v = _finite(row.get("min_ttc_s"))
    return math.inf if v is None else v


def worst_rows(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Finished units, worst first: collisions, then lowest min TTC (none last), then the
    key (a stable order)."""
    done = [r for r in rows if not r.get("failed")]
    return sorted(done, key=lambda r: (not r.get("collision"), _ttc_key(r),
                                       str(r.get("key"))))


def _assisted_pick(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Assisted units worth a timeline: collisions, then most interventions and warnings,
    then lowest min TTC."""
    a = [r for r in rows if not r.get("failed") and r.get("mode") == "assisted"]
    return sorted(a, key=lambda r: (not r.get("collision"),
                                    -int(r.get("interventions") or 0),
                                    -int(r.get("warnings") or 0), _ttc_key(r),
                                    str(r.get("key"))))


def _title(row: dict[str, Any]) -> str:
    return (f"{row.get('key')}  {row.get('class_name')}  seed {row.get('seed')}  "
            f"{row.get('mode')}: {row.get('outcome')}"
            + (f", min TTC {row['min_ttc_s']:.2f} s" if _finite(row.get("min_ttc_s"))
               is not None else ""))


# -- formatting -----------------------------------------------------------------------------

def _fmt_num(v: object) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return esc(v)
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return esc(v)


def fmt_kpi(v: object) -> str:
    """HTML of one KPI value: a rate as ``value [low–high] k/n``, a number, else JSON."""
    if is_rate(v):
        assert isinstance(v, dict)
        if v.get("value") is None:
            return f'<span class="none">– (n = {esc(v.get("n"))})</span>'
        try:
            val, lo, hi = (100 * float(v[k]) for k in ("value", "low", "high"))
        except (KeyError, TypeError, ValueError):
            return esc(json.dumps(v, sort_keys=True))
        k = v.get("k")
        frac = f" {esc(k)}/{esc(v.get('n'))}" if k is not None else f" n={esc(v.get('n'))}"
        return (f"{val:.1f}% <span class=\"ci\">[{lo:.1f}–{hi:.1f}]</span>"
                f"<span class=\"kn\">{frac}</span>")
    if v is None or isinstance(v, int | float | bool):
        return _fmt_num(v)
    return f'<span class="nested">{_fmt_nested(v)}</span>'


def _fmt_nested(v: object, depth: int = 0) -> str:
    """HTML of a nested value: ``key value`` pairs, numbers rounded, strings escaped."""
    if isinstance(v, dict) and depth < 4:
        if is_rate(v):
            return fmt_kpi(v)
        return "; ".join(f"<b>{esc(k)}</b> {_fmt_nested(x, depth + 1)}" if
                         not isinstance(x, dict) else
                         f"<b>{esc(k)}</b> ({_fmt_nested(x, depth + 1)})"
                         for k, x in sorted(v.items(), key=lambda kv: str(kv[0])))
    if isinstance(v, list | tuple) and depth < 4:
        return "[" + ", ".join(_fmt_nested(x, depth + 1) for x in v) + "]"
    if v is None or isinstance(v, int | float | bool):
        return _fmt_num(v)
    return esc(v if isinstance(v, str) else json.dumps(v, sort_keys=True, default=str))


def _kpi_columns(kpi_sets: Sequence[dict[str, Any]]) -> list[str]:
    keys: set[str] = set()
    for k in kpi_sets:
        keys.update(k)
    return [c for c in _KPI_ORDER if c in keys] + sorted(keys - set(_KPI_ORDER))


def kpi_table(kpis: dict[str, Any]) -> str:
    """The KPI table: one row for ``overall`` and one per class, a column per KPI."""
    overall = kpis.get("overall")
    by_class = kpis.get("by_class") or {}
    rows: list[tuple[str, dict[str, Any]]] = []
    if isinstance(overall, dict):
        rows.append(("overall", overall))
    if isinstance(by_class, dict):
        rows += [(str(n), k) for n, k in sorted(by_class.items()) if isinstance(k, dict)]
    if not rows:
        return '<p class="none">kpis.json: no KPIs.</p>'
    cols = _kpi_columns([k for _n, k in rows])
    head = "".join(f"<th>{esc(c)}</th>" for c in cols)
    body = []
    for name, k in rows:
        cls = ' class="overall"' if name == "overall" and k is overall else ""
        cells = "".join(f"<td>{fmt_kpi(k.get(c))}</td>" for c in cols)
        body.append(f"<tr{cls}><th>{esc(name)}</th>{cells}</tr>")
    table = (f'<div class="scroll"><table class="kpi"><thead><tr><th>class</th>{head}</tr>'
             f'</thead><tbody>{"".join(body)}</tbody></table></div>')
    extra = {k: v for k, v in kpis.items() if k not in ("overall", "by_class")}
    # another breakdown (e.g. by_profile: name to KPIs) gets a table of its own
    groups = {k: v for k, v in extra.items() if isinstance(v, dict) and v
              and all(isinstance(x, dict) and not is_rate(x) for x in v.values())}
    for key, group in sorted(groups.items()):
        g_rows = sorted((str(n), k) for n, k in group.items())
        g_cols = _kpi_columns([k for _n, k in g_rows])
        g_head = "".join(f"<th>{esc(c)}</th>" for c in g_cols)
        g_body = "".join(f"<tr><th>{esc(n)}</th>"
                         + "".join(f"<td>{fmt_kpi(k.get(c))}</td>" for c in g_cols) + "</tr>"
                         for n, k in g_rows)
        table += (f"<h3>{esc(key)}</h3><div class=\"scroll\"><table class=\"kpi\"><thead>"
                  f"<tr><th>{esc(key)}</th>{g_head}</tr></thead><tbody>{g_body}</tbody>"
                  "</table></div>")
    rest = {k: v for k, v in extra.items() if k not in groups}
    if rest:
        items = "".join(f"<tr><th>{esc(k)}</th><td>{fmt_kpi(v)}</td></tr>"
                        for k, v in sorted(rest.items()))
        table += f'<h3>other</h3><table class="kv">{items}</table>'
    return table


# -- figures from the logs ------------------------------------------------------------------

#: What the replay and the trajectory figure read (one read of a log serves both, and the
#: timeline of the same episode).
_FULL_TOPICS = (TOPIC_EGO, TOPIC_USERS, TOPIC_DECISION, TOPIC_METRICS, *_CAMERA_TOPICS,
                *_SENSOR_TOPICS)
_LOGS: dict[Path, tuple[frozenset[str], Any]] = {}


def _read_log(path: Path, topics: Sequence[str]) -> Any:
    """The log at ``path`` with at least ``topics`` decoded; the last read is kept for
    the next section (reading a log, CRCs and decompression, is most of a report's cost)."""
    got = _LOGS.get(path)
    if got is not None and got[0] >= frozenset(topics):
        return got[1]
    want = frozenset(topics)
    log = read_log(path, topics=sorted(want))
    if want >= frozenset(_FULL_TOPICS):  # a full read; bounded: tens of MB each
        if len(_LOGS) >= REPLAY_EPISODES + 2:
            _LOGS.pop(next(iter(_LOGS)))
        _LOGS[path] = (want, log)
    return log


def _timeline(res: BatteryResults, row: dict[str, Any]) -> plots.Timeline | None:
    path = res.log_path(row)
    if path is None:
        return None
    dec = _read_log(path, [TOPIC_DECISION]).messages.get(TOPIC_DECISION, [])
    if not dec:
        return None

    def col(name: str) -> np.ndarray:
        return np.asarray([float(d.get(name) if d.get(name) is not None else math.nan)
                           for _t, d in dec])

    times = np.asarray([t for t, _d in dec])
    collision_s = float(times[-1]) if row.get("collision") else None
    return plots.Timeline(_title(row), times, col("p_collision"), col("p_collision_hold"),
                          col("confidence"), tuple(str(d.get("action")) for _t, d in dec),
                          collision_s)


def _model_path(res: BatteryResults) -> tuple[Path | None, str]:
    """The battery's model file, resolved, and a note (why none when it is None)."""
    m = res.battery.get("model")
    if not m:
        return None, "no model in battery.json"
    p = Path(str(m))
    candidates = [p] if p.is_absolute() else [p, res.out_dir / p]
    src = res.battery.get("source")
    if src and not p.is_absolute():
        candidates.append(Path(str(src)).parent / p)
    for c in candidates:
        if c.is_file():
            return c.resolve(), ""
    return None, f"model file {m} not found"


def _prediction_times(log: Any, row: dict[str, Any], horizon_s: float) -> list[int]:
    """Tick indices of the trajectory figure: ticks where the ego moves (at least 2 m/s,
    so that the paths are more than a dot) with the whole horizon ahead, at least 1 s
    apart, nearest to 3 s, 1.5 s and 0 s before and 1 s after the first intervention;
    without one, spread over the episode."""
    times = [t for t, _e in log.ego]
    dt = times[1] - times[0] if len(times) > 1 else 0.1
    need = round(horizon_s / dt)
    usable = [i for i in range(len(times) - need) if i >= round(1.0 / dt)]
    moving = [i for i in usable if log.ego[i][1].speed_mps >= 2.0] or [
        i for i in usable if log.ego[i][1].speed_mps > 0.3]
    if not moving:
        return []
    first = _finite(row.get("first_intervention_s"))
    if first is not None:
        want = [first - 3.0, first - 1.5, first, first + 1.0]
    else:
        want = [times[moving[round(p)]] for p in
                np.linspace(0, len(moving) - 1, PREDICTION_FRAMES + 2)[1:-1]]
    chosen: list[int] = []
    for w in want:
        free = [i for i in moving if all(abs(times[i] - times[j]) >= 1.0 for j in chosen)]
        if free:
            chosen.append(min(free, key=lambda i: abs(times[i] - w)))
    return sorted(chosen)[:PREDICTION_FRAMES]


def _spread(mean_xy: np.ndarray, error_m: np.ndarray) -> np.ndarray:
    """The risk monitor's fixed spread draws around a mean: per-axis sigma matching the
    estimated L2 error."""
    z = np.random.default_rng(0).standard_normal((SPREAD_DRAWS, 2))
    sigma = error_m / math.sqrt(math.pi / 2.0)
    return np.asarray(mean_xy[None] + z[:, None, :] * sigma[None, :, None])


def _prediction_figure(res: BatteryResults, row: dict[str, Any]) -> tuple[bytes | None, str]:
    """The trajectory figure of one assisted episode and its caption."""
    path = res.log_path(row)
    if path is None:
        return None, "no log"
    model_path, why = _model_path(res)
    log = _read_log(path, _FULL_TOPICS)
    if not log.ego or not log.can:
        return None, "the log has no ego or sensor topics"
    frames = log.sensor_frames(images=False)
    if model_path is not None:
        # lazy: torch loads only when the battery has a trained model
        from testbed.predict.model import TrajectoryModel

        model = TrajectoryModel.load(model_path).reseed(int(row.get("seed") or 0))
        horizon = float(model.spec.horizons_s[-1])
        caption = (f"Predicted samples (blue, {model.spec.samples} per frame, from the trained "
                   f"model {esc(model_path.name)}; dashed: the arbiter's chosen mean) and the "
                   "true path (red) over the prediction horizon; grey: the last seconds "
                   "driven and the other road users at the frame's time.")
    else:
        model, odo = None, OdometryPredictor()
        horizon = float(odo.horizons_s[-1])
        caption = ("No trained model in this battery (" + esc(why) + "): the co-pilot ran the "
                   "odometry (CTRV) stand-in, so the blue lines are its prediction: its mean "
                   "(dashed) and the risk monitor's 64 spread draws around it (its estimated "
                   "error), not samples of a learned distribution. Red: the true path over "
                   "the horizon; grey: the last seconds driven and the other road users.")
    users = {t: u for t, u in log.road_users}
    cams = {topic: {f.time_s: f for f in log.images.get(topic, [])} for topic in _CAMERA_TOPICS}
    times = [t for t, _e in log.ego]
    dt = times[1] - times[0] if len(times) > 1 else 0.1
    panels = []
    for i in _prediction_times(log, row, horizon):
        t, ego = log.ego[i]
        frame = frames[i] if i < len(frames) and frames[i].time_s == t else None
        if frame is None:
            continue
        if model is not None:
            imgs = {c: cams[topic][t].decode() for c, topic in zip(CAMERAS, _CAMERA_TOPICS,
                                                                     strict=True)
                    if t in cams[topic]}
            frame = dataclasses.replace(frame, images=imgs or None)
            pred = model.predict(frame)
        else:
            world = WorldState(t, ego, users[t]) if t in users else None
            if world is None:
                continue
            pred = odo.predict(world, frame)
        samples = pred.samples_xy if len(pred.samples_xy) else _spread(pred.best_xy,
                                                                       pred.best_error_m)
        n_fut = round(horizon / dt)
        true = np.asarray([[e.x_m, e.y_m] for _t, e in log.ego[i:i + n_fut + 1]])
        past = np.asarray([[e.x_m, e.y_m] for _t, e in log.ego[max(0, i - round(3 / dt)):i + 1]])
        panels.append(plots.PredictionPanel(
            t, ego, past, true, plots.ego_to_map(ego, np.asarray(samples)),
            plots.ego_to_map(ego, np.asarray(pred.best_xy)), users.get(t)))
    return plots.prediction_panels(panels, _title(row)), caption


# -- replay ---------------------------------------------------------------------------------

def _split_track(xy: np.ndarray) -> np.ndarray:
    """A road user's positions, cut where it jumped (a removed id that came back)."""
    if len(xy) < 2:
        return xy
    jump = np.flatnonzero(np.hypot(*np.diff(xy, axis=0).T) > 10.0)
    return xy[: jump[0] + 1] if len(jump) else xy


def _replay_window(n: int, critical: int) -> list[int]:
    """Tick indices of the replay: every REPLAY_STEP-th tick through the critical tick
    (a collision's last tick, else the tick of the lowest TTC), at most REPLAY_FRAMES,
    about three quarters of them before it."""
    before = (3 * REPLAY_FRAMES) // 4
    idx = [critical + j * REPLAY_STEP for j in range(-before, REPLAY_FRAMES - before)]
    idx = [i for i in idx if 0 <= i < n]
    while len(idx) < REPLAY_FRAMES and idx and idx[0] - REPLAY_STEP >= 0:
        idx.insert(0, idx[0] - REPLAY_STEP)
    while len(idx) < REPLAY_FRAMES and idx and idx[-1] + REPLAY_STEP < n:
        idx.append(idx[-1] + REPLAY_STEP)
    return idx


def _latest(frames: list[Any], times: list[float], t: float) -> Any:
    k = bisect.bisect_right(times, t + 1e-9) - 1
    return frames[k] if k >= 0 else None


def _replay(res: BatteryResults, row: dict[str, Any], index: int) -> str | None:
    """One episode's replay block: HTML and its frames as a JSON script element."""
    path = res.log_path(row)
    if path is None:
        return None
    log = _read_log(path, _FULL_TOPICS)
    if not log.ego:
        return None
    ego_t = [t for t, _e in log.ego]
    users = {t: u for t, u in log.road_users}
    metrics = {t: m for t, m in log.messages.get(TOPIC_METRICS, [])}
    decisions = {t: d for t, d in log.messages.get(TOPIC_DECISION, [])}
    ttc = [(_finite(metrics.get(t, {}).get("ttc_s")), i) for i, t in enumerate(ego_t)]
    finite = [(v, i) for v, i in ttc if v is not None]
    n = len(ego_t)
    critical = n - 1 if row.get("collision") or not finite else min(finite)[1]
    cams = {c: log.images.get(topic, []) for c, topic in zip(CAMERAS, _CAMERA_TOPICS,
                                                              strict=True)}
    cam_t = {c: [f.time_s for f in fr] for c, fr in cams.items()}
    path_xy = np.asarray([[e.x_m, e.y_m] for _t, e in log.ego])
    by_id: dict[str, list[np.ndarray]] = {}
    for _t, u in log.road_users:
        for j, uid in enumerate(u.ids):
            by_id.setdefault(uid, []).append(u.xy_m[j])
    top = TopDown(REPLAY_STYLE,
                  tracks=[path_xy] + [_split_track(np.asarray(v)) for v in by_id.values()])
    frames = []
    window = _replay_window(n, critical)
    for i in window:
        t, ego = log.ego[i]
        collided = bool(row.get("collision")) and i == n - 1
        f: dict[str, Any] = {"top": data_uri(top.jpeg(ego, users.get(t), path_xy[:i + 1],
                                                      collided=collided), "image/jpeg")}
        for c in CAMERAS:
            fr = _latest(cams[c], cam_t[c], t)
            f[c] = data_uri(fr.jpeg, "image/jpeg") if fr is not None else None
        ttc_s = _finite(metrics.get(t, {}).get("ttc_s"))
        act = decisions.get(t, {}).get("action")
        f["label"] = (f"t = {t:.1f} s   speed {ego.speed_mps:.1f} m/s   TTC "
                      + (f"{ttc_s:.2f} s" if ttc_s is not None else "–")
                      + (f"   co-pilot: {act}" if isinstance(act, str) else "")
                      + ("   COLLISION" if collided else ""))
        frames.append(f)
    if not frames:
        return None
    start = min(range(len(window)), key=lambda k: abs(window[k] - critical))
    first = frames[start]  # the page opens on the collision or the lowest TTC
    views = []
    for view in (*CAMERAS, "top"):
        label = "top-down" if view == "top" else f"camera {view}"
        src = first.get(view)
        inner = (f'<img data-view="{view}" src="{src}" alt="{esc(label)}">' if src else
                 f'<div class="none" data-view="{view}">no frames</div>')
        views.append(f'<figure>{inner}<figcaption>{esc(label)}</figcaption></figure>')
    rid = f"replay-{index}"
    first_t, last_t = log.ego[window[0]][0], ego_t[-1]
    return (f'<div class="replay" data-frames="{rid}"><h3>{esc(_title(row))}</h3>'
            f'<p class="cmd"><code>{esc(row.get("rerun"))}</code></p>'
            f'<div class="views">{"".join(views)}</div>'
            f'<div class="controls"><button type="button" class="play">play</button>'
            f'<input type="range" class="slider" min="0" max="{len(frames) - 1}" value="{start}" '
            f'aria-label="frame">'
            f'<span class="label">{esc(first["label"])}</span></div>'
            f'<p class="note">{len(frames)} frames, every {REPLAY_STEP} ticks from '
            f'{first_t:.1f} s (episode ends at {last_t:.1f} s); shown first: the '
            + ("collision" if row.get("collision") else "lowest TTC") + '.</p>'
            f'<script type="application/json" id="{rid}">{_script_json(frames)}</script></div>')


# -- tables ---------------------------------------------------------------------------------

def worst_table(rows: Sequence[dict[str, Any]]) -> str:
    if not rows:
        return '<p class="none">No finished episodes.</p>'
    body = []
    for n, r in enumerate(rows, 1):
        cls = ' class="collision"' if r.get("collision") else ""
        body.append(
            f"<tr{cls}><td>{n}</td><td class=\"key\"><code>{esc(r.get('key'))}</code></td>"
            f"<td>{esc(r.get('class_name'))}</td><td>{esc(r.get('scenario'))}</td>"
            f"<td>{esc(r.get('mode'))}</td><td>{esc(r.get('seed'))}</td>"
            f"<td>{esc(r.get('outcome'))}</td><td>{_fmt_num(r.get('collision'))}</td>"
            f"<td>{_fmt_num(r.get('min_ttc_s'))}</td>"
            f"<td>{_fmt_num(r.get('interventions'))}</td></tr>"
            f"<tr{cls}><td></td><td class=\"cmd\" colspan=\"9\">rerun: "
            f"<code>{esc(r.get('rerun'))}</code></td></tr>")
    return ('<div class="scroll"><table class="worst"><thead><tr><th>#</th><th>key</th>'
            '<th>class</th><th>scenario</th><th>mode</th><th>seed</th><th>outcome</th>'
            '<th>collision</th><th>min TTC [s]</th><th>interventions</th></tr></thead><tbody>'
            + "".join(body) + "</tbody></table></div>")


def failed_table(rows: Sequence[dict[str, Any]]) -> str:
    failed = [r for r in rows if r.get("failed")]
    if not failed:
        return '<p class="none">No failed episodes.</p>'
    body = []
    for r in sorted(failed, key=lambda r: str(r.get("key"))):
        detail = r.get("error_detail")
        det = (f"<details><summary>details</summary><pre>{esc(detail)}</pre></details>"
               if detail else "")
        body.append(f"<tr><td><code>{esc(r.get('key'))}</code></td>"
                    f"<td>{esc(r.get('class_name'))}</td><td>{esc(r.get('mode'))}</td>"
                    f"<td>{esc(r.get('seed'))}</td><td>{esc(r.get('error'))}{det}"
                    f"<div class=\"cmd\">rerun: <code>{esc(r.get('rerun'))}</code></div>"
                    "</td></tr>")
    return ('<div class="scroll"><table><thead><tr><th>key</th><th>class</th><th>mode</th>'
            '<th>seed</th><th>cause</th></tr></thead><tbody>'
            + "".join(body) + "</tbody></table></div>")


def _header(res: BatteryResults) -> str:
    b, rows = res.battery, res.rows
    done = [r for r in rows if not r.get("failed")]
    name = b.get("name") or res.out_dir.name
    model = b.get("model")
    counts = [("units", len(rows)), ("finished", len(done)),
              ("failed", len(rows) - len(done)),
              ("driver-only", sum(r.get("mode") == "driver-only" for r in done)),
              ("assisted", sum(r.get("mode") == "assisted" for r in done)),
              ("collisions", sum(bool(r.get("collision")) for r in done)),
              ("hazardous", sum(bool(r.get("hazardous")) for r in done))]
    facts = [("source", b.get("source")), ("sha256", b.get("sha256")),
             ("model", model if model else "none: the odometry (CTRV) stand-in predictor"),
             ("command", b.get("command"))]
    known = {"name", "source", "sha256", "model", "units", "command"}
    for k, v in sorted(b.items()):
        if k not in known:
            facts.append((k, v if isinstance(v, str | int | float | bool) or v is None
                          else json.dumps(v, sort_keys=True, default=str)))
    fact_rows = "".join(f"<tr><th>{esc(k)}</th><td><code>{esc(v)}</code></td></tr>"
                        for k, v in facts if v is not None)
    badges = "".join(f'<span class="badge{" bad" if k in ("failed", "collisions") and v else ""}'
                     f'">{esc(k)} <b>{v}</b></span>' for k, v in counts)
    return (f"<header><h1>Battery {esc(name)}</h1><div class=\"badges\">{badges}</div>"
            f'<table class="kv">{fact_rows}</table></header>')


_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Helvetica,Arial,sans-serif;margin:0 auto;
max-width:1250px;padding:0 16px 48px;color:#222;line-height:1.4}
h1{margin:18px 0 8px}h2{border-bottom:1px solid #ddd;padding-bottom:4px;margin-top:34px}
h3{font-size:1em;margin:18px 0 4px;word-break:break-all}
table{border-collapse:collapse;font-size:13px;margin:6px 0}
th,td{border:1px solid #ddd;padding:3px 7px;text-align:left;vertical-align:top}
thead th{background:#f4f4f4}table.kpi td{white-space:nowrap}
table.kpi td .nested{white-space:normal;display:inline-block;min-width:260px;font-size:12px}
tr.overall{background:#eef3fb;font-weight:600}tr.collision{background:#fdecec}
table.kv th{background:#f8f8f8;width:110px}.ci{color:#666;font-size:12px}
.kn{color:#888;font-size:11px}.none{color:#888}.note,figcaption{color:#555;font-size:12px}
code{font-size:12px;word-break:break-all}.scroll{overflow-x:auto}
.badges{margin:6px 0 10px}.badge{display:inline-block;background:#eef;border-radius:10px;
padding:2px 10px;margin:2px 6px 2px 0;font-size:13px}.badge.bad{background:#fbdcdc}
img.plot{max-width:100%;height:auto;display:block}
.views{display:flex;flex-wrap:wrap;gap:8px}.views figure{margin:0}
.views img{height:176px;width:auto;image-rendering:auto;border:1px solid #ccc}
.controls{display:flex;align-items:center;gap:10px;margin:6px 0}
.controls .slider{width:340px}.controls .label{font-family:monospace;font-size:12px}
td.cmd,div.cmd{color:#555;font-size:12px;border-top:none}td.key code{white-space:nowrap}
table.worst tr:nth-child(4n+1) td,table.worst tr:nth-child(4n+2) td{background:#fafafa}
table.worst tr.collision td{background:#fdecec}table.worst td.cmd{padding-top:0}
pre{white-space:pre-wrap;font-size:11px;max-height:260px;overflow:auto}
"""

_JS = """
(function(){
  document.querySelectorAll('.replay').forEach(function(box){
    var src=document.getElementById(box.getAttribute('data-frames'));
    if(!src){return;}
    var frames=JSON.parse(src.textContent);
    var slider=box.querySelector('.slider'), label=box.querySelector('.label');
    var button=box.querySelector('.play'), timer=null;
    function show(i){
      var f=frames[i];
      box.querySelectorAll('img[data-view]').forEach(function(img){
        var s=f[img.getAttribute('data-view')]; if(s){img.src=s;}
      });
      label.textContent=f.label;
    }
    function stop(){if(timer){clearInterval(timer);timer=null;}button.textContent='play';}
    slider.addEventListener('input',function(){stop();show(+slider.value);});
    button.addEventListener('click',function(){
      if(timer){stop();return;}
      button.textContent='pause';
      if(+slider.value>=frames.length-1){slider.value=0;}
      timer=setInterval(function(){
        var i=+slider.value+1;
        if(i>=frames.length){stop();return;}
        slider.value=i; show(i);
      },200);
    });
  });
})();
"""


def render(res: BatteryResults) -> str:
    """The whole page as a string."""
    _LOGS.clear()
    try:
        return _render(res)
    finally:
        _LOGS.clear()


def _render(res: BatteryResults) -> str:
    rows = res.rows
    # Computed in the order that lets one read of a log serve every section: the replayed
    # episodes first (everything), then the trajectory figure and the timelines.
    # A log that cannot be read (or a model that cannot be loaded) costs its figure, not
    # the page: the problem is said where the figure would be.
    problems: list[str] = []

    def safe(fn: Any, row: dict[str, Any], *args: Any) -> Any:
        try:
            return fn(res, row, *args)
        except Exception as err:  # reported in the page; the rest of the report goes on
            problems.append(f"{row.get('key')}: {fn.__name__.lstrip('_')}: "
                            f"{type(err).__name__}: {err}")
            return None

    worst = worst_rows(rows)
    shown = [r for r in worst if res.log_path(r) is not None][:REPLAY_EPISODES]
    blocks = [b for b in (safe(_replay, r, i) for i, r in enumerate(shown)) if b]
    picks = _assisted_pick(rows)
    figure, caption = None, "no assisted episode with a log"
    for r in picks[:3]:
        figure, caption = safe(_prediction_figure, r) or (None, "the figure failed (below)")
        if figure is not None:
            break
    timelines = [tl for tl in (safe(_timeline, r) for r in picks[:TIMELINE_EPISODES * 2])
                 if tl is not None][:TIMELINE_EPISODES]

    parts = [_header(res), "<h2>KPIs</h2>",
             '<p class="note">Rates with their 95% Wilson intervals in brackets and k/n; '
             "per class and over the whole battery (kpis.json).</p>", kpi_table(res.kpis)]

    parts.append("<h2>Rates per scenario class</h2>")
    parts.append(_img(plots.rates_by_class(res.kpis), "image/png",
                      "intervention, nuisance and prevented rates per class", "plot"))

    parts.append("<h2>Risk and confidence</h2>")
    parts.append('<p class="note">The co-pilot\'s collision probability (predicted path; '
                 "dashed: the driver's input held), and the prediction's confidence, every "
                 "tick of the assisted episodes with the most interventions "
                 "(/copilot/decision); interventions shaded red, warnings orange.</p>")
    parts.append(_img(plots.risk_timelines(timelines), "image/png",
                      "risk and confidence timelines", "plot"))

    parts.append("<h2>MPC solve times</h2>")
    solve_ms: list[float] = []
    for r in rows:
        if r.get("failed") or r.get("mode") != "assisted":
            continue
        ms = r.get("mpc_solve_ms")
        if ms is None:
            timing = _read_json(res.episode_dir(r) / "timing.json")
            ms = (timing.get("mpc") or {}).get("solve_ms")
        solve_ms += [float(v) for v in ms or [] if v is not None]
    parts.append('<p class="note">Wall-clock time of every MPC solve of the assisted '
                 "episodes (machine- and load-dependent).</p>")
    parts.append(_img(plots.mpc_histogram(solve_ms), "image/png", "MPC solve-time histogram",
                      "plot"))

    parts.append("<h2>Predicted and true trajectories</h2>")
    parts.append(_img(figure, "image/png", "predicted samples and true path", "plot"))
    parts.append(f'<p class="note">{caption}</p>')

    parts.append("<h2>Replay</h2>")
    n_coll = sum(bool(r.get("collision")) for r in worst)
    left = n_coll - sum(bool(r.get("collision")) for r in shown)
    parts.append('<p class="note">The worst episodes (collisions first, then lowest min '
                 "TTC): the three cameras as logged and a top-down view around the ego "
                 "(grey: everywhere a road user drove in the episode; blue: the ego's path)."
                 + (f" {left} more collisions are listed in the table below." if left > 0
                    else "") + "</p>")
    parts += blocks or ['<p class="none">No episode logs to replay.</p>']

    parts.append("<h2>Worst episodes</h2>")
    parts.append('<p class="note">Collisions first, then lowest min TTC; each with the '
                 "command that reruns it alone.</p>")
    parts.append(worst_table(worst[:WORST_ROWS]))
    parts.append("<h2>Failed episodes</h2>")
    parts.append(failed_table(rows))
    if problems:
        parts.append("<h2>Report problems</h2><ul>"
                     + "".join(f"<li><code>{esc(p)}</code></li>" for p in problems) + "</ul>")

    title = esc(f"Battery {res.battery.get('name') or res.out_dir.name}")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            '<meta name="viewport" content="width=device-width, initial-scale=1">'
            '<link rel="icon" href="data:,">'
            f"<title>{title}</title><style>{_CSS}</style></head><body>"
            + "\n".join(parts) + f"<script>{_JS}</script></body></html>\n")


def write_report(out_dir: Path) -> Path:
    """Write ``DIR/report.html`` from the battery folder ``out_dir``; returns its path.

    Raises:
        InputError: ``out_dir`` holds no readable ``episodes.parquet``.
    """
    out_dir = Path(out_dir)
    page = render(load_results(out_dir))
    target = out_dir / REPORT_NAME
    write_atomic(target, page)
    return target


#: Chromium flags of a headless, offline screenshot (no sandbox: CI runs as root).
CHROMIUM_ARGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync")


def chromium_path() -> str | None:
    """The Chromium binary: ``$TESTBED_CHROMIUM``, else ``chromium`` on the PATH; None
    when neither is an existing file."""
    import shutil

    env = os.environ.get("TESTBED_CHROMIUM")
    if env:
        return env if Path(env).is_file() else None
    return shutil.which("chromium")


def screenshot(page: Path, png: Path, *, width: int = 1300, full_page: bool = True) -> Path:
    """A PNG of ``page`` as headless Chromium shows it (through ``playwright``, the
    ``dev`` extra, driving the system's chromium; nothing is downloaded).

    Raises:
        InputError: chromium or playwright is missing, or the page logged an error or
            has an image that did not load (the screenshot would show a broken page).
    """
    exe = chromium_path()
    if exe is None:
        raise InputError("--screenshot", "", "needs chromium (apt-get install chromium, or "
                                             "set TESTBED_CHROMIUM)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise InputError("--screenshot", "", "needs the playwright package "
                                             "(pip install -e '.[dev]')") from None
    problems: list[str] = []
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, args=list(CHROMIUM_ARGS))
        try:
            tab = browser.new_page(viewport={"width": width, "height": 900})
            tab.on("console", lambda m: problems.append(f"console {m.type}: {m.text}")
                   if m.type == "error" else None)
            tab.on("pageerror", lambda e: problems.append(f"page error: {e}"))
            tab.goto(Path(page).resolve().as_uri(), wait_until="load")
            broken = tab.evaluate("() => Array.from(document.images).filter("
                                  "i => !i.complete || i.naturalWidth === 0).length")
            if broken:
                problems.append(f"{broken} images did not load")
            if not problems:
                tab.screenshot(path=str(png), full_page=full_page)
        finally:
            browser.close()
    if problems:
        raise InputError(str(page), "", "; ".join(problems))
    return png
