"""The ``testbed`` command line.

Exit codes: 0 success, 1 the simulation failed, 2 bad input (one message naming the file
and field; nothing written to ``--out``).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
from pathlib import Path

from testbed.errors import InputError, SimulationError, report_crashes_to
from testbed.scenario import GATE_SETTINGS, Backend, Mode


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.print_usage(sys.stderr)
        print(f"testbed: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _cmd_run(args: argparse.Namespace) -> int:
    from testbed.loop.assist import model_path, say_untuned_gate
    from testbed.loop.episode import run_episode
    from testbed.loop.outputs import write_outputs
    from testbed.loop.setup import prepare

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError("--out", "", f"{out} exists and is not a directory")
    if args.paired and args.mode:
        raise InputError("--paired", "", "runs both modes; it cannot be combined with "
                                         f"--mode {args.mode}")
    if args.model and not (args.paired or args.mode == Mode.ASSISTED.value):
        raise InputError("--model", "", "the predictor model needs --mode assisted or "
                                        "--paired")
    model = Path(args.model) if args.model else None
    common = {"seed": args.seed, "backend": Backend(args.backend) if args.backend else None}
    if args.paired:
        from testbed.loop.paired import run_paired

        # Both prepared (every input checked) before anything runs or is written.
        d_setup = prepare(Path(args.scenario), mode=Mode.DRIVER_ONLY, **common)
        a_setup = prepare(Path(args.scenario), mode=Mode.ASSISTED, model=model, **common)
        say_untuned_gate(model_path(a_setup))
        out.mkdir(parents=True, exist_ok=True)
        rec = run_paired(d_setup, a_setup, out)
        for side in ("driver_only", "assisted"):
            r = rec[side]
            print(f"{side.replace('_', '-')}: {r['outcome']}"
                  + (f" with {r['collision_with']}" if r["collision_with"] else "")
                  + f", min TTC {r['min_ttc_s']} s")
        print(f"prevented {rec['prevented']}, induced {rec['induced']}, "
              f"{rec['interventions']} interventions ({rec['intervention_s']} s), "
              f"lead time {rec['lead_time_s']} s")
        print(f"results in {out}/ (driver-only/, assisted/, paired.json)")
        return 0
    setup = prepare(Path(args.scenario), mode=Mode(args.mode) if args.mode else None,
                    model=model, **common)
    if setup.mode is Mode.ASSISTED:
        say_untuned_gate(model_path(setup))
    out.mkdir(parents=True, exist_ok=True)
    # The log is written while the episode runs: .episode.mcap.partial until it finished.
    result = run_episode(setup, log_path=out / "episode.mcap")
    write_outputs(setup, result, out)
    s = result.summary
    print(f"{s['scenario']} seed {s['seed']} ({s['driver_profile']}, {s['manoeuvre']}, "
          f"{s['mode']}): {s['outcome']}"
          + (f" with {s['collision_with']}" if s["collision_with"] else "")
          + f", min TTC {s['min_ttc_s']} s, {s['duration_s']} s, {s['distance_m']} m")
    if "interventions" in s:
        print(f"co-pilot ({s['predictor']}): {s['interventions']} interventions "
              f"({s['intervention_s']} s), {s['warnings']} warnings")
    print(f"results in {out}/ (summary.json, timing.json, episode.mcap, trace.csv, "
          "trajectory.png)")
    return 0


def _scenario_files(paths: list[str]) -> None:
    """Refuse (by name) a scenario file that is not there."""
    for s in paths:
        if not Path(s).is_file():
            raise InputError(s, "", "scenario file not found")


def _model_file(value: str | None, gate_note: bool = True) -> str | None:
    """The ``--model`` file, resolved, once it has loaded (None without one); with
    ``gate_note``, the user is told when the co-pilot's gate was not tuned for it."""
    if not value:
        return None
    from testbed.predict.model import TrajectoryModel

    path = Path(value).resolve()
    if not path.is_file():
        raise InputError("--model", "", f"model file not found: {path}")
    TrajectoryModel.load(path)  # a wrong or corrupt file: InputError naming it
    if gate_note:
        from testbed.loop.assist import say_untuned_gate

        say_untuned_gate(path)
    return str(path)


def _cmd_paired_eval(args: argparse.Namespace) -> int:
    from testbed.experiments.paired import paired_eval, table_md

    _scenario_files(args.scenarios)
    if args.seeds < 1 or args.workers < 1:
        raise InputError("--seeds/--workers", "", "must be >= 1")
    assistance: dict[str, object] | None = None
    model = _model_file(args.model)
    if model is not None:
        assistance = {"model": model}
    if args.gate:
        assistance = {**(assistance or {}), **_gate_overrides(args.gate)}
    # The trained predictor reads the cameras; the odometry stand-in does not.
    result = paired_eval(args.scenarios, args.profile, args.seeds, args.workers,
                         Path(args.out), name=args.name,
                         cameras=args.cameras or bool(args.model), assistance=assistance,
                         resume=args.resume, seed_start=args.seed_start)
    print(table_md(result))
    return 0


def _seed_runs(p: argparse.ArgumentParser, *, seed_start: int, name: str | None,
               model_help: str) -> None:
    """The arguments of a run over scenarios x seeds of one driver profile, journalled in
    OUT/NAME.jobs.jsonl (paired-eval, tune-gate)."""
    p.add_argument("scenarios", nargs="+", help="scenario YAML files")
    p.add_argument("--profile", default="distracted", choices=_profiles(),
                   help="driver profile")
    p.add_argument("--seeds", type=int, default=20, help="seeds per scenario")
    p.add_argument("--seed-start", type=int, default=seed_start,
                   help=f"first seed (default {seed_start}; the seeds are "
                        "SEED_START..SEED_START+N-1; paired evaluations report 0..N-1, "
                        "gate tuning uses 100..)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--model", default=None, help=model_help)
    p.add_argument("--name", default=name,
                   help="output name" + ("" if name else " (default paired_PROFILE)"))
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--resume", action="store_true",
                   help="continue the run recorded in OUT/NAME.jobs.jsonl")


def _profiles() -> list[str]:
    """The driver profiles' names (for ``--profile`` choices)."""
    from testbed.drivers.profiles import PROFILES

    return PROFILES.names()


#: Gate settings ``paired-eval --gate NAME=VALUE`` can override (``AssistanceConfig``).
_GATE_FIELDS = {name: int if name == "onset_ticks" else float for name in GATE_SETTINGS}


def _gate_overrides(items: list[str]) -> dict[str, object]:
    from testbed.scenario import AssistanceConfig

    out: dict[str, object] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in _GATE_FIELDS:
            raise InputError("--gate", item, f"expected NAME=VALUE with NAME one of "
                             f"{', '.join(_GATE_FIELDS)}")
        try:
            out[key] = _GATE_FIELDS[key](value)
        except ValueError:
            raise InputError("--gate", item, f"{key} needs a number") from None
    try:
        AssistanceConfig(**out)  # type: ignore[arg-type]
    except ValueError as exc:
        raise InputError("--gate", " ".join(items), str(exc).splitlines()[-1]) from None
    return out


def _cmd_tune_gate(args: argparse.Namespace) -> int:
    from testbed.experiments.gate_tuning import table_md, tune_gate

    _scenario_files(args.scenarios)
    if args.seeds < 1 or args.workers < 1 or args.seed_start < 0 or args.check < 0:
        raise InputError("--seeds/--workers/--seed-start/--check", "",
                         "need seeds >= 1, workers >= 1, seed-start >= 0, check >= 0")
    if not (math.isfinite(args.lead_min) and args.lead_min >= 0):
        raise InputError("--lead-min", str(args.lead_min), "must be a number >= 0")
    model = _model_file(args.model, gate_note=False)  # tuning it
    result = tune_gate(args.scenarios, args.profile, args.seeds, args.workers, Path(args.out),
                       seed_start=args.seed_start, name=args.name, model=model,
                       lead_min_s=args.lead_min, resume=args.resume, check=args.check)
    print(table_md(result))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.mpc:
        from testbed.bench.mpc import run_mpc_bench

        if args.max_ticks < 1:
            raise InputError("--max-ticks", "", "must be >= 1")
        print(Path(args.out).with_suffix(".md").read_text() if run_mpc_bench(
            Path(args.out), max_ticks=args.max_ticks) else "")
        return 0
    if args.sensors:
        from testbed.bench.sensors import run_sensor_bench

        run_sensor_bench(Path(args.out), quick=args.quick)
        return 0
    if args.battery:
        from testbed.bench.battery import run_battery_bench

        run_battery_bench(Path(args.out), Path(args.battery_file) if args.battery_file
                          else None, quick=args.quick)
        return 0
    if args.envs:
        from testbed.bench.envs import run_env_bench

        run_env_bench(Path(args.out), quick=args.quick)
        return 0
    if args.predictor:
        from testbed.bench.predictor import run_predictor_bench

        run_predictor_bench(Path(args.out), Path(args.model) if args.model else None,
                            quick=args.quick)
        return 0
    from testbed.bench.run import run_bench

    run_bench(Path(args.out), quick=args.quick, model=Path(args.model) if args.model else None,
              battery=Path(args.battery_file) if args.battery_file else None)
    return 0


def _cmd_policy(args: argparse.Namespace) -> int:
    import shlex

    from testbed.battery.runner import print_summary
    from testbed.envs.battery import load_policy, run_policy_battery

    policy = load_policy(args.policy)
    print_summary(run_policy_battery(
        Path(args.battery), policy, Path(args.out), label=args.label or args.policy,
        observation=args.observation, model=Path(args.model) if args.model else None,
        rerun=shlex.join(["testbed", *sys.argv[1:]])))
    return 0


def _cmd_battery(args: argparse.Namespace) -> int:
    from testbed.battery.runner import print_summary, run_battery

    if not Path(args.battery).is_file():
        raise InputError(args.battery, "", "battery file not found")
    result = run_battery(args.battery, args.out, workers=args.workers,
                         executor=args.executor, address=args.address, resume=args.resume,
                         model=args.model, only=tuple(args.only or ()),
                         report=not args.no_report)
    print_summary(result)
    return 0


def _cmd_regress(args: argparse.Namespace) -> int:
    from testbed.battery.regress import (
        compare,
        current_of,
        load_baseline,
        table,
        write_baseline,
    )

    out, baseline = Path(args.dir), Path(args.baseline)
    if not out.is_dir():
        raise InputError(args.dir, "", "battery folder not found")
    if args.update:
        write_baseline(out, baseline)
        print(f"baseline written: {baseline}")
        return 0
    mode, checks = compare(load_baseline(baseline), current_of(out), mode=args.mode,
                           alpha=args.alpha)
    bad = [c for c in checks if c.regressed]
    print(table(checks, only_regressed=not args.verbose and bool(bad)) if bad or args.verbose
          else f"{len(checks)} checks ({mode} mode): no regression against {baseline}")
    if bad:
        print(f"\n{len(bad)} of {len(checks)} checks regressed ({mode} mode) against "
              f"{baseline}")
        return 1
    return 0


def _cmd_renders(args: argparse.Namespace) -> int:
    from testbed.loop.scene import SCENARIO_DIR, scene
    from testbed.reports.contact_sheet import make_contact_sheets

    # Each library intersection 30 s after the ego entered, or 12 m before its stop line.
    scenes = [(p.stem, *scene(p, args.seed, 30.0, 12.0))
              for p in sorted(SCENARIO_DIR.glob("*.yaml"))]
    for p in make_contact_sheets(Path(args.out), scenes, seed=args.seed):
        print(p)
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from testbed.experiments.calibrate import calibrate

    _scenario_files(args.scenarios)
    if args.seeds < 1 or args.workers < 1:
        raise InputError("--seeds/--workers", "", "must be >= 1")
    calibrate(args.scenarios, args.profiles, args.seeds, args.workers, Path(args.out))
    print((Path(args.out) / "drivers.md").read_text())
    return 0


def _cmd_dataset(args: argparse.Namespace) -> int:
    from testbed.experiments.dataset import build_dataset
    from testbed.logs.dataset_cut import CutOptions

    size = None
    if args.image_size:
        w, sep, h = args.image_size.lower().partition("x")
        if not (sep and w.isdigit() and h.isdigit() and int(w) > 0 and int(h) > 0):
            raise InputError("--image-size", "", f"expected WxH, e.g. 128x96, got "
                                                 f"{args.image_size!r}")
        size = (int(w), int(h))
    if not args.every_s > 0:
        raise InputError("--every-s", "", f"must be positive, got {args.every_s}")
    manifest = build_dataset(Path(args.source), Path(args.out), options=CutOptions(
        every_s=args.every_s, images=not args.no_images, image_size=size),
        shard_size=args.shard_size, workers=args.workers, overwrite=args.overwrite)
    print(f"{manifest['samples']} samples from {len(manifest['sources'])} logs in "
          f"{len(manifest['shards'])} shards: {args.out}/manifest.json")
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    import json

    from testbed.predict.pipeline import run_training
    from testbed.predict.train import TrainConfig

    for name in ("epochs", "batch_size", "patience", "threads"):
        if getattr(args, name) < 1:
            raise InputError(f"--{name.replace('_', '-')}", "", "must be >= 1")
    if not args.lr > 0:
        raise InputError("--lr", "", f"must be positive, got {args.lr}")
    if args.samples_per_epoch is not None and args.samples_per_epoch < 2:
        raise InputError("--samples-per-epoch", "", "must be >= 2")
    if not 0 < args.estimator_expectile < 1:
        raise InputError("--estimator-expectile", "", f"must be in (0, 1), got "
                                                      f"{args.estimator_expectile}")
    cfg = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                      patience=args.patience, seed=args.seed, threads=args.threads,
                      samples_per_epoch=args.samples_per_epoch, schedule=args.schedule,
                      estimator_expectile=args.estimator_expectile)
    if args.components < 1:
        raise InputError("--components", "", "must be >= 1")
    from testbed.predict.model import ModelSpec

    report = run_training(Path(args.data), Path(args.out), cfg=cfg, ablations=args.ablations,
                          spec=ModelSpec(components=args.components))
    print(json.dumps(report["train_s"]), f"-> {args.out}")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from testbed.predict.pipeline import run_evaluation

    s = run_evaluation(Path(args.model), Path(args.data), Path(args.out), split=args.split)
    print(f"{s['test_samples']} {args.split} samples: L2@3s variational "
          f"{s['variational_l2_3s_m']:.2f} m, odometry {s['odometry_l2_3s_m']:.2f} m,"
          f" mixture {s['mixture_l2_3s_m']:.2f} m,"
          f" oracle {s['oracle_l2_3s_m']:.2f} m -> {args.out}/evaluation.md")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from testbed.reports.report import write_report

    page = write_report(Path(args.dir))
    print(f"report: {page}")
    if args.screenshot:
        from testbed.reports.report import screenshot

        print(f"screenshot: {screenshot(page, Path(args.screenshot))}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="testbed", description=__doc__.splitlines()[0] if __doc__ else None)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    run = sub.add_parser("run", help="run one episode")
    run.add_argument("scenario", help="scenario YAML file")
    run.add_argument("--seed", type=int, default=None, help="episode seed (default: the "
                                                             "scenario's)")
    run.add_argument("--mode", choices=[m.value for m in Mode], default=None,
                     help="default: the scenario's assistance.mode")
    run.add_argument("--backend", choices=[b.value for b in Backend], default=None)
    run.add_argument("--out", required=True, help="output directory")
    run.add_argument("--paired", action="store_true",
                     help="run driver-only and assisted from the same seed into "
                          "DIR/driver-only/, DIR/assisted/ and DIR/paired.json")
    run.add_argument("--model", default=None,
                     help="trained predictor file for the co-pilot (default: the "
                          "scenario's assistance.model, else the odometry stand-in)")
    run.set_defaults(func=_cmd_run)
    cal = sub.add_parser("calibrate", help="collision and hazard rates of driver profiles")
    cal.add_argument("scenarios", nargs="+", help="scenario YAML files")
    cal.add_argument("--profiles", nargs="+", default=["attentive", "distracted"],
                     choices=_profiles())
    cal.add_argument("--seeds", type=int, default=50)
    cal.add_argument("--workers", type=int, default=2)
    cal.add_argument("--out", required=True, help="output directory")
    cal.set_defaults(func=_cmd_calibrate)
    pol = sub.add_parser("policy", help="a driving policy through a battery (same files "
                                        "and KPIs as testbed battery)")
    pol.add_argument("battery", help="battery YAML file")
    pol.add_argument("--policy", required=True,
                     help="module:callable (obs -> action), module:factory() or an SB3 "
                          "PPO .zip")
    pol.add_argument("--out", required=True, help="output directory (new or empty)")
    pol.add_argument("--observation", choices=["flat", "dict"], default="flat")
    pol.add_argument("--label", default=None, help="the policy's name in the results")
    pol.add_argument("--model", default=None, help="predictor file of the co-pilot")
    pol.set_defaults(func=_cmd_policy)
    bench = sub.add_parser(
        "bench", help="measure everything: closed-loop real-time factor and tick stages, MPC, "
                      "predictor, battery throughput, against raw simulators",
        description="Without a selector flag: every figure in one run (JSON with machine, "
                    "real_time_factor, tick_ms, budget, ratio_to_raw, mpc, predictor, "
                    "battery, memory, reference, targets; markdown beside it). A selector "
                    "flag measures only that part.")
    bench.add_argument("--out", required=True, help="output JSON file")
    bench.add_argument("--quick", action="store_true", help="a short run (smoke test)")
    bench.add_argument("--sensors", action="store_true",
                       help="measure the sensor suite with the three cameras instead")
    bench.add_argument("--predictor", action="store_true",
                       help="measure one online prediction at batch 1 instead")
    bench.add_argument("--model", default=None,
                       help="predictor model file (default: the shipped model; with "
                            "--predictor alone: an untrained model)")
    bench.add_argument("--battery", action="store_true",
                       help="battery throughput with 1 and 2 workers (parallel efficiency)")
    bench.add_argument("--battery-file", default=None,
                       help="battery to measure (default: the default battery)")
    bench.add_argument("--mpc", action="store_true",
                       help="measure the MPC solvers on recorded driver-only ticks instead")
    bench.add_argument("--envs", action="store_true",
                       help="gymnasium environment steps/s per backend, with and without "
                            "cameras, against raw highway-env intersection-v2")
    bench.add_argument("--max-ticks", type=int, default=400,
                       help="recorded ticks solved per configuration (--mpc)")
    bench.set_defaults(func=_cmd_bench)
    pe = sub.add_parser("paired-eval", help="driver-only against assisted over scenario "
                                            "seeds: prevented, induced, nuisance rates")
    _seed_runs(pe, seed_start=0, name=None, model_help="trained predictor for the co-pilot "
               "(turns the cameras on; default: the odometry stand-in)")
    pe.add_argument("--cameras", action="store_true", help="render the cameras too")
    pe.add_argument("--gate", action="append", default=[], metavar="NAME=VALUE",
                    help=f"override a gate setting ({', '.join(_GATE_FIELDS)}); repeatable")
    pe.set_defaults(func=_cmd_paired_eval)
    tg = sub.add_parser("tune-gate", help="replay gate settings over shadow-run driver-only "
                                          "episodes of validation seeds: nuisance and lead")
    _seed_runs(tg, seed_start=100, name="gate_tuning",
               model_help="trained predictor (turns the cameras on)")
    tg.add_argument("--lead-min", type=float, default=1.0,
                    help="lead [s] of the first intervention that counts as in time")
    tg.add_argument("--check", type=int, default=3,
                    help="frontier settings run in closed loop on the driver-only "
                         "collisions beside the default (0: pick by the replay alone)")
    tg.set_defaults(func=_cmd_tune_gate)
    renders = sub.add_parser("renders", help="camera contact sheets of every library "
                                             "intersection and weather")
    renders.add_argument("--out", required=True, help="output directory")
    renders.add_argument("--seed", type=int, default=0)
    renders.set_defaults(func=_cmd_renders)
    bat = sub.add_parser("battery", help="run a scenario battery (paired by default): "
                                         "episodes.parquet, kpis.json, report.html")
    bat.add_argument("battery", help="battery YAML file")
    bat.add_argument("--out", required=True, help="output directory")
    bat.add_argument("--workers", type=int, default=1, help="episodes run at once")
    bat.add_argument("--executor", choices=("local", "ray"), default="local",
                     help="local processes (default) or a Ray cluster")
    bat.add_argument("--address", default=None,
                     help="Ray cluster address (--executor ray; default: a local "
                          "instance on loopback)")
    bat.add_argument("--resume", action="store_true",
                     help="continue a battery that was interrupted in --out")
    bat.add_argument("--model", default=None,
                     help="predictor model of the assisted episodes (default: the "
                          "battery's model key)")
    bat.add_argument("--only", nargs="+", default=None, metavar="KEY",
                     help="run only these units (JOBID-MODE, as in episodes.parquet)")
    bat.add_argument("--no-report", action="store_true", help="skip report.html")
    bat.set_defaults(func=_cmd_battery)
    reg = sub.add_parser("regress", help="compare a battery's KPIs with a baseline; exit "
                                         "1 on a regression")
    reg.add_argument("dir", help="battery output folder (testbed battery --out)")
    reg.add_argument("--baseline", required=True, help="baseline JSON file")
    reg.add_argument("--update", action="store_true",
                     help="rewrite the baseline from DIR instead of comparing")
    reg.add_argument("--mode", choices=("auto", "exact", "stat"), default="auto",
                     help="exact: counts must be equal (same code, model, battery and "
                          "seeds); stat: Fisher exact tests; auto (default): exact when "
                          "the fingerprint is unchanged")
    reg.add_argument("--alpha", type=float, default=0.05, help="test level (stat mode)")
    reg.add_argument("--verbose", action="store_true", help="print every check")
    reg.set_defaults(func=_cmd_regress)
    ds = sub.add_parser("dataset", help="predictor training samples from logs or a battery")
    ds.add_argument("source", help="a directory of episode logs, one .mcap, or a battery "
                                   ".yaml (its episodes are run first, driver-only)")
    ds.add_argument("--out", required=True, help="dataset directory")
    ds.add_argument("--every-s", type=float, default=0.5, help="time between samples [s]")
    ds.add_argument("--image-size", default=None, help="resize images to WxH (default: "
                                                         "as logged)")
    ds.add_argument("--no-images", action="store_true", help="leave the cameras out")
    ds.add_argument("--shard-size", type=int, default=1024, help="samples per shard")
    ds.add_argument("--workers", type=int, default=2, help="worker processes")
    ds.add_argument("--overwrite", action="store_true",
                    help="replace a different dataset already in --out")
    ds.set_defaults(func=_cmd_dataset)
    tr = sub.add_parser("train", help="train the trajectory predictor and its confidence "
                                      "estimator on a dataset")
    tr.add_argument("--data", required=True, help="dataset directory (testbed dataset)")
    tr.add_argument("--out", required=True, help="model file to write (.pt)")
    tr.add_argument("--epochs", type=int, default=40)
    tr.add_argument("--batch-size", type=int, default=256)
    tr.add_argument("--lr", type=float, default=3e-3, help="(peak) Adam learning rate")
    tr.add_argument("--schedule", choices=("onecycle", "constant"), default="onecycle",
                    help="learning-rate schedule over all epochs")
    tr.add_argument("--estimator-expectile", type=float, default=0.5,
                    help="tau of the confidence estimator's asymmetric L2 (0.5: plain L2)")
    tr.add_argument("--patience", type=int, default=6, help="early-stopping epochs")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    tr.add_argument("--components", type=int, default=3, help="mixture components K")
    tr.add_argument("--samples-per-epoch", type=int, default=None,
                    help="samples drawn per epoch (default: the whole split)")
    tr.add_argument("--ablations", action="store_true",
                    help="also train one variant per removed input (Table I)")
    tr.set_defaults(func=_cmd_train)
    ev = sub.add_parser("evaluate", help="the paper's evaluation on a held-out split")
    ev.add_argument("--model", required=True, help="model file")
    ev.add_argument("--data", required=True, help="dataset directory")
    ev.add_argument("--out", required=True, help="output directory")
    ev.add_argument("--split", choices=("val", "test"), default="test",
                    help="held-out split to evaluate on: val for model choices, test for "
                         "the reported figures (default)")
    ev.set_defaults(func=_cmd_evaluate)
    rep = sub.add_parser("report", help="(re)write a battery's self-contained HTML report "
                                        "DIR/report.html")
    rep.add_argument("dir", help="battery output folder (testbed battery ... --out DIR)")
    rep.add_argument("--screenshot", default=None, metavar="PNG",
                     help="also save a full-page screenshot taken in headless Chromium")
    rep.set_defaults(func=_cmd_report)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # A SUMO crash prints where it happened (the battery runner isolates such crashes and
    # reports them per episode), on a copy of stderr's descriptor; a stderr without one
    # (captured) has no such report.
    with contextlib.suppress(AttributeError, ValueError, OSError):
        report_crashes_to(os.dup(sys.stderr.fileno()))
    try:
        return int(args.func(args))
    except InputError as exc:
        print(f"testbed: error: {exc}", file=sys.stderr)
        return 2
    except SimulationError as exc:
        print(f"testbed: simulation failed: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
