"""``testbed regress DIR --baseline FILE``: did a battery's KPIs get worse than a baseline?

A baseline file is the KPIs of an earlier run of the same battery (``--update`` writes
it from ``DIR/kpis.json``) with that run's fingerprint: the battery file's hash, the
units (job ids hash the base scenarios, the sweep values and the seeds), the model's
hash and the testbed code's hash.

Two ways to compare, per rate KPI, overall and per scenario class:

- ``exact`` (the default when the fingerprint is unchanged: same code, same model, same
  battery and seeds): episodes are deterministic, so every count must be equal; any
  difference is reported (it means non-determinism or a change the fingerprint misses).
- ``stat`` (otherwise; the only mode for a folder of another battery than the baseline's,
  and only when asked for with ``--mode stat``): a one-sided Fisher exact test of the
  current count against the baseline's, in the KPI's bad direction (:data:`WORSE`), at
  level ``alpha`` (default 0.05); the rates the project tracks in both directions
  (intervention, warning and collision rates: too many interventions are a nuisance, too
  few miss hazards; a changed driver-only collision rate means the drivers changed) are
  tested two-sided. More failed
  episodes than the baseline is always a regression.

The MPC solve-time KPIs depend on the machine and are shown, never judged.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from scipy.stats import fisher_exact

from testbed.errors import InputError
from testbed.fileio import write_atomic
from testbed.metrics.kpis import RATES, TIMING_KPIS
from testbed.scenario import LIBRARY_DIR

BASELINE_VERSION = 1
#: The direction in which each rate KPI gets worse: "up", "down" or "both".
WORSE = {"pair_collision_rate": "both", "collision_prevented_rate": "down",
         "induced_rate": "up", "intervention_rate": "both", "nuisance_no_collision_rate": "up",
         "warning_rate": "both",
         "collision_rate": "up", "driver_only_collision_rate": "both", "offroad_rate": "up"}
_FINGERPRINT = ("sha256", "units_sha256", "model_sha256", "code_sha256")


def code_sha256() -> str:
    """Hash of the testbed package's Python sources and the network library's files."""
    pkg = Path(__file__).resolve().parent.parent
    lib = Path(LIBRARY_DIR).resolve()
    h = hashlib.sha256()
    for root, pattern in ((pkg, "*.py"), (lib, "*")):
        for f in sorted(p for p in root.rglob(pattern)
                        if p.is_file() and "__pycache__" not in p.parts):
            h.update(f"{root.name}/{f.relative_to(root).as_posix()}\n".encode())
            h.update(hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()


def units_sha256(units: list[str]) -> str:
    return hashlib.sha256("\n".join(units).encode()).hexdigest()


@dataclass(frozen=True, slots=True)
class Check:
    """One KPI compared: where (overall or a class), its name, the two values, verdict."""
    group: str
    kpi: str
    baseline: str
    current: str
    p_value: float | None
    regressed: bool
    note: str = ""


def _read_json(path: Path, what: str) -> dict[str, Any]:
    if not path.is_file():
        raise InputError(path, "", f"{what} not found")
    try:
        doc = json.loads(path.read_text())
    except ValueError as exc:
        raise InputError(path, "", f"{what} is not valid JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise InputError(path, "", f"{what} is not a JSON object")
    return doc


def current_of(out: Path) -> dict[str, Any]:
    """A battery folder's KPIs and fingerprint, in the baseline file's shape."""
    kpis = _read_json(out / "kpis.json", "kpis.json (run the battery first)")
    head = _read_json(out / "battery.json", "battery.json")
    if "overall" not in kpis or "by_class" not in kpis:
        raise InputError(out / "kpis.json", "", "no overall/by_class KPIs")
    return {"version": BASELINE_VERSION, "battery": head.get("name"),
            "sha256": head.get("sha256"), "units_sha256": units_sha256(head["units"]),
            "model_sha256": head.get("model_sha256"), "code_sha256": head.get("code_sha256"),
            "overall": kpis["overall"], "by_class": kpis["by_class"]}


def write_baseline(out: Path, baseline: Path) -> dict[str, Any]:
    """``--update``: the baseline from the battery folder (written atomically)."""
    doc = current_of(out)
    baseline.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(baseline, json.dumps(doc, indent=2) + "\n")
    return doc


def load_baseline(path: Path) -> dict[str, Any]:
    doc = _read_json(path, "baseline file")
    if doc.get("version") != BASELINE_VERSION:
        raise InputError(path, "version", f"baseline version {doc.get('version')!r}, "
                                          f"expected {BASELINE_VERSION} (rewrite it with "
                                          "--update)")
    for key in ("overall", "by_class"):
        if not isinstance(doc.get(key), dict):
            raise InputError(path, key, "missing or not an object")
    return doc


def _fmt(r: dict[str, Any]) -> str:
    if r.get("value") is None:
        return f"- (0/{r.get('n', 0)})"
    return f"{100 * r['value']:.1f}% ({r['k']}/{r['n']})"


def _p_value(b: dict[str, Any], c: dict[str, Any], worse: str) -> float:
    """Fisher exact test of the current count against the baseline's."""
    table = [[c["k"], c["n"] - c["k"]], [b["k"], b["n"] - b["k"]]]
    alternative = {"up": "greater", "down": "less", "both": "two-sided"}[worse]
    return float(fisher_exact(table, alternative=alternative).pvalue)


def _compare_group(group: str, base: dict[str, Any], cur: dict[str, Any], exact: bool,
                   alpha: float) -> list[Check]:
    checks = []
    for name in RATES:
        b, c = base.get(name), cur.get(name)
        if not isinstance(b, dict) or not isinstance(c, dict):
            continue
        if exact:
            same = (b["k"], b["n"]) == (c["k"], c["n"])
            checks.append(Check(group, name, _fmt(b), _fmt(c), None, not same,
                                "" if same else "differs (exact mode)"))
            continue
        if b["n"] == 0 or c["n"] == 0:
            checks.append(Check(group, name, _fmt(b), _fmt(c), None, False, "no data"))
            continue
        p = _p_value(b, c, WORSE[name])
        moved = (c["k"] / c["n"]) - (b["k"] / b["n"])
        direction_bad = {"up": moved > 0, "down": moved < 0, "both": moved != 0}[WORSE[name]]
        bad = p < alpha and direction_bad
        checks.append(Check(group, name, _fmt(b), _fmt(c), p, bad,
                            f"worse (p = {p:.3g})" if bad else ""))
    fb, fc = int(base.get("failed_episodes", 0)), int(cur.get("failed_episodes", 0))
    checks.append(Check(group, "failed_episodes", str(fb), str(fc), None, fc > fb,
                        "more failed episodes" if fc > fb else ""))
    for name in TIMING_KPIS:
        if name in base or name in cur:
            checks.append(Check(group, name, str(base.get(name)), str(cur.get(name)), None,
                                False, "wall clock: not judged"))
    return checks


def compare(baseline: dict[str, Any], current: dict[str, Any], *, mode: str = "auto",
            alpha: float = 0.05) -> tuple[str, list[Check]]:
    """The mode used (exact or stat) and every check."""
    if mode not in ("auto", "exact", "stat"):
        raise InputError("--mode", "", f"unknown mode {mode!r} (auto, exact or stat)")
    if not (math.isfinite(alpha) and 0.0 < alpha < 1.0):
        raise InputError("--alpha", "", f"must be in (0, 1), got {alpha}")
    other = other_battery(baseline, current)
    if other is not None and mode != "stat":
        raise InputError("--baseline", "", f"{other}; pass --mode stat to compare them all "
                                           "the same")
    same = all(baseline.get(k) == current.get(k) for k in _FINGERPRINT)
    if mode == "exact" and not same:
        changed = [k for k in _FINGERPRINT if baseline.get(k) != current.get(k)]
        raise InputError("--mode", "", "exact mode needs the baseline's code, model, "
                                       f"battery and seeds; changed: {', '.join(changed)}")
    exact = mode == "exact" or (mode == "auto" and same)
    checks = _compare_group("overall", baseline["overall"], current["overall"], exact, alpha)
    for name in sorted(set(baseline["by_class"]) | set(current["by_class"])):
        b, c = baseline["by_class"].get(name), current["by_class"].get(name)
        if b is None or c is None:
            checks.append(Check(name, "(class)", "absent" if b is None else "present",
                                "absent" if c is None else "present", None, exact,
                                "class only on one side"))
            continue
        checks.append(Check(name, "episodes", str(b.get("episodes")), str(c.get("episodes")),
                            None, exact and b.get("episodes") != c.get("episodes")))
        checks.extend(_compare_group(name, b, c, exact, alpha))
    return ("exact" if exact else "stat"), checks


def other_battery(baseline: dict[str, Any], current: dict[str, Any]) -> str | None:
    """What differs when the folder's battery is not the baseline's (another name, or
    other units: scenarios, sweep values or seeds), else None."""
    if baseline.get("battery") != current.get("battery"):
        return (f"the baseline is of battery {baseline.get('battery')!r}, the folder holds "
                f"battery {current.get('battery')!r}")
    if baseline.get("units_sha256") != current.get("units_sha256"):
        return (f"the baseline's battery {baseline.get('battery')!r} ran other episodes "
                "(scenarios, sweep values or seeds) than the folder's")
    return None


def table(checks: list[Check], only_regressed: bool = False) -> str:
    """A fixed-width table of the checks."""
    rows = [c for c in checks if c.regressed or not only_regressed]
    head = ("group", "kpi", "baseline", "current", "verdict")
    cells = [head] + [(c.group, c.kpi, c.baseline, c.current,
                       ("REGRESSED " if c.regressed else "ok ") + c.note) for c in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(head))]
    lines = ["  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip()
             for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
