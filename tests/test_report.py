"""The battery report (testbed/battery/report.py) on a small battery folder built from real
episodes (tests/report_cases.py): written atomically, self-contained, escaped."""

from __future__ import annotations

import base64
import itertools
import json
import re
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from report_cases import EVIL, build

from testbed.cli import main
from testbed.errors import InputError
from testbed.reports import html, replay, report

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def battery_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build(tmp_path_factory.mktemp("report"))


@pytest.fixture(scope="module")
def page(battery_dir: Path) -> str:
    path = report.write_report(battery_dir)
    assert path == battery_dir / "report.html"
    return path.read_text(encoding="utf-8")


def test_page_is_written_atomically(battery_dir: Path, page: str) -> None:
    assert page.startswith("<!DOCTYPE html>")
    assert page.rstrip().endswith("</html>")
    assert not [p.name for p in battery_dir.iterdir() if p.name.endswith(".tmp")]


def test_page_is_self_contained(page: str) -> None:
    refs = re.findall(r'\b(?:src|href)\s*=\s*"([^"]*)"', page)
    assert refs, "no images at all"
    assert all(r.startswith("data:") for r in refs), [r[:40] for r in refs
                                                       if not r.startswith("data:")]
    assert 'src="http' not in page
    assert "url(" not in page
    assert "@import" not in page
    assert "<link rel=\"stylesheet\"" not in page


def test_every_image_is_a_decodable_data_uri(page: str) -> None:
    imgs = re.findall(r'<img\b[^>]*\bsrc="([^"]*)"', page)
    # 4 plots, 3 replays x (3 cameras + top-down)
    assert len(imgs) >= 4 + 3 * 4
    magic = {"image/png": b"\x89PNG", "image/jpeg": b"\xff\xd8\xff"}
    for uri in imgs:
        m = re.fullmatch(r"data:(image/(?:png|jpeg));base64,([A-Za-z0-9+/=]+)", uri)
        assert m, uri[:60]
        assert base64.b64decode(m.group(2)).startswith(magic[m.group(1)])


def test_replay_frames_are_data_uris(page: str) -> None:
    blocks = re.findall(r'<script type="application/json" id="(replay-\d+)">(.*?)</script>',
                        page, flags=re.S)
    assert len(blocks) == 3  # the collision, then the two real episodes
    for _rid, text in blocks:
        frames = json.loads(text)
        assert 1 <= len(frames) <= replay.REPLAY_FRAMES
        for f in frames:
            assert set(f) == {"front", "left", "right", "top", "label"}
            assert all(f[v].startswith("data:image/jpeg;base64,") for v in
                       ("front", "left", "right", "top"))
    assert "COLLISION" in blocks[0][1]


def test_scenario_strings_are_escaped(page: str) -> None:
    assert EVIL not in page
    assert "alert(1)" in page  # it is shown, as text
    assert html_escaped(EVIL) in page
    # the only script elements are the page's own: JSON data blocks and the replay code
    scripts = re.findall(r"<script\b([^>]*)>", page)
    assert all(attrs in ("", ' type="application/json" id="replay-0"',
                         ' type="application/json" id="replay-1"',
                         ' type="application/json" id="replay-2"') for attrs in scripts)
    assert scripts.count("") == 1
    for text in re.findall(r'<script type="application/json"[^>]*>(.*?)</script>', page,
                           flags=re.S):
        assert "<" not in text


def html_escaped(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def test_sections_and_tables(page: str) -> None:
    for title in ("KPIs", "Rates per scenario class", "Risk and confidence",
                  "MPC solve times", "Predicted and true trajectories", "Replay",
                  "Worst episodes", "Failed episodes"):
        assert f"<h2>{title}</h2>" in page
    # KPI table: overall and both classes, rates with their intervals, unknown keys too
    kpi = page[page.index('<table class="kpi">'):]
    kpi = kpi[:kpi.index("</table>")]
    assert "<th>overall</th>" in kpi
    assert "poisoned/left/attentive/clear" in kpi
    assert "made_safe_rate" in kpi
    assert "note" in kpi
    assert re.search(r"100\.0% <span class=\"ci\">\[\d+\.\d–100\.0\]</span>", kpi)
    # worst table: the collision first, each row with its rerun command
    worst = page[page.index("<h2>Worst episodes</h2>"):page.index("<h2>Failed episodes</h2>")]
    keys = re.findall(r'<td>\d+</td><td class="key"><code>([^<]+)</code>', worst)
    assert keys[0] == "feedfacecafe-driver-only"
    assert keys[1:] == ["0123456789ab-assisted", "0123456789ab-driver-only"]  # by min TTC
    assert worst.count("testbed run ") == 3
    assert "--seed 5 --mode assisted" in worst
    # failed table: the cause, escaped
    failed = page[page.index("<h2>Failed episodes</h2>"):]
    assert "ba9876543210-driver-only" in failed
    assert "worker process died (SIGSEGV)" in failed
    # header: counts; no model, so the trajectory caption says it is the stand-in
    assert "failed <b>1</b>" in page
    assert "units <b>4</b>" in page
    assert "odometry (CTRV) stand-in" in page


def test_worst_rows_order() -> None:
    rows = [{"key": "a", "collision": False, "min_ttc_s": None},
            {"key": "b", "collision": False, "min_ttc_s": 0.4},
            {"key": "c", "collision": True, "min_ttc_s": 2.0},
            {"key": "d", "failed": True},
            {"key": "e", "collision": False, "min_ttc_s": 1.5}]
    assert [r["key"] for r in report.worst_rows(rows)] == ["c", "b", "e", "a"]


def test_kpi_formatting() -> None:
    assert report.fmt_kpi({"value": None, "low": None, "high": None, "n": 0, "k": 0}) \
        .count("n = 0") == 1
    got = report.fmt_kpi({"value": 0.25, "low": 0.1, "high": 0.5, "n": 8, "k": 2})
    assert got.startswith("25.0% ")
    assert "[10.0–50.0]" in got
    assert "2/8" in got
    assert report.fmt_kpi(3) == "3"
    assert report.fmt_kpi(None) == "–"
    assert "&lt;b&gt;" in report.fmt_kpi({"x": "<b>"})


def test_replay_window() -> None:
    w = replay.replay_window(1000, 999)
    assert len(w) == replay.REPLAY_FRAMES
    assert w[-1] == 999
    assert all(b - a == replay.REPLAY_STEP for a, b in itertools.pairwise(w))
    w = replay.replay_window(1000, 0)
    assert w[0] == 0
    assert len(w) == replay.REPLAY_FRAMES
    assert replay.replay_window(12, 3) == [3, 8]  # through the critical tick, in range


def test_script_json_cannot_close_its_element() -> None:
    s = html.script_json({"x": "</script><script>alert(1)</script>&"})
    assert "<" not in s
    assert ">" not in s
    assert "&" not in s
    assert json.loads(s) == {"x": "</script><script>alert(1)</script>&"}


def test_cli_rewrites_the_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "battery"
    d.mkdir()
    rows = [{"key": "k1-driver-only", "mode": "driver-only", "failed": True,
             "error": "worker process died (SIGSEGV)", "class_name": "c", "seed": 0}]
    pq.write_table(pa.Table.from_pylist(rows), d / "episodes.parquet")
    assert main(["report", str(d)]) == 0
    assert (d / "report.html").is_file()
    assert str(d / "report.html") in capsys.readouterr().out
    assert "worker process died (SIGSEGV)" in (d / "report.html").read_text()
    assert main(["report", str(tmp_path)]) == 2  # no episodes.parquet
    assert "no episodes.parquet" in capsys.readouterr().err
    assert not (tmp_path / "report.html").exists()


def test_mpc_times_come_from_timing_parquet(battery_dir: Path, page: str) -> None:
    res = report.load_results(battery_dir)
    assisted = next(r for r in res.rows if r["key"] == "0123456789ab-assisted")
    assert assisted["mpc_solve_ms"]
    assert 'alt="MPC solve-time histogram"' in page  # drawn, not "no data"


def test_trained_model_samples(battery_dir: Path) -> None:
    """With a model in battery.json the figure draws that model's samples."""
    model = ROOT / "results" / "models" / "default.pt"
    if not model.is_file():
        pytest.skip("results/models/default.pt is not in this checkout")
    res = report.load_results(battery_dir)
    res.battery = {**res.battery, "model": str(model)}
    row = next(r for r in res.rows if r["key"] == "0123456789ab-assisted")
    figure, caption = replay.prediction_figure(res, row)
    assert figure is not None
    assert figure.startswith(b"\x89PNG")
    assert "from the trained model default.pt" in caption
    assert "stand-in" not in caption


def test_a_damaged_log_costs_its_figure_not_the_page(tmp_path: Path) -> None:
    d = tmp_path / "battery"
    ep = d / "episodes" / "k2-assisted"
    ep.mkdir(parents=True)
    (ep / "episode.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00garbage" * 50)
    rows = [{"key": "k2-assisted", "mode": "assisted", "failed": False, "collision": True,
             "min_ttc_s": 0.0, "interventions": 1, "class_name": EVIL, "seed": 3,
             "rerun": "testbed run x.yaml --seed 3"}]
    pq.write_table(pa.Table.from_pylist(rows), d / "episodes.parquet")
    page = report.write_report(d).read_text()
    assert "<h2>Report problems</h2>" in page
    assert "k2-assisted: replay:" in page
    assert EVIL not in page


def test_screenshot_without_chromium_is_bad_input(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TESTBED_CHROMIUM", str(tmp_path / "no-such-browser"))
    with pytest.raises(InputError, match="needs chromium"):
        report.screenshot(tmp_path / "report.html", tmp_path / "shot.png")
    assert not (tmp_path / "shot.png").exists()
