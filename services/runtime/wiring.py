"""The graph of nodes and keys, derived from the code, and the wiring document in deploy/.

`lfd wiring` prints it; `lfd wiring --check deploy/wiring.toml` (and a test) fails when
the document and the code disagree.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

from protocol.keys import SPEC_BY_NAME
from services.runtime.registry import node_class, node_names

DOC = Path(__file__).resolve().parents[2] / "deploy" / "wiring.toml"


def graph() -> dict[str, dict[str, list[list[str]]]]:
    """node -> {"inputs": [[key template, type], ...], "outputs": [...]} for every built node."""
    out: dict[str, dict[str, list[list[str]]]] = {}
    for name in node_names():
        cls = node_class(name)
        entry = {}
        for side in ("inputs", "outputs"):
            rows = []
            for spec_name in getattr(cls, side):
                if spec_name == "*":
                    rows.append(["**", "any"])
                    continue
                spec = SPEC_BY_NAME[spec_name]
                rows.append([f"lfd/{{robot}}/{spec.template}",
                             spec.type.__name__ if spec.type else "liveliness"])
            entry[side] = rows
        out[name] = entry
    return out


def render(g: dict[str, dict[str, list[list[str]]]]) -> str:
    lines = ["# The wiring of the system: every node's inputs and outputs (key, message type).",
             "# Generated from the code by `lfd wiring`; a test checks it stays true.", ""]
    for node, entry in g.items():
        lines.append(f"[{node}]")
        for side in ("inputs", "outputs"):
            items = ", ".join(f'["{k}", "{t}"]' for k, t in entry[side])
            lines.append(f"{side} = [{items}]")
        lines.append("")
    return "\n".join(lines)


def diff(doc_path: Path = DOC) -> list[str]:
    """Differences between the document and the code (empty when they agree)."""
    doc = tomllib.loads(doc_path.read_text())
    code = graph()
    problems = []
    for node in sorted(set(doc) | set(code)):
        if node not in code:
            problems.append(f"{node}: in {doc_path.name} but not in the code")
        elif node not in doc:
            problems.append(f"{node}: in the code but missing from {doc_path.name}")
        else:
            for side in ("inputs", "outputs"):
                if doc[node].get(side, []) != code[node][side]:
                    problems.append(f"{node}.{side}: document {doc[node].get(side)} != code {code[node][side]}")
    return problems


def cmd_wiring(args: argparse.Namespace) -> int:
    if args.check:
        problems = diff(Path(args.check))
        for p in problems:
            print(p, file=sys.stderr)
        return 1 if problems else 0
    text = render(graph())
    if args.write:
        Path(args.write).write_text(text)
    else:
        print(text)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("wiring", help="print the node/key graph, or check deploy/wiring.toml",
                       description="The graph of nodes, keys and message types, from the code.")
    p.add_argument("--check", metavar="FILE", help="compare FILE with the code; exit 1 on a difference")
    p.add_argument("--write", metavar="FILE", help="write the graph to FILE")
    p.set_defaults(func=cmd_wiring)
