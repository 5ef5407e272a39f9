"""Interruptions lose nothing: SIGINT or SIGTERM during a match, an eval or a tournament leaves
the finished rows and a report marked interrupted, each file whole, exit 130, no worker left."""

from __future__ import annotations

import io
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import app.match
from app import cli
from app.commands import ablation, tournament
from app.files import replace_atomically
from app.match import wiring
from app.match.report import interrupted_report
from settings import load_settings
from settings.model import Settings

ROOT = Path(__file__).resolve().parents[1]
DEADLINE_S = 120.0  # [s] the longest any wait on a child may take (the machine is shared)
GONE_S = 10.0  # [s] for the workers to be gone once their parent exited
POLL_S = 0.01  # [s] sleep step of the in-process stand-ins, so a signal lands between two steps
SIGNAL_WAIT_S = 5.0  # [s] for a signal sent to this very process to be handled
SHORT_MATCH_S = "8"  # [s] match time: a match of a few seconds of wall time


# --- in process -----------------------------------------------------------------------------


def _wait_for_interrupt() -> None:
    """Sleep in short steps until a signal interrupts; fail (not hang) if none comes."""
    end = time.monotonic() + SIGNAL_WAIT_S
    while time.monotonic() < end:
        time.sleep(POLL_S)
    pytest.fail(f"no KeyboardInterrupt within {SIGNAL_WAIT_S:.0f} s")


def test_main_ends_on_sigterm_with_130_ignores_a_second_signal_and_restores_the_handlers(
        monkeypatch, capsys):
    """In main, SIGTERM raises KeyboardInterrupt('SIGTERM'); a second signal while winding down
    is ignored; main's exit code says interrupted and the handlers of before come back."""

    def caller_s(signum, frame) -> None:  # a caller's own handler (and pytest kept alive)
        seen.append(f"caller's {signum}")

    seen: list[str] = []
    old = signal.signal(signal.SIGTERM, caller_s)

    def dispatch(args):
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            _wait_for_interrupt()
        except KeyboardInterrupt as exc:
            seen.append(str(exc))
        os.kill(os.getpid(), signal.SIGINT)  # while the command winds down: ignored
        time.sleep(10 * POLL_S)
        raise KeyboardInterrupt(seen[0])  # the command ends as an interrupted one does

    monkeypatch.setattr(cli, "_dispatch", dispatch)
    try:
        before = {s: signal.getsignal(s) for s in cli.INTERRUPTS}
        assert cli.main(["settings"]) == cli.EXIT_INTERRUPTED
        assert {s: signal.getsignal(s) for s in cli.INTERRUPTS} == before
    finally:
        signal.signal(signal.SIGTERM, old)
    assert seen == ["SIGTERM"]
    assert capsys.readouterr().err == "interrupted by SIGTERM\n"


def test_a_signal_during_an_atomic_write_acts_once_the_file_is_whole(tmp_path):
    """A SIGTERM that comes while a file is written is raised after the move: the file holds
    all its text and no temporary file is left."""
    path = tmp_path / "out.json"

    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write("first half, ")
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(10 * POLL_S)  # a handler not held would raise here
            f.write("second half")

    def interrupt(signum, frame) -> None:
        raise KeyboardInterrupt("SIGTERM")

    old = signal.signal(signal.SIGTERM, interrupt)
    try:
        with pytest.raises(KeyboardInterrupt, match="SIGTERM"):
            replace_atomically(path, write)
        assert signal.getsignal(signal.SIGTERM) is interrupt, "the handler of before, back"
    finally:
        signal.signal(signal.SIGTERM, old)
    assert path.read_text() == "first half, second half"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_an_interrupted_match_writes_its_report_so_far_and_exits_130(monkeypatch, tmp_path,
                                                                     capsys):
    """run_match: a match that play reports interrupted gets its partial report written (the
    signal named in error and stop_reason) and exit 130, no summary line."""
    transitions = [{"t": 0.0, "source": "Idle", "dest": "Calibrate", "trigger": "start"},
                   {"t": 31.5, "source": "Calibrate", "dest": "Static_Scan", "trigger": "ok"}]

    def play(settings, progress=None, observers=None):
        report = interrupted_report(settings, "interrupted by SIGTERM", transitions,
                                    {"static": 1, "dynamic": 0}, time.perf_counter())
        raise wiring.MatchInterrupted(report)

    monkeypatch.setattr(app.match, "play", play)
    path = tmp_path / "run.json"
    assert cli.run_match(Settings(seed=7), path) == cli.EXIT_INTERRUPTED
    report = json.loads(path.read_text())
    assert report["interrupted"] is True and report["seed"] == 7 and report["team"] == "blue"
    assert report["error"] == report["stop_reason"] == "interrupted by SIGTERM"
    assert report["elapsed_s"] == 31.5 and report["final_state"] == "Static_Scan"
    assert report["transitions"] == transitions and report["score"] is None
    out, err = capsys.readouterr()
    assert out == "" and "interrupted by SIGTERM at 31.5 s" in err and str(path) in err


def _interrupting_match(stop_at: tuple):
    """A tournament worker that scores 1 - 0 and is interrupted at the job `stop_at`."""

    def worker(settings_json: str, seed: int, blue: str, red: str) -> dict:
        if (seed, blue, red) == stop_at:
            raise KeyboardInterrupt("SIGTERM")
        side = tournament._side
        return {"seed": seed, "blue": side(blue, 1, {"static": 1, "dynamic": 0}, None),
                "red": side(red, 0, {"static": 0, "dynamic": 0}, None), "result": "win",
                "elapsed_s": 8.0, "wall_s": 1.0, "error": None}

    return worker


def test_an_interrupted_tournament_keeps_the_finished_matches_and_lists_the_cancelled():
    """Interrupted in its second match: the first is the one run, the other three cancelled."""
    worker = _interrupting_match((1, "seed", "seed"))
    out = tournament.run(Settings(), ["seed"], range(4), 1, worker=worker, stream=io.StringIO())
    assert [r["seed"] for r in out["runs"]] == [0]
    assert out["interrupted"] is True
    assert out["cancelled"] == [{"seed": s, "blue": "seed", "red": "seed"} for s in (1, 2, 3)]
    assert out["pairs"][0]["matches"] == 2, "the finished match, from both sides"
    assert "interrupted: 1 matches played, 3 cancelled" in tournament.table(out)


def test_the_tournament_command_writes_what_finished_and_exits_130(monkeypatch, tmp_path):
    """`tournament --out FILE` interrupted: the file has the finished runs, exit 130."""
    monkeypatch.setattr(tournament.run, "__defaults__",
                        (_interrupting_match((0, "tower", "seed")), io.StringIO()))
    path = tmp_path / "t.json"
    assert cli.main(["tournament", "--strategies", "seed,tower", "--seeds", "0:2",
                     "--out", str(path)]) == cli.EXIT_INTERRUPTED
    out = json.loads(path.read_text())
    assert [(r["blue"]["strategy"], r["red"]["strategy"]) for r in out["runs"]] == [
        ("seed", "seed"), ("seed", "tower")]
    assert out["interrupted"] is True and len(out["cancelled"]) == 6


def test_an_interrupted_ablation_keeps_the_variants_played_and_lists_the_rest():
    """Interrupted in its second variant: nominal whole, the second with its finished rows
    (itself interrupted), the other variants cancelled; the table says so."""
    s = load_settings(env={}, cli={"profile": "hardware"})
    planned = list(ablation.variants(s))
    calls = []

    def fake(blob: str, seed: int) -> dict:
        calls.append(seed)
        if len(calls) == 5:  # the second variant's second seed
            raise KeyboardInterrupt("SIGINT")
        return {"seed": seed, "team": "blue", "strategy": "tower", "score": 1000, "stacked": {},
                "elapsed_s": 1.0, "wall_s": 1.0, "safety": {"violations": 0},
                "profile": "nominal", "error": None, "perception": {}}

    result = ablation.run(s, range(0, 3), 1, worker=fake)
    assert list(result["variants"]) == planned[:2]
    second = result["variants"][planned[1]]
    assert second["interrupted"] is True and [r["seed"] for r in second["runs"]] == [0]
    assert second["cancelled"] == [1, 2]
    assert result["interrupted"] is True and result["cancelled"] == planned[2:]
    assert "interrupted: the last row counts its finished matches only" in ablation.table(result)


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_play_interrupted_mid_match_raises_its_report_so_far(monkeypatch):
    """A KeyboardInterrupt('SIGTERM') after two transitions of a PyBullet match: play raises
    MatchInterrupted with the two transitions, the time of the last and the believed blocks."""
    transitions = [{"t": 0.0, "source": "Idle", "dest": "Calibrate", "trigger": "start"},
                   {"t": 12.5, "source": "Calibrate", "dest": "Static_Scan", "trigger": "ok"}]

    def interrupted_play(self, on_transition=None, on_their_transition=None):
        self.session.start()
        for record, stacked in zip(transitions, ({"static": 0}, {"static": 1})):
            on_transition(record, stacked)
        raise KeyboardInterrupt("SIGTERM")

    monkeypatch.setattr(wiring.Match, "play", interrupted_play)
    with pytest.raises(wiring.MatchInterrupted) as caught:
        wiring.play(Settings(seed=0))
    report = caught.value.report
    assert report["interrupted"] is True and report["error"] == "interrupted by SIGTERM"
    assert report["transitions"] == transitions and report["elapsed_s"] == 12.5
    assert report["stacked"] == report["believed_stacked"] == {"static": 1}
    assert report["seed"] == 0 and report["settings"]["seed"] == 0


# --- a real signal to a real child process --------------------------------------------------


class _Child:
    """`python -m app ARGS` in a clean environment, its stderr read line by line with a
    deadline (a thread drains it, so the child never blocks on a full pipe)."""

    def __init__(self, args: list[str], tmp_path: Path):
        env = {k: v for k, v in os.environ.items() if not k.startswith("APP_")}
        self.stdout = open(tmp_path / "stdout.txt", "w+", encoding="utf-8")
        # SIGINT deliverable even where the test runs as a shell's background job (started
        # with SIGINT ignored, which the child would inherit)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "app", *args], cwd=ROOT, env=env, stdout=self.stdout,
            stderr=subprocess.PIPE, text=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        for line in self.proc.stderr:
            self.lines.put(line)
        self.lines.put(None)

    def wait_for_line(self, starts: str, count: int = 1) -> None:
        """Until `count` stderr lines start with `starts`; fails at the deadline or if the
        child ends first."""
        end = time.monotonic() + DEADLINE_S
        found = 0
        while found < count:
            try:
                line = self.lines.get(timeout=max(0.0, end - time.monotonic()))
            except queue.Empty:
                pytest.fail(f"no line {starts!r} within {DEADLINE_S:.0f} s: {self.seen}")
            if line is None:
                pytest.fail(f"the child ended before {starts!r}: {self.seen}")
            self.seen.append(line)
            found += line.startswith(starts)

    def end(self, signum: int) -> int:
        """Send `signum`; the exit code, within the deadline."""
        self.proc.send_signal(signum)
        try:
            return self.proc.wait(timeout=DEADLINE_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"the child did not exit within {DEADLINE_S:.0f} s of {signum!r}")

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=DEADLINE_S)
        self.stdout.close()

    def children(self) -> list[int]:
        """The child's own child processes (the pool's workers), from /proc."""
        return [pid for pid in _pids() if (_stat(pid) or ("", 0))[1] == self.proc.pid]


def _pids() -> list[int]:
    return [int(p.name) for p in Path("/proc").iterdir() if p.name.isdigit()]


def _stat(pid: int) -> tuple[str, int] | None:
    """(state, parent pid) of a process, None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()  # after the command name, which may hold ' '
    return fields[0], int(fields[1])


def _running(pid: int) -> bool:
    stat = _stat(pid)
    return stat is not None and stat[0] not in ("Z", "X")  # a zombie runs nothing


@pytest.fixture
def child(tmp_path):
    """Start children with `child(args)`; each is killed at the end, whatever happened."""
    started: list[_Child] = []

    def start(*args: str) -> _Child:
        started.append(_Child(list(args), tmp_path))
        return started[-1]

    yield start
    for c in started:
        c.kill()


@pytest.mark.slow
@pytest.mark.timeout(2 * DEADLINE_S)
def test_sigterm_to_a_match_writes_its_report_so_far_and_exits_130(child, tmp_path):
    """SIGTERM in the middle of a match with --report: exit 130, the report is JSON marked
    interrupted by SIGTERM, with the transitions so far and the time of the last."""
    path = tmp_path / "run.json"
    match = child("--team", "blue", "--seed", "1", "--report", str(path))
    match.wait_for_line("t-", count=2)  # a phase after Calibrate: some match time went by
    assert match.end(signal.SIGTERM) == cli.EXIT_INTERRUPTED
    report = json.loads(path.read_text())
    assert report["interrupted"] is True and report["error"] == "interrupted by SIGTERM"
    assert report["team"] == "blue" and report["seed"] == 1
    assert len(report["transitions"]) >= 2 and report["elapsed_s"] > 0
    assert report["final_state"] == report["transitions"][-1]["dest"]
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


@pytest.mark.slow
@pytest.mark.timeout(2 * DEADLINE_S)
def test_sigint_to_an_eval_keeps_the_finished_rows_and_whole_reports(child, tmp_path):
    """Ctrl-C after the first of 4 short matches: exit 130, the finished rows written, the
    others listed as cancelled; the reports folder holds whole reports only."""
    out, reports = tmp_path / "eval.json", tmp_path / "runs"
    run = child("eval", "--seeds", "0:4", "--workers", "1", "--duration", SHORT_MATCH_S,
                "--out", str(out), "--reports", str(reports))
    run.wait_for_line("eval 1/4")
    assert run.end(signal.SIGINT) == cli.EXIT_INTERRUPTED
    result = json.loads(out.read_text())
    finished = [r["seed"] for r in result["runs"]]
    assert result["interrupted"] is True and finished == list(range(len(finished)))
    assert 1 <= len(finished) < 4 and result["cancelled"] == list(range(len(finished), 4))
    files = sorted(p.name for p in reports.iterdir())
    assert all(not name.startswith(".") for name in files), files  # no temporary file
    for name in files:
        assert json.loads((reports / name).read_text())["seed"] in range(4), name
    assert {f"blue_seed{s}.json" for s in finished} <= set(files)


@pytest.mark.slow
@pytest.mark.timeout(2 * DEADLINE_S)
def test_sigterm_to_a_tournament_keeps_the_finished_matches_and_ends_its_workers(child,
                                                                                 tmp_path):
    """SIGTERM to a two-worker tournament after its first match: exit 130, the finished
    matches written, the rest cancelled, and none of its worker processes left running."""
    out = tmp_path / "t.json"
    run = child("tournament", "--strategies", "seed", "--seeds", "0:4", "--workers", "2",
                "--duration", SHORT_MATCH_S, "--out", str(out))
    run.wait_for_line("tournament 1/4")
    workers = run.children()
    assert workers, "a pool of worker processes"
    assert run.end(signal.SIGTERM) == cli.EXIT_INTERRUPTED
    result = json.loads(out.read_text())
    assert result["interrupted"] is True and result["runs"] and result["cancelled"]
    assert len(result["runs"]) + len(result["cancelled"]) == 4
    end = time.monotonic() + GONE_S
    while any(_running(pid) for pid in workers) and time.monotonic() < end:
        time.sleep(10 * POLL_S)
    assert not [pid for pid in workers if _running(pid)], "workers left running"
