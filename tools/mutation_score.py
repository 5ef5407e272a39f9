"""Per-file mutation scores from mutmut's results (`make mutate` prints them).

Reads `mutmut results --all true` (one "name: status" line per mutant) and prints, for each
mutated module, the mutants killed (a test failed, or the tests timed out) against all checked
ones; survivors and mutants no test reaches count against the score. Exit status 1 when the
total is below --target percent.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

KILLED = {"killed", "timeout", "segfault", "caught by type check"}
UNCHECKED = {"not checked", "skipped"}
NAME = re.compile(r"^\s*(?P<module>[\w.]+?)\.x[_\u01c1](?P<rest>\S+): (?P<status>.+)$")


def tally(lines, only: set[str] | None = None) -> dict[str, Counter]:
    """module -> Counter of statuses (of the mutants named in `only`, when given)."""
    out: dict[str, Counter] = defaultdict(Counter)
    for line in lines:
        m = NAME.match(line)
        if m and (only is None or line.split(": ")[0].strip() in only):
            out[m["module"]][m["status"].strip()] += 1
    return out


def merged(listings: list[list[str]]) -> list[str]:
    """One "name: status" line per mutant from several listings, in order: a later checked
    verdict replaces an earlier one; an unchecked one never does."""
    out: dict[str, str] = {}
    for lines in listings:
        for line in lines:
            m = NAME.match(line)
            if not m:
                continue
            name = line.split(": ")[0].strip()
            if name not in out or m["status"].strip() not in UNCHECKED:
                out[name] = line
    return list(out.values())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", type=float, default=90.0, help="[%%] killed, over all files")
    ap.add_argument("--mutmut", default=str(Path(sys.executable).with_name("mutmut")))
    ap.add_argument("--names", type=Path, nargs="*", default=[],
                    help="files of mutant names (one a line): score only those (a sample)")
    ap.add_argument("--results", type=Path, nargs="*", default=[],
                    help="saved `mutmut results --all true` listings to score instead of "
                         "mutmut's cache, in order: a later listing's verdict on a mutant "
                         "replaces an earlier one's unless it is unchecked (a run, then a "
                         "re-check of its survivors by name)")
    args = ap.parse_args(argv)
    only = {n.strip() for f in args.names for n in f.read_text().split()} or None
    if args.results:
        lines = merged([f.read_text().splitlines() for f in args.results])
    else:
        lines = subprocess.run([args.mutmut, "results", "--all", "true"], capture_output=True,
                               text=True, check=True).stdout.splitlines()
    table = tally(lines, only)
    if not table:
        print("no mutation results: run `make mutate` first", file=sys.stderr)
        return 2
    total_k = total_n = 0
    print(f"{'file':28} {'killed':>7} {'checked':>8} {'score':>7}  survived / no tests / timeout")
    for module, c in sorted(table.items()):
        checked = sum(n for s, n in c.items() if s not in UNCHECKED)
        if not checked:
            print(f"{module.replace('.', '/') + '.py':28} not run")
            continue
        killed = sum(c[s] for s in KILLED)
        total_k, total_n = total_k + killed, total_n + checked
        score = 100.0 * killed / checked if checked else 0.0
        path = module.replace(".", "/") + ".py"
        print(f"{path:28} {killed:7d} {checked:8d} {score:6.1f}%  "
              f"{c['survived']} / {c['no tests']} / {c['timeout']}")
    score = 100.0 * total_k / total_n if total_n else 0.0
    print(f"{'total':28} {total_k:7d} {total_n:8d} {score:6.1f}%  (target {args.target:.0f}%)")
    return 0 if score >= args.target else 1


if __name__ == "__main__":
    sys.exit(main())
