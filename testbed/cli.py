"""The ``testbed`` command line.

Exit codes: 0 success, 1 the simulation failed, 2 bad input (one message naming the file
and field; nothing written to ``--out``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from testbed.errors import InputError, SimulationError
from testbed.scenario import Backend, Mode


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.print_usage(sys.stderr)
        print(f"testbed: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _cmd_run(args: argparse.Namespace) -> int:
    from testbed.loop.episode import run_episode
    from testbed.loop.outputs import write_outputs
    from testbed.loop.setup import prepare

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError("--out", "", f"{out} exists and is not a directory")
    setup = prepare(Path(args.scenario), seed=args.seed,
                    mode=Mode(args.mode) if args.mode else None,
                    backend=Backend(args.backend) if args.backend else None)
    out.mkdir(parents=True, exist_ok=True)
    # The log is written while the episode runs: .episode.mcap.partial until it finished.
    result = run_episode(setup, log_path=out / "episode.mcap")
    write_outputs(setup, result, out)
    s = result.summary
    print(f"{s['scenario']} seed {s['seed']} ({s['driver_profile']}, {s['manoeuvre']}): "
          f"{s['outcome']}" + (f" with {s['collision_with']}" if s["collision_with"] else "")
          + f", min TTC {s['min_ttc_s']} s, {s['duration_s']} s, {s['distance_m']} m")
    print(f"results in {out}/ (summary.json, episode.mcap, trace.csv, trajectory.png)")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from testbed.bench import run_bench

    run_bench(Path(args.out), quick=args.quick)
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from testbed.battery.calibrate import calibrate

    for s in args.scenarios:
        if not Path(s).is_file():
            raise InputError(s, "", "scenario file not found")
    if args.seeds < 1 or args.workers < 1:
        raise InputError("--seeds/--workers", "", "must be >= 1")
    calibrate(args.scenarios, args.profiles, args.seeds, args.workers, Path(args.out))
    print((Path(args.out) / "drivers.md").read_text())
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
    run.set_defaults(func=_cmd_run)
    cal = sub.add_parser("calibrate", help="collision and hazard rates of driver profiles")
    cal.add_argument("scenarios", nargs="+", help="scenario YAML files")
    cal.add_argument("--profiles", nargs="+", default=["attentive", "distracted"])
    cal.add_argument("--seeds", type=int, default=50)
    cal.add_argument("--workers", type=int, default=2)
    cal.add_argument("--out", required=True, help="output directory")
    cal.set_defaults(func=_cmd_calibrate)
    bench = sub.add_parser("bench", help="measure closed-loop speed against raw libsumo")
    bench.add_argument("--out", required=True, help="output JSON file")
    bench.add_argument("--quick", action="store_true", help="a short run (smoke test)")
    bench.set_defaults(func=_cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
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
