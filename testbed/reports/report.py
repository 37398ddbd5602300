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

The figures read from the episode logs (timelines, the predictor's samples, the replay)
are :mod:`testbed.reports.replay`'s; the battery's files are read by
:mod:`testbed.reports.results`.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from testbed.errors import InputError
from testbed.fileio import write_atomic
from testbed.metrics.rates import is_rate
from testbed.reports import plots
from testbed.reports.html import esc, img
from testbed.reports.replay import (
    REPLAY_EPISODES,
    TIMELINE_EPISODES,
    forget_logs,
    prediction_figure,
    replay,
    timeline,
)
from testbed.reports.results import BatteryResults, finite_or_none, load_results, read_json

REPORT_NAME = "report.html"


#: Worst-episodes table: rows shown.
WORST_ROWS = 20


#: KPI columns in this order first; any other key of kpis.json follows, rendered generically.
_KPI_ORDER = ("episodes", "failed_episodes", "pair_collision_rate", "collision_prevented_rate",
              "induced_rate", "intervention_rate", "nuisance_no_collision_rate", "warning_rate",
              "collision_rate", "interventions_per_km", "mpc_p99_ms")


def _ttc_key(row: dict[str, Any]) -> float:
    v = finite_or_none(row.get("min_ttc_s"))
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
    forget_logs()
    try:
        return _render(res)
    finally:
        forget_logs()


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
    blocks = [b for b in (safe(replay, r, i) for i, r in enumerate(shown)) if b]
    picks = _assisted_pick(rows)
    figure, caption = None, "no assisted episode with a log"
    for r in picks[:3]:
        figure, caption = safe(prediction_figure, r) or (None, "the figure failed (below)")
        if figure is not None:
            break
    timelines = [tl for tl in (safe(timeline, r) for r in picks[:TIMELINE_EPISODES * 2])
                 if tl is not None][:TIMELINE_EPISODES]

    parts = [_header(res), "<h2>KPIs</h2>",
             '<p class="note">Rates with their 95% Wilson intervals in brackets and k/n; '
             "per class and over the whole battery (kpis.json).</p>", kpi_table(res.kpis)]

    parts.append("<h2>Rates per scenario class</h2>")
    parts.append(img(plots.rates_by_class(res.kpis), "image/png",
                      "intervention, nuisance and prevented rates per class", "plot"))

    parts.append("<h2>Risk and confidence</h2>")
    parts.append('<p class="note">The co-pilot\'s collision probability (predicted path; '
                 "dashed: the driver's input held), and the prediction's confidence, every "
                 "tick of the assisted episodes with the most interventions "
                 "(/copilot/decision); interventions shaded red, warnings orange.</p>")
    parts.append(img(plots.risk_timelines(timelines), "image/png",
                      "risk and confidence timelines", "plot"))

    parts.append("<h2>MPC solve times</h2>")
    solve_ms: list[float] = []
    for r in rows:
        if r.get("failed") or r.get("mode") != "assisted":
            continue
        ms = r.get("mpc_solve_ms")
        if ms is None:
            timing = read_json(res.episode_dir(r) / "timing.json")
            ms = (timing.get("mpc") or {}).get("solve_ms")
        solve_ms += [float(v) for v in ms or [] if v is not None]
    parts.append('<p class="note">Wall-clock time of every MPC solve of the assisted '
                 "episodes (machine- and load-dependent).</p>")
    parts.append(img(plots.mpc_histogram(solve_ms), "image/png", "MPC solve-time histogram",
                      "plot"))

    parts.append("<h2>Predicted and true trajectories</h2>")
    parts.append(img(figure, "image/png", "predicted samples and true path", "plot"))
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


