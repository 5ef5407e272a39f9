"""Scheduled faults (`--fault NAME@T[:ARGS]`, the `faults` settings list): events injected into
the simulated world mid-match, to learn what each costs and whether the controller notices it.

Like `realism`, faults are the world's truth: only the simulator (`app/backends/sim/faults.py`)
and the report read them, never the controller. A fault is written `NAME@WHEN[:ARG...]`:

    camera_freeze@T:S[:restamp]  the camera returns its last frame for S s (same stamp; with
                                 `restamp` a new stamp on the old pixels, as a stuck driver)
    camera_blackout@T:S          no frame at all for S s
    turntable_stall@T:S          the turntable held still for S s, then it resumes
    tower_bump@T                 the top block of our tower pushed off it
    block_nudge@T:D              an unpicked static block of ours moved D m (seeded direction)
    grasp_slip@N                 the N-th grasp loses its block during the lift
    arm_stop@T:S                 a protective stop: the arm holds and ignores commands; it can
                                 be re-enabled only after S s
    compute_stall@T:S            the controller's next computation after T takes S s

T and S are seconds of backend time, D metres, N a count from 1. Randomness (which block is
nudged, which way, where the bumped block is pushed) is drawn from the match seed.
"""

from __future__ import annotations

from dataclasses import dataclass

# name -> (what WHEN is, the arguments after it: (name, kind, low, high, required))
KINDS: dict[str, tuple[str, tuple[tuple[str, str, float, float, bool], ...]]] = {
    "camera_freeze": ("t", (("seconds", "float", 0.0, 600.0, True),
                            ("restamp", "flag", 0, 0, False))),
    "camera_blackout": ("t", (("seconds", "float", 0.0, 600.0, True),)),
    "turntable_stall": ("t", (("seconds", "float", 0.0, 600.0, True),)),
    "tower_bump": ("t", ()),
    "block_nudge": ("t", (("distance", "float", 0.0, 0.15, True),)),
    "grasp_slip": ("n", ()),
    "arm_stop": ("t", (("seconds", "float", 0.0, 600.0, True),)),
    "compute_stall": ("t", (("seconds", "float", 0.0, 60.0, True),)),
}
MAX_T = 3600.0  # [s] a fault's time lies within the longest match


class FaultError(ValueError):
    """A fault that cannot be parsed; the message is one line naming the allowed forms."""


@dataclass(frozen=True)
class Fault:
    name: str
    t: float | None = None  # [s] backend time of injection (None for grasp_slip)
    n: int | None = None  # [1] which grasp (grasp_slip)
    seconds: float = 0.0  # [s] how long it lasts (freeze, blackout, stall, stop, compute)
    distance: float = 0.0  # [m] block_nudge
    restamp: bool = False  # camera_freeze: new stamps on the old pixels

    def spec(self) -> str:
        """The canonical text (parse(f.spec()) == f)."""
        when = str(self.n) if self.n is not None else _num(self.t)
        args = [_num(getattr(self, a)) for a, kind, *_ in KINDS[self.name][1]
                if kind == "float"]
        if self.restamp:
            args.append("restamp")
        return f"{self.name}@{when}" + "".join(f":{a}" for a in args)

    def as_dict(self) -> dict:
        d = {"name": self.name, "spec": self.spec()}
        if self.t is not None:
            d["t"] = self.t
        if self.n is not None:
            d["n"] = self.n
        for a, kind, *_ in KINDS[self.name][1]:
            d[a] = getattr(self, a)
        return d


def _num(x: float) -> str:
    return f"{x:g}"


def forms() -> str:
    """The allowed forms, for error messages."""
    out = []
    for name, (when, args) in KINDS.items():
        tail = "".join(f":{a.upper()}" if req else f"[:{a}]" for a, _, _, _, req in args)
        out.append(f"{name}@{'N' if when == 'n' else 'T'}{tail}")
    return ", ".join(out)


def parse(text: str) -> Fault:
    """One fault from `NAME@WHEN[:ARG...]`; FaultError names what is wrong and the forms."""
    raw = str(text).strip()
    name, at, rest = raw.partition("@")
    if name not in KINDS:
        raise FaultError(f"fault {raw!r}: unknown fault {name!r}; allowed: {forms()}")
    if not at or not rest:
        raise FaultError(f"fault {raw!r}: give the time after '@' ({forms()})")
    when_kind, specs = KINDS[name]
    parts = rest.split(":")
    when, args = parts[0], parts[1:]
    fields: dict = {"name": name}
    try:
        if when_kind == "n":
            n = int(when)
            if n < 1:
                raise ValueError
            fields["n"] = n
        else:
            t = float(when)
            if not 0.0 <= t <= MAX_T:
                raise ValueError
            fields["t"] = t
    except ValueError:
        what = "a grasp count N >= 1" if when_kind == "n" else f"a time 0 <= T <= {MAX_T:g} s"
        raise FaultError(f"fault {raw!r}: after '@' give {what}") from None
    required = [s for s in specs if s[4]]
    if len(args) < len(required) or len(args) > len(specs):
        raise FaultError(f"fault {raw!r}: {name} takes "
                         f"{name}@{'N' if when_kind == 'n' else 'T'}"
                         + "".join(f":{a.upper()}" if req else f"[:{a}]"
                                   for a, _, _, _, req in specs))
    for value, (arg, kind, low, high, _) in zip(args, specs):
        if kind == "flag":
            if value != arg:
                raise FaultError(f"fault {raw!r}: the last argument may only be {arg!r}")
            fields[arg] = True
            continue
        try:
            x = float(value)
        except ValueError:
            x = float("nan")
        if not low < x <= high:
            raise FaultError(f"fault {raw!r}: {arg} must be a number in ({low:g}, {high:g}]")
        fields[arg] = x
    return Fault(**fields)


def parse_all(items) -> list[Fault]:
    return [parse(item) for item in items]
