"""The command line: `python -m app [options]` plays a match; `settings`, `diagram`, `eval`,
`tournament`, `tune`, `calibrate`, `plot`.

Settings are loaded here, once, and the typed `Settings` is passed down. Every bad input ends
in one stderr line starting `error: ` and exit code 2, with nothing written: report and output
files are written only at the end, atomically (`write_json_atomic`).

SIGINT (Ctrl-C) and SIGTERM end a command the same way, at once: a match writes its `--report`
so far (`interrupted` true), an eval, ablation or tournament its finished rows (`interrupted`
true, the `cancelled` seeds, variants or matches), each file atomically; the exit code is 130.
The pools' workers leave the signal to this process, which terminates them. A second signal
while the command winds down is ignored, so that the files get written (SIGKILL stops at once
and writes nothing).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import NoReturn, get_args

from app.commands.usage import (  # noqa: F401  (the exit codes and errors: app.cli's API)
    EXIT_BACKEND_LOST,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    UsageError,
    positive_int,
)
from app.files import replace_atomically, write_json_atomic, write_text_atomically
from settings import Settings, SettingsError, json_schema, load_settings, to_json, to_toml
from settings.opponent import opponent_settings
from settings.realism import PROFILES as REALISM_PROFILES


DIAGRAM_FORMATS = ("mermaid", "dot", "svg", "png")
COMMANDS = ("settings", "diagram", "eval", "tournament", "tune", "calibrate", "preflight",
            "plot")
# Option dests that feed the settings (see settings.CLI_OPTIONS), plus the files around them.
SETTINGS_OPTIONS = ("team", "seed", "backend", "gui", "duration", "strategy",
                    "opponent", "opponent_config", "opponent_overrides", "profile", "fault")
COMMON_OPTIONS = SETTINGS_OPTIONS + ("config", "overrides", "report")
VIEW_OPTIONS = ("record", "record_fps", "log")  # a match's video and Rerun log (app.viz)
INTERRUPTS = (signal.SIGINT, signal.SIGTERM)  # end a command as Ctrl-C does


# --- entry ----------------------------------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> int:
    """Parse, load the settings once, dispatch; returns the exit code (130 when SIGINT or
    SIGTERM interrupted the command)."""
    with _signals_interrupt():
        try:
            args = build_parser().parse_args(argv)
            return _dispatch(args)
        except (SettingsError, UsageError) as exc:
            return _fail(str(exc))
        except KeyboardInterrupt as exc:
            print(f"interrupted by {exc.args[0] if exc.args else 'SIGINT'}", file=sys.stderr)
            return EXIT_INTERRUPTED
        except BrokenPipeError:  # e.g. `python -m app settings | head`: the reader left
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return EXIT_OK


@contextlib.contextmanager
def _signals_interrupt() -> Iterator[None]:
    """While entered (in the main thread), the first SIGINT or SIGTERM raises
    KeyboardInterrupt('SIGINT' or 'SIGTERM'); later ones are ignored, so that cancelling,
    terminating the workers and writing what finished are not cut short. A signal ignored
    when we start (SIGINT in a shell's background job) stays ignored; the handlers of before
    come back on exit (tests call main in-process)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired: list[int] = []

    def interrupt(signum: int, frame) -> None:
        if fired:  # winding down already
            return
        fired.append(signum)
        raise KeyboardInterrupt(signal.Signals(signum).name)

    before = {s: signal.getsignal(s) for s in INTERRUPTS}
    before = {s: h for s, h in before.items() if h not in (signal.SIG_IGN, None)}
    for s in before:
        signal.signal(s, interrupt)
    try:
        yield
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)


def _dispatch(args: argparse.Namespace) -> int:
    command = args.command
    if command is not None:
        _reject(args, VIEW_OPTIONS, command)
    if command == "plot":
        _reject(args, COMMON_OPTIONS, "plot")
        from app.viz.plot import PlotError, run_plot

        try:
            return run_plot(args.file, args.out, args.format)
        except PlotError as exc:
            return _fail(str(exc))
    if command == "diagram":
        _reject(args, COMMON_OPTIONS, "diagram")
        out = _output_path(args.out, "--out") if args.out else None
        return run_diagram(args.format, out)
    if command == "settings":
        _reject(args, ("report",), "settings")
        settings = _load(args)
        if args.schema:
            text = json.dumps(json_schema(), indent=2) + "\n"
        else:
            text = to_json(settings) if args.format == "json" else to_toml(settings)
        sys.stdout.write(text)
        return EXIT_OK
    if command == "eval":
        _reject(args, ("seed", "report"), "eval (use --seeds A:B and --out FILE)")
        out = _output_path(args.out, "--out")
        settings = _load(args)
        reports = _reports_folder(args.reports) if args.reports else None
        if getattr(args, "faults_table", False):
            if args.engine != "local" or args.address is not None or getattr(args, "ablate",
                                                                              False):
                raise UsageError("--faults runs on --engine local only, without --ablate")
            return run_fault_table(settings, args.seeds, args.workers or 1, out, reports)
        if getattr(args, "ablate", False):
            if args.engine != "local" or args.address is not None:
                raise UsageError("--ablate runs on --engine local only")
            return run_ablation(settings, args.seeds, args.workers or 1, out, reports)
        return run_eval(settings, args.seeds, args.workers, out, args.engine, args.address,
                        reports)
    if command == "tune":
        _reject(args, ("seed", "report"), "tune (use --seeds A:B and --out FILE)")
        from app.commands import tune

        return tune.main(args, _load(args), _output_path(args.out, "--out"))
    if command == "tournament":
        _reject(args, ("seed", "report", "team", "strategy", "opponent", "opponent_config",
                       "opponent_overrides"),
                "tournament (it chooses sides and strategies; --set applies to both robots)")
        out = _output_path(args.out, "--out") if args.out else None
        settings = _load(args)
        both = settings.opponent.model_copy(update={"config": getattr(args, "config", None),
                                                    "overrides": list(getattr(args, "overrides",
                                                                              None) or [])})
        settings = settings.model_copy(update={"opponent": both})
        return run_tournament(settings, args.strategies, args.seeds, args.workers, out)
    if command == "calibrate":
        _reject(args, ("report",), "calibrate (use --out FILE.toml)")
        out = _output_path(args.out, "--out") if args.out else None
        return run_calibrate(_load(args), out)
    if command == "preflight":
        _reject(args, ("report",), "preflight")
        settings = _load(args)
        if not _given(args, "backend"):  # the lab's robot unless told otherwise
            settings = settings.model_copy(update={"backend": "franka"})
        return run_preflight(settings)
    report = _output_path(args.report, "--report") if _given(args, "report") else None
    settings = _load(args)
    return run_match(settings, report, _observers(args, settings, report is not None))


def _observers(args: argparse.Namespace, settings: Settings, trace: bool) -> list:
    """The match's observers (app.viz) for --record, --log and --report's traces."""
    from app.viz.setup import VizError, observers

    def path(name: str) -> Path | None:
        return _output_path(getattr(args, name), f"--{name}") if _given(args, name) else None

    try:
        return observers(settings, record=path("record"), log=path("log"), trace=trace,
                         record_fps=getattr(args, "record_fps", None))
    except VizError as exc:
        raise UsageError(str(exc)) from None


def _load(args: argparse.Namespace) -> Settings:
    config = getattr(args, "config", None)
    overrides = getattr(args, "overrides", None) or []
    cli = {name: getattr(args, name, None) for name in SETTINGS_OPTIONS}
    settings = load_settings(config, overrides, cli=cli)
    theirs = opponent_settings(settings)  # the opponent's own settings fail now, not mid-match
    _check_strategy(settings, "")
    if theirs is not None:
        _check_strategy(theirs, "opponent: ")
    return settings


def _check_strategy(settings: Settings, prefix: str) -> None:
    """Build the settings' strategy once, so that a bad `strategy.params` value (a strategy
    raises ValueError naming it) is a settings error now, not a traceback mid-match."""
    from states.strategies import get_strategy

    try:
        get_strategy(settings.strategy.name)(settings)
    except ValueError as exc:
        raise SettingsError([f"{prefix}{exc}"]) from None


# --- the commands (the lead wires each to its implementation with a one-line change) ----------


def run_match(settings: Settings, report_path: Path | None, observers: list | None = None) -> int:
    """Play one match; write the run report to `report_path` (atomically) when given.
    `observers`: app.viz observer factories (video, Rerun log, report traces).

    Exit 0 when the match ran to its end, whatever the score. Interrupted (SIGINT, SIGTERM):
    the report so far, `interrupted` true (app.match.report.interrupted_report), exit 130."""
    from app.match import MatchProgress, play, summary_line
    from app.match.wiring import MatchInterrupted
    from app.backends.base import BackendUnavailable
    from states.robot import BackendError

    from app.viz.observe import ObserverError

    try:
        report = play(settings, MatchProgress(settings.match.duration_s), observers)
    except MatchInterrupted as exc:
        report = exc.report
    except (BackendError, BackendUnavailable) as exc:
        return _fail(f"backend {settings.backend}: {exc}")
    except ObserverError as exc:  # the match ran, its video or log could not be written
        return _fail(f"--record/--log: {exc}")
    if report_path is not None:
        write_json_atomic(report_path, report)
    if report.get("interrupted"):
        kept = f"; the report so far is in {report_path}" if report_path is not None else ""
        print(f"{report['error']} at {report['elapsed_s']:.1f} s of match time (its last "
              f"transition){kept}", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(summary_line(report))
    if report.get("error"):  # the backend went away mid-match: the report says how far it got
        print(f"error: backend {settings.backend}: {report['error']}", file=sys.stderr)
        return EXIT_BACKEND_LOST
    return 0


def run_diagram(fmt: str, out: Path | None) -> int:
    """Export the state diagram as `fmt` to `out` (stdout when None)."""
    from states.diagram import DiagramError, export

    try:
        data = export(fmt)
    except DiagramError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if out is None:
        if isinstance(data, bytes):
            if sys.stdout.isatty():
                print(f"error: {fmt} is binary: give --out FILE", file=sys.stderr)
                return EXIT_USAGE
            sys.stdout.buffer.write(data)
        else:
            sys.stdout.write(data if data.endswith("\n") else data + "\n")
        return 0
    if isinstance(data, bytes):
        replace_atomically(out, lambda tmp: Path(tmp).write_bytes(data))
    else:
        write_text_atomically(out, data)
    return 0


def run_eval(settings: Settings, seeds: range, workers: int | None, out: Path,
             engine: str = "local", address: str | None = None,
             reports: Path | None = None) -> int:
    """Play one match per seed on `engine` (`workers` processes, or Ray's CPUs); write the
    eval JSON to `out` (and each match's run report into the folder `reports`, made here if
    missing). Interrupted: what finished is written, exit 130."""
    from app.commands import engines
    from app.commands import eval as evaluation

    try:
        chosen = engines.make(engine, workers, address)
        if reports is not None:
            reports.mkdir(exist_ok=True)
        with chosen:
            result = evaluation.run(settings, seeds, workers or 1, engine=chosen,
                                    reports=reports)
    except engines.EngineError as exc:
        raise UsageError(str(exc)) from None
    write_json_atomic(out, result)
    print(evaluation.table(result))
    return EXIT_INTERRUPTED if result.get("interrupted") else EXIT_OK


def run_fault_table(settings: Settings, seeds: range, workers: int, out: Path,
                    reports: Path | None = None) -> int:
    """The fault table (app.commands.fault_table): every fault and a baseline, both teams."""
    from app.commands import fault_table

    rows = fault_table.table_rows(list(settings.faults))
    n = len(seeds) * len(fault_table.TEAMS) * (len(rows) + 1)
    print(f"fault table: {len(rows)} faults + baseline x {len(seeds)} seeds x 2 teams = {n} "
          "matches", file=sys.stderr)
    if reports is not None:
        reports.mkdir(exist_ok=True)
    result = fault_table.run(settings, seeds, workers, reports)
    write_json_atomic(out, result)
    print(fault_table.table(result))
    return EXIT_INTERRUPTED if result.get("interrupted") else EXIT_OK


def run_ablation(settings: Settings, seeds: range, workers: int, out: Path,
                 reports: Path | None = None) -> int:
    """The eval of the nominal arena, each realism effect alone and all (app.commands.ablation);
    with `reports`, each match's run report in the folder's subfolder of its variant."""
    from app.commands import ablation

    try:
        variants = ablation.variants(settings)
    except ablation.AblationError as exc:
        raise UsageError(str(exc)) from None
    print(f"ablation: {len(variants)} variants x {len(seeds)} seeds", file=sys.stderr)
    if reports is not None:
        reports.mkdir(exist_ok=True)
    result = ablation.run(settings, seeds, workers, reports=reports)
    write_json_atomic(out, result)
    print(ablation.table(result))
    return EXIT_INTERRUPTED if result.get("interrupted") else EXIT_OK


def run_preflight(settings: Settings) -> int:
    """One line per check, printed as it is known; exit 1 when any check failed."""
    from app.commands import preflight

    if settings.backend not in ("franka", "franka-sim"):
        return _fail(f"preflight checks the lab's path: --backend franka or franka-sim (got "
                     f"{settings.backend})")
    checks = preflight.preflight(settings, emit=lambda c: print(c.line(), flush=True))
    return preflight.exit_code(checks)


def run_calibrate(settings: Settings, out: Path | None) -> int:
    """Calibrate the camera mount alone; print it; write it as a settings file to `out`."""
    from app.commands import calibrate
    from app.backends.base import BackendUnavailable
    from states.robot import BackendError

    try:
        result = calibrate.calibrate(settings)
    except (BackendError, BackendUnavailable) as exc:
        return _fail(f"backend {settings.backend}: {exc}")
    print(calibrate.summary(result))
    if "estimate" not in result:
        return 1
    if out is not None:
        try:
            text = calibrate.settings_toml(result, settings)
        except ValueError as exc:
            return _fail(f"calibration out of the settings' range, {out} not written: {exc}")
        write_text_atomically(out, text)
    return 0


def run_tournament(settings: Settings, strategies: list[str], seeds: range, workers: int,
                   out: Path | None) -> int:
    """Every ordered pair of strategies head to head, each seed on both sides. Interrupted:
    what finished is written, exit 130."""
    from app.commands import tournament

    result = tournament.run(settings, strategies, seeds, workers)
    if out is not None:
        write_json_atomic(out, result)
    print(tournament.table(result))
    return EXIT_INTERRUPTED if result.get("interrupted") else EXIT_OK


# --- output files ---------------------------------------------------------------------------




def _reports_folder(value: str) -> Path:
    """--reports: a folder (made at the start if missing) in an existing, writable one."""
    path = Path(value)
    if path.exists() and not path.is_dir():
        raise UsageError(f"--reports {value!r}: is a file, expected a folder")
    _output_path(str(path / "report.json") if path.is_dir() else value, "--reports")
    return path


def _output_path(value: str, flag: str) -> Path:
    """A file we will write at the end: its folder must exist now, so nothing fails late."""
    path = Path(value)
    if path.is_dir():
        raise UsageError(f"{flag} {value!r}: is a folder, expected a file name")
    folder = path.parent
    if not folder.is_dir():
        raise UsageError(f"{flag} {value!r}: folder '{folder}' does not exist")
    if not os.access(folder, os.W_OK):
        raise UsageError(f"{flag} {value!r}: folder '{folder}' is not writable")
    return path


# --- parsing --------------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: `error: <message>` and exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"error: {_one_line(message)} (see {self.prog} --help)\n")


def parse_seeds(text: str) -> range:
    """'A:B' -> range(A, B): seeds A up to B-1, with 0 <= A < B."""
    start, sep, stop = text.partition(":")
    try:
        if not sep:
            raise ValueError
        a, b = int(start), int(stop)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected A:B (e.g. 0:20), got {text!r}") from None
    if not 0 <= a < b:
        raise argparse.ArgumentTypeError(f"{text!r}: need 0 <= A < B (seeds A to B-1)")
    return range(a, b)


def _strategies(text: str) -> list[str]:
    """'seed,tower' -> ['seed', 'tower']: registered strategy names, none repeated."""
    from settings.model import StrategySettings

    known = get_args(StrategySettings.model_fields["name"].annotation)
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in known]
    if not names or bad:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected comma-separated strategies from {', '.join(known)}")
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"{text!r}: a strategy is named twice")
    return names


def _choices(field: str) -> tuple[str, ...]:
    return get_args(Settings.model_fields[field].annotation)


def _add_common(parser: argparse.ArgumentParser, skip: Sequence[str] = ()) -> None:
    """The options that feed the settings; all default to 'not given' (argparse.SUPPRESS), so
    the same option may stand before or after the command name."""
    g = parser.add_argument_group("match options (override --config, APP_* and --set)")
    q = argparse.SUPPRESS
    g.add_argument("--team", choices=_choices("team"), default=q, help="which side we play")
    if "seed" not in skip:
        g.add_argument("--seed", type=int, metavar="N", default=q, help="arena seed")
    g.add_argument("--backend", choices=_choices("backend"), default=q, help="robot backend")
    g.add_argument("--gui", action="store_true", default=q, help="open the PyBullet window")
    g.add_argument("--duration", type=float, metavar="S", default=q, help="match length [s]")
    g.add_argument("--strategy", metavar="NAME", default=q, help="strategy name")
    g.add_argument("--opponent", metavar="NAME|still|absent", default=q,
                   help="the other team's Panda: plays strategy NAME head to head, stands "
                        "still (default) or is absent")
    g.add_argument("--opponent-config", dest="opponent_config", metavar="FILE", default=q,
                   help="TOML file of the opponent's own settings")
    g.add_argument("--opponent-set", dest="opponent_overrides", action="append",
                   metavar="dotted.key=value", default=q,
                   help="override one of the opponent's own settings (repeatable)")
    g.add_argument("--profile", choices=REALISM_PROFILES, default=q,
                   help="realism profile of the simulated arena (= realism.profile; explicit "
                        "realism fields win)")
    g.add_argument("--fault", dest="fault", action="append", metavar="NAME@T[:ARGS]",
                   default=q, help="inject a fault into the simulated match (repeatable; "
                                   "settings.faults lists the forms)")
    s = parser.add_argument_group("settings sources (later wins)")
    s.add_argument("--config", metavar="FILE", default=q, help="TOML settings file")
    s.add_argument("--set", dest="overrides", action="append", metavar="dotted.key=value",
                   default=q, help="override one setting (repeatable); value parsed as TOML")
    if "report" not in skip:
        parser.add_argument("--report", metavar="FILE", default=q,
                            help="write the run report (JSON) here at the end")


def build_parser() -> argparse.ArgumentParser:
    """The whole command line; `command` is None for a match."""
    parser = _Parser(
        prog="python -m app",
        description="Play the MEAM 5200 pick-and-place match with a (simulated) Franka Panda. "
                    "Settings: defaults < --config FILE < APP_* env (nested with __) "
                    "< --set < options.",
    )
    _add_common(parser)
    v = parser.add_argument_group("seeing the match (app.viz)")
    v.add_argument("--record", metavar="FILE.mp4", default=argparse.SUPPRESS,
                   help="write a video of the match (H.264, overview + wrist camera)")
    v.add_argument("--record-fps", type=float, metavar="N", default=argparse.SUPPRESS,
                   help="video frames per second of match time (default 10)")
    v.add_argument("--log", metavar="FILE.rrd", default=argparse.SUPPRESS,
                   help="write a Rerun flight recording (needs the [viz] extra)")
    sub = parser.add_subparsers(dest="command",
                                metavar="{settings,diagram,eval,tournament,tune,calibrate,plot}",
                                parser_class=_Parser)
    p = sub.add_parser("settings", help="print the effective settings or their JSON schema")
    p.add_argument("--format", choices=("toml", "json"), default="toml")
    p.add_argument("--schema", action="store_true", help="print the JSON schema instead")
    _add_common(p, skip=("report",))
    p = sub.add_parser("diagram", help="export the state diagram")
    p.add_argument("--format", choices=DIAGRAM_FORMATS, default="mermaid")
    p.add_argument("--out", metavar="FILE", help="write here instead of standard output")
    p = sub.add_parser("eval", help="play many seeds and write the aggregate")
    p.add_argument("--seeds", type=parse_seeds, required=True, metavar="A:B",
                   help="seeds A to B-1")
    _add_engine(p)
    p.add_argument("--out", metavar="FILE", required=True, help="eval JSON (written at the end)")
    p.add_argument("--reports", metavar="DIR", default=None,
                   help="also write each match's run report there, as TEAM_seedN.json (the "
                        "folder is made if missing; with Ray, on each node's disk; with --ablate, "
                        "in one subfolder per variant)")
    p.add_argument("--ablate", action="store_true",
                   help="play the nominal arena, each realism effect alone and all together; "
                        "print the table")
    p.add_argument("--faults", dest="faults_table", action="store_true",
                   help="play the fault table: each fault (the default table, or each --fault "
                        "given) against a baseline without it, both teams; print the table")
    _add_common(p, skip=("seed", "report"))
    p = sub.add_parser("tournament", help="every ordered pair of strategies head to head")
    p.add_argument("--strategies", type=_strategies, required=True, metavar="A,B",
                   help="comma-separated strategy names (every ordered pair, self-play too)")
    p.add_argument("--seeds", type=parse_seeds, required=True, metavar="A:B",
                   help="seeds A to B-1, each played on both sides")
    p.add_argument("--workers", type=positive_int, default=1, metavar="N", help="processes (>= 1)")
    p.add_argument("--out", metavar="FILE", help="tournament JSON (written at the end)")
    _add_common(p, skip=("seed", "report"))
    p = sub.add_parser("tune", help="search strategy parameters with Optuna (extra 'cluster')")
    from app.commands.tune import add_arguments

    add_arguments(p, parse_seeds)
    _add_engine(p)
    _add_common(p, skip=("seed", "report"))
    p = sub.add_parser("calibrate", help="estimate the wrist camera's mount (hand-eye) alone")
    p.add_argument("--out", metavar="FILE.toml", help="write the estimate as a settings file")
    _add_common(p, skip=("report",))
    p = sub.add_parser("preflight", help="the competition-day check at the lab (bridge, team, "
                       "joints, gripper, camera, mount, static blocks)")
    _add_common(p, skip=("report",))
    p = sub.add_parser("plot", help="a figure of a run report, an eval or a tournament file")
    p.add_argument("file", metavar="FILE.json", help="a run report (--report), eval or "
                   "tournament output")
    p.add_argument("--out", metavar="FILE", help="figure file (default: FILE with the format's "
                   "extension)")
    p.add_argument("--format", choices=("png", "svg", "pdf"),
                   help="figure format (default: from --out's extension, else png)")
    return parser


def _add_engine(p: argparse.ArgumentParser) -> None:
    """Where the matches run (app/commands/engines.py)."""
    p.add_argument("--workers", type=positive_int, default=None, metavar="N",
                   help="local processes (default 1), or the CPUs of a Ray started here "
                        "(default all cores)")
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="local process pool, or Ray tasks (extra 'cluster')")
    p.add_argument("--address", metavar="auto|HOST:PORT", default=None,
                   help="a running Ray cluster (default: start Ray on this machine)")


def _given(args: argparse.Namespace, name: str) -> bool:
    return getattr(args, name, None) is not None


def _reject(args: argparse.Namespace, names: Sequence[str], command: str) -> None:
    """Options given before a command that does not use them are errors, not silently dropped."""
    for name in names:
        if _given(args, name):
            flag = "--set" if name == "overrides" else "--" + name.replace("_", "-")
            raise UsageError(f"{flag} does not apply to {command}")


def _fail(message: str) -> int:
    print(f"error: {_one_line(message)}", file=sys.stderr)
    return EXIT_USAGE


def _one_line(text: str) -> str:
    return " ".join(str(text).split())
