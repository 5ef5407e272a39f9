"""Export the state diagram: mermaid (transitions' own graph), dot (from the same table),
svg and png (Graphviz `dot`, when installed)."""

from __future__ import annotations

import shutil
import subprocess
from collections import defaultdict

from states import machine

FORMATS = ("mermaid", "dot", "svg", "png")
DOT_TIMEOUT_S = 30.0  # [s] wall-clock limit for the Graphviz subprocess


class DiagramError(RuntimeError):
    """The diagram cannot be exported in the asked format."""


def mermaid() -> str:
    """The mermaid stateDiagram of a freshly built machine (in Idle)."""
    return machine.build().model.get_graph().draw(None).rstrip() + "\n"


def _q(name: str) -> str:
    return '"' + name.replace('"', r"\"") + '"'


def _cluster(full: str) -> str:
    return _q("cluster_" + full)


def _emit_states(states, prefix: str, indent: str, out: list[str]) -> None:
    for s in states:
        name = s if isinstance(s, str) else s["name"]
        full = prefix + name
        if isinstance(s, dict) and s.get("children"):
            out.append(f"{indent}subgraph {_cluster(full)} {{")
            out.append(f"{indent}  label={_q(name)};")
            _emit_states(s["children"], full + machine.SEPARATOR, indent + "  ", out)
            out.append(f"{indent}}}")
        else:
            shape = ', shape=doublecircle' if full == machine.FINAL else ""
            out.append(f"{indent}{_q(full)} [label={_q(name)}{shape}];")


def dot() -> str:
    """The same machine in Graphviz dot: composite states as clusters, labels merged per edge."""
    out = [
        f"digraph {_q('panda-stacker match')} {{",
        "  rankdir=LR; compound=true;",
        "  node [shape=box, style=rounded];",
        '  "__start" [shape=point, label=""];',
    ]
    _emit_states(machine.STATES, "", "  ", out)
    labels: dict[tuple[str, str], list[str]] = defaultdict(list)
    for trigger, source, dest in machine.TRANSITIONS:
        if trigger not in labels[(source, dest)]:
            labels[(source, dest)].append(trigger)
    out.append(f'  "__start" -> {_q(machine.INITIAL)};')
    for (source, dest), triggers in labels.items():
        attrs = [f"label={_q(' | '.join(triggers))}"]
        if source in machine.ENTRY:
            attrs.append(f"ltail={_cluster(source)}")
        if dest in machine.ENTRY:
            attrs.append(f"lhead={_cluster(dest)}")
        tail, head = machine.entry_leaf(source), machine.entry_leaf(dest)
        out.append(f"  {_q(tail)} -> {_q(head)} [{', '.join(attrs)}];")
    out.append("}")
    return "\n".join(out) + "\n"


def _graphviz(fmt: str) -> bytes:
    exe = shutil.which("dot")
    if exe is None:
        raise DiagramError(
            f"{fmt} export needs Graphviz's `dot`: install it with `apt-get install graphviz` "
            "(mermaid and dot formats need nothing)"
        )
    try:
        done = subprocess.run(
            [exe, f"-T{fmt}"], input=dot().encode(), capture_output=True, timeout=DOT_TIMEOUT_S
        )
    except subprocess.TimeoutExpired as exc:
        raise DiagramError(f"Graphviz `dot` took longer than {DOT_TIMEOUT_S} s") from exc
    if done.returncode != 0:
        raise DiagramError(f"Graphviz `dot` failed: {done.stderr.decode(errors='replace').strip()}")
    return done.stdout


def export(fmt: str) -> str | bytes:
    """The diagram in `fmt`: str for mermaid and dot, bytes for svg and png."""
    if fmt == "mermaid":
        return mermaid()
    if fmt == "dot":
        return dot()
    if fmt in ("svg", "png"):
        return _graphviz(fmt)
    raise DiagramError(f"unknown diagram format {fmt!r}; choose one of {', '.join(FORMATS)}")
