"""Count, in tests/, (a) fixed sleeps of 0.1 s or more and (b) assertions on wall-clock rates
or durations: the two things that make a test flaky on a loaded machine.

    python tests/count_waits.py [-v]      (-v lists every hit as file:line)

Not a test (pytest collects test_*.py only). A static count with these rules:

(a) a call ``time.sleep(x)``, ``asyncio.sleep(x)`` or ``sleep(x)`` where ``x`` is a literal of
    0.1 or more, a named constant (an UPPER_CASE name or attribute), arithmetic on those that
    comes to 0.1 or more (or contains a constant), or a parameter of the enclosing function
    whose default is such a value. Polling steps are not fixed sleeps: ``sleep(dt)`` with a
    variable, and any sleep in the body of a ``while`` loop guarded by a deadline (its test,
    or an ``assert`` or ``if`` in its body, reads the clock or a name containing ``deadline``):
    they sit in a loop that waits for a condition. A sleep that is itself the behaviour under
    test (nothing must arrive meanwhile, a deadman must trip after silence, a publisher is
    paced) carries a comment ``# waits on purpose: <why>`` on its line or on the comment lines
    right above it; it is not counted, only listed apart (``purpose``), so the count reports
    the sleeps that stand in for waiting on a state.
(b) an ``assert`` holding an ordering comparison (``<``, ``<=``, ``>``, ``>=``) one of whose
    operands reads the wall clock (``time.monotonic()``, ``time.time()``, ``perf_counter()``
    and their ``_ns`` forms), a local name computed from one in the same function, a field a
    live node measures on the wall clock (``rtf``, ``real_time_factor``, ``rate_hz``,
    ``uptime_s``, ``age_p50_ms``), a local named for one (``rtf``, ``*_ms``, ``wall``,
    ``*_wall``), or the result of a call known to return a real-time factor
    (``sim_tools.run``). A wall-clock difference counts; a comparison of a stamp with a
    clock read (an order of events) does not. A comparison with a name containing
    ``deadline`` is a timeout guard of a wait loop, not an assertion on speed. An assertion
    that holds on any machine however slow (a factor is positive, a lower bound that a sleep
    guarantees, a stamp near the clock by seconds) carries ``# speed-independent: <why>`` on
    its lines or the comment lines right above; it is listed apart (``steady``), not counted.
"""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent
SLEEPS = {("time", "sleep"), ("asyncio", "sleep")}
CLOCKS = {"monotonic", "monotonic_ns", "time", "time_ns", "perf_counter", "perf_counter_ns"}
MEASURED = {"rtf", "real_time_factor", "rate_hz", "uptime_s", "age_p50_ms"}
RTF_CALLS = {("sim_tools", "run")}
ARITH = {"abs", "float", "round", "min", "max", "int"}
INSTANT, DURATION = "instant", "duration"
WALL_NAME = re.compile(r"(^|_)wall$|_ms$|^rtf$")  # locals named for a wall time or a speed
ORDERING = (ast.Lt, ast.LtE, ast.Gt, ast.GtE)
MIN_SLEEP_S = 0.1
ON_PURPOSE = "# waits on purpose:"
SPEED_INDEPENDENT = "# speed-independent:"


def _constant_value(node: ast.expr, defaults: dict[str, float]) -> float | None:
    """The value of a sleep argument if it is fixed (inf for a named constant), else None."""
    if isinstance(node, ast.Constant) and isinstance(node.value, int | float):
        return float(node.value)
    if isinstance(node, ast.Name):
        if node.id.isupper():
            return float("inf")
        return defaults.get(node.id)
    if isinstance(node, ast.Attribute) and node.attr.isupper():
        return float("inf")
    if isinstance(node, ast.BinOp):
        left, right = _constant_value(node.left, defaults), _constant_value(node.right, defaults)
        if left is None or right is None:
            return None
        if float("inf") in (left, right):
            return float("inf")
        ops = {ast.Add: left + right, ast.Sub: left - right, ast.Mult: left * right,
               ast.Div: left / right if right else None}
        return ops.get(type(node.op))
    return None


def _is_sleep(call: ast.Call) -> bool:
    f = call.func
    if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name):
        return (f.value.id, f.attr) in SLEEPS
    return isinstance(f, ast.Name) and f.id == "sleep"


def _is_clock_call(node: ast.Call) -> bool:
    f = node.func
    if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name):
        return f.value.id == "time" and f.attr in CLOCKS
    return isinstance(f, ast.Name) and f.id in {"monotonic", "perf_counter"}


def _reads_clock(node: ast.AST) -> bool:
    return any(isinstance(sub, ast.Call) and _is_clock_call(sub) for sub in ast.walk(node))


def _names(node: ast.AST) -> set[str]:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name)}


def _kind(node: ast.expr, kinds: dict[str, str]) -> str | None:
    """"instant" for a wall-clock read (or arithmetic on one with other values), "duration"
    for a difference of one with something else (or arithmetic on such a difference)."""
    if isinstance(node, ast.Name):
        return kinds.get(node.id)
    if isinstance(node, ast.Call):
        if _is_clock_call(node):
            return INSTANT
        if isinstance(node.func, ast.Name) and node.func.id in ARITH:
            return _strongest([_kind(a, kinds) for a in node.args])
        return None
    if isinstance(node, ast.BinOp):
        parts = [_kind(node.left, kinds), _kind(node.right, kinds)]
        if isinstance(node.op, ast.Sub) and INSTANT in parts:
            return DURATION
        return _strongest(parts)
    if isinstance(node, ast.UnaryOp):
        return _kind(node.operand, kinds)
    if isinstance(node, ast.IfExp):
        return _strongest([_kind(node.body, kinds), _kind(node.orelse, kinds)])
    return None


def _strongest(kinds: list[str | None]) -> str | None:
    return DURATION if DURATION in kinds else INSTANT if INSTANT in kinds else None


def _scope(func: ast.AST) -> list[ast.AST]:
    """The nodes of one scope: nested functions are scopes of their own."""
    out: list[ast.AST] = []
    todo = list(ast.iter_child_nodes(func))
    while todo:
        node = todo.pop()
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            continue
        out.append(node)
        todo.extend(ast.iter_child_nodes(node))
    return out


def _wall_kinds(nodes: list[ast.AST]) -> dict[str, str]:
    """Local names holding a wall-clock instant or a wall-clock duration."""
    assigns: list[tuple[list[str], ast.expr]] = []
    for node in nodes:
        if isinstance(node, ast.Assign | ast.AugAssign | ast.AnnAssign | ast.NamedExpr):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names = [t.id for t in targets if isinstance(t, ast.Name)]
            if node.value is not None and names:
                assigns.append((names, node.value))
    kinds: dict[str, str] = {}
    changed = True
    while changed:
        changed = False
        for names, value in assigns:
            kind = _kind(value, kinds)
            for name in names:
                if kind and _strongest([kinds.get(name), kind]) != kinds.get(name):
                    kinds[name] = kind
                    changed = True
    return kinds


def _measures_wall(operand: ast.expr, kinds: dict[str, str]) -> bool:
    if _kind(operand, kinds) == DURATION:
        return True
    for sub in ast.walk(operand):
        if isinstance(sub, ast.Name) and WALL_NAME.search(sub.id):
            return True
        if isinstance(sub, ast.Attribute) and sub.attr in MEASURED:
            return True
        if (isinstance(sub, ast.Subscript) and isinstance(sub.slice, ast.Constant)
                and sub.slice.value in MEASURED):
            return True
        if (isinstance(sub, ast.Call) and isinstance(sub.func, ast.Attribute)
                and isinstance(sub.func.value, ast.Name)
                and (sub.func.value.id, sub.func.attr) in RTF_CALLS):
            return True
    return False


def _timed_assert(node: ast.Assert, kinds: dict[str, str]) -> bool:
    for cmp in (n for n in ast.walk(node.test) if isinstance(n, ast.Compare)):
        if not any(isinstance(op, ORDERING) for op in cmp.ops):
            continue
        operands = [cmp.left, *cmp.comparators]
        if any("deadline" in name for o in operands for name in _names(o)):
            continue
        if any(_measures_wall(o, kinds) for o in operands):
            return True
    return False


def _defaults(func: ast.FunctionDef | ast.AsyncFunctionDef) -> dict[str, float]:
    args = func.args.posonlyargs + func.args.args
    pairs = list(zip(args[len(args) - len(func.args.defaults):], func.args.defaults, strict=True))
    pairs += [(a, d) for a, d in zip(func.args.kwonlyargs, func.args.kw_defaults, strict=True) if d]
    return {a.arg: d.value for a, d in pairs
            if isinstance(d, ast.Constant) and isinstance(d.value, int | float)}


def _marked(lines: list[str], node: ast.stmt | ast.expr, marker: str) -> bool:
    """Whether ``node`` carries the comment ``marker`` on its lines or the comments above."""
    end = node.end_lineno or node.lineno
    if any(marker in line for line in lines[node.lineno - 1:end]):
        return True
    above = node.lineno - 2
    while above >= 0 and lines[above].strip().startswith("#"):
        if marker in lines[above]:
            return True
        above -= 1
    return False


def _polling_steps(tree: ast.AST) -> set[int]:
    """Ids of the sleep calls in the body of a deadline-guarded ``while`` loop."""
    steps: set[int] = set()
    def timed(test: ast.expr) -> bool:
        return _reads_clock(test) or any("deadline" in n for n in _names(test))

    for loop in (n for n in ast.walk(tree) if isinstance(n, ast.While)):
        checks = [n.test for stmt in loop.body for n in ast.walk(stmt)
                  if isinstance(n, ast.Assert | ast.If)]
        if timed(loop.test) or any(timed(t) for t in checks):
            steps.update(id(n) for stmt in loop.body for n in ast.walk(stmt)
                         if isinstance(n, ast.Call) and _is_sleep(n))
    return steps


def scan(path: Path) -> tuple[list[int], list[int], list[int], list[int]]:
    """Line numbers of the fixed sleeps, of the timed assertions, of the sleeps that wait on
    purpose and of the timed assertions marked speed-independent in one file."""
    text = path.read_text()
    lines = text.splitlines()
    tree = ast.parse(text, str(path))
    sleeps: set[int] = set()
    purpose: set[int] = set()
    steady: set[int] = set()
    timed: set[int] = set()
    steps = _polling_steps(tree)
    funcs = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)]
    for func in [tree, *funcs]:
        defaults = _defaults(func) if not isinstance(func, ast.Module) else {}
        nodes = _scope(func)
        kinds = _wall_kinds(nodes)
        for node in nodes:
            if (isinstance(node, ast.Call) and _is_sleep(node) and node.args
                    and id(node) not in steps):
                value = _constant_value(node.args[0], defaults)
                if value is not None and value >= MIN_SLEEP_S:
                    (purpose if _marked(lines, node, ON_PURPOSE) else sleeps).add(node.lineno)
            if isinstance(node, ast.Assert) and _timed_assert(node, kinds):
                (steady if _marked(lines, node, SPEED_INDEPENDENT) else timed).add(node.lineno)
    return sorted(sleeps), sorted(timed), sorted(purpose), sorted(steady)


def main(argv: list[str]) -> int:
    verbose = "-v" in argv
    total_sleeps = total_timed = total_purpose = total_steady = 0
    for path in sorted(TESTS.rglob("*.py")):
        sleeps, timed, purpose, steady = scan(path)
        total_sleeps += len(sleeps)
        total_timed += len(timed)
        total_purpose += len(purpose)
        total_steady += len(steady)
        rel = path.relative_to(TESTS.parent)
        if verbose:
            for line in sleeps:
                print(f"sleep  {rel}:{line}")
            for line in timed:
                print(f"timed  {rel}:{line}")
            for line in purpose:
                print(f"purpose {rel}:{line}")
            for line in steady:
                print(f"steady {rel}:{line}")
    print(f"fixed sleeps >= {MIN_SLEEP_S} s: {total_sleeps}")
    print(f"assertions on wall-clock rates or durations: {total_timed}")
    print(f"sleeps that wait on purpose (not counted): {total_purpose}")
    print(f"speed-independent timed assertions (not counted): {total_steady}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
