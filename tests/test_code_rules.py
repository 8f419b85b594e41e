"""The code rules of issue 24's acceptance, checked on the source's syntax trees so that they
stay true: module size, function size in the runtime packages, the agent's clock kept out of
planner and sensing signatures, and collaborators passed at construction instead of assigned
onto another object afterwards.

Each test lists every offence it finds (file:line and what), so a failure says what to fix.
Nothing here imports the code it reads: the rules are about its text, not its behaviour.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 60
# The packages of the running processes; feswarm/ is the installed package's own folder,
# agents/, plant/ and bridge/ install inside it (pyproject.toml's package-dir).
RUNTIME = ("feswarm", "agents", "plant", "bridge")
# The wire protocol is one cohesive module (every message, key and decoding rule together);
# the issue lets it stay as it is.
LONG_MODULES_ALLOWED = {"feswarm/kernel/wire.py"}
FUNCTION_SIZE_FOLDERS = ("agents", "bridge", "plant", "feswarm/host")
# The agent's clock lives in one place (agents/pace.py: LockstepPace, RealtimePace).
PACE_MODULE = "agents/pace.py"

# Attribute assignments onto an object other than self/cls that are not collaborators wired
# after construction, each with the reason (file, the assigned target as written).
# A library object's own configuration, set the one way its library offers, is not a
# collaborator wired in after construction.
ASSIGNMENTS_ALLOWED: dict[tuple[str, str], str] = {
    ("feswarm/control/mpc_solvers.py", "self.model.settings"):
        "daqp.Model takes its settings only through this property (daqp's Python API)",
}


def sources(*folders: str) -> Iterator[Path]:
    for folder in folders:
        yield from sorted((ROOT / folder).rglob("*.py"))


def rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def tree_of(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


def functions(tree: ast.AST) -> Iterator[ast.FunctionDef | ast.AsyncFunctionDef]:
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            yield node


def function_lines(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """From the ``def`` line to the last line of the body (decorators not counted; a nested
    function counts in its own length and in the enclosing one's)."""
    assert fn.end_lineno is not None
    return fn.end_lineno - fn.lineno + 1


def python_modules_outside_bench_and_tests() -> Iterator[Path]:
    for path in sorted(ROOT.rglob("*.py")):
        parts = path.relative_to(ROOT).parts
        if parts[0] in ("bench", "tests", "build") or any(p.startswith(".") for p in parts):
            continue
        if any(p.endswith(".egg-info") for p in parts):
            continue
        yield path


def test_the_rules_read_the_real_tree():
    """The walks below find the packages (a wrong ROOT would make every rule pass)."""
    assert (ROOT / "feswarm" / "kernel" / "wire.py").is_file()
    assert len(list(sources(*RUNTIME))) > 50
    assert len(list(sources(*FUNCTION_SIZE_FOLDERS))) > 20


def test_no_module_over_400_lines_outside_bench_and_tests():
    long = []
    for path in python_modules_outside_bench_and_tests():
        n = len(path.read_text().splitlines())
        if n > MAX_MODULE_LINES and rel(path) not in LONG_MODULES_ALLOWED:
            long.append(f"{rel(path)}: {n} lines")
    assert not long, f"modules over {MAX_MODULE_LINES} lines:\n" + "\n".join(long)


def test_no_function_over_60_lines_in_agents_bridge_plant_and_host():
    long = []
    for path in sources(*FUNCTION_SIZE_FOLDERS):
        for fn in functions(tree_of(path)):
            n = function_lines(fn)
            if n > MAX_FUNCTION_LINES:
                long.append(f"{rel(path)}:{fn.lineno} {fn.name}: {n} lines")
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines:\n" + "\n".join(long)


def parameter_names(fn: ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda) -> list[str]:
    a = fn.args
    named = [*a.posonlyargs, *a.args, *a.kwonlyargs]
    named += [x for x in (a.vararg, a.kwarg) if x is not None]
    return [x.arg for x in named]


def test_no_lockstep_parameter_in_agents_outside_the_pace_module():
    found = []
    for path in sources("agents"):
        if rel(path) == PACE_MODULE:
            continue
        for node in ast.walk(tree_of(path)):
            if (isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
                    and "lockstep" in parameter_names(node)):
                name = getattr(node, "name", "lambda")
                found.append(f"{rel(path)}:{node.lineno} {name}(lockstep=...)")
    assert not found, "a lockstep parameter outside agents/pace.py:\n" + "\n".join(found)


def assigned_targets(node: ast.AST) -> Iterator[ast.expr]:
    if isinstance(node, ast.Assign):
        targets: list[ast.expr] = list(node.targets)
    elif isinstance(node, ast.AugAssign | ast.AnnAssign):
        targets = [node.target]
    else:
        return
    while targets:
        t = targets.pop()
        if isinstance(t, ast.Tuple | ast.List):
            targets.extend(t.elts)
        elif isinstance(t, ast.Starred):
            targets.append(t.value)
        else:
            yield t


COUNTERS_MODULE = "feswarm/kernel/counters.py"


def counter_fields() -> set[str]:
    """The fields of the counter Structs (feswarm.kernel.counters), read from its tree."""
    fields: set[str] = set()
    for node in tree_of(ROOT / COUNTERS_MODULE).body:
        if isinstance(node, ast.ClassDef) and node.name.endswith("Counters"):
            fields |= {st.target.id for st in node.body
                       if isinstance(st, ast.AnnAssign) and isinstance(st.target, ast.Name)}
    return fields


def counter_names(fn: ast.AST) -> set[str]:
    """Names that hold a process' counter Struct in ``fn``: a parameter annotated with one
    of the counter classes, or a name bound to ``....counters`` or ``...Counters(...)``."""
    names: set[str] = set()
    if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
        for a in fn.args.args + fn.args.kwonlyargs:
            if a.annotation is not None and "Counters" in ast.unparse(a.annotation):
                names.add(a.arg)
    for node in ast.walk(fn):
        if not (isinstance(node, ast.Assign) and len(node.targets) == 1):
            continue
        target, value = node.targets[0], node.value
        pairs = (zip(target.elts, value.elts) if isinstance(target, ast.Tuple)
                 and isinstance(value, ast.Tuple) and len(target.elts) == len(value.elts)
                 else [(target, value)])
        names |= {t.id for t, v in pairs if isinstance(t, ast.Name) and holds_counters(v)}
    return names


def holds_counters(value: ast.expr) -> bool:
    last = ast.unparse(value).rsplit(".", 1)[-1].lstrip("_")
    return last == "counters" or (
        isinstance(value, ast.Call) and ast.unparse(value.func).endswith("Counters"))


def foreign_attribute_assignments(tree: ast.Module,
                                  fields: frozenset[str] = frozenset()
                                  ) -> Iterator[tuple[int, str]]:
    """``X.attr = ...`` (also ``+=`` and annotated) where ``X`` is not the bare name
    ``self`` or ``cls``: a value set onto another object than the one being built. Writes
    through a subscript (``x.a[k] = v``, ``d[k] = v``) change a value the object holds, not
    which collaborator it holds, and are not counted. Nor is a write of a counter field
    (``fields``) onto the process' one counter Struct (``....counters.steps += 1``, or a
    name that holds it): issue 24 has each process hold one mutable counter Struct whose
    parts write their own fields."""
    scopes: list[ast.AST] = [tree, *functions(tree)]
    seen: set[int] = set()
    for scope in reversed(scopes):  # innermost functions first: their names decide
        held = counter_names(scope) if scope is not tree else set()
        for node in ast.walk(scope):
            if id(node) in seen:
                continue
            for t in assigned_targets(node):
                if not isinstance(t, ast.Attribute) or (
                        isinstance(t.value, ast.Name) and t.value.id in ("self", "cls")):
                    continue
                seen.add(id(node))
                if t.attr in fields and (holds_counters(t.value) or (
                        isinstance(t.value, ast.Name) and t.value.id in held)):
                    continue
                yield t.lineno, ast.unparse(t)


def test_no_attribute_of_another_object_assigned_after_its_construction():
    found = []
    fields = frozenset(counter_fields())
    for path in sources(*RUNTIME):
        for line, target in foreign_attribute_assignments(tree_of(path), fields):
            if (rel(path), target) not in ASSIGNMENTS_ALLOWED:
                found.append(f"{rel(path)}:{line} {target} = ...")
    assert not found, ("attributes assigned onto another object (pass collaborators to "
                       "__init__; declare a real event hook there):\n" + "\n".join(found))


def test_the_allowed_assignments_still_exist():
    """An allowance whose assignment is gone is removed, so the list stays the truth."""
    fields = frozenset(counter_fields())
    present = {(rel(path), target) for path in sources(*RUNTIME)
               for _, target in foreign_attribute_assignments(tree_of(path), fields)}
    stale = sorted(set(ASSIGNMENTS_ALLOWED) - present)
    assert not stale, f"allowed but no longer assigned (remove them): {stale}"


def test_the_checks_catch_what_they_are_for():
    """Each check, on a small source that breaks its rule and one that keeps it."""
    wired = ast.parse("def f(host, fleet):\n    host.fleet = fleet\n"
                      "    a.b, (c.d, e) = 1, (2, 3)\n"
                      "class A:\n    def __init__(self):\n        self.x = 1\n"
                      "        self.y: int = 2\n        cls.z = 3\n        self.p.q += 1\n")
    assert sorted(t for _, t in foreign_attribute_assignments(wired)) == [
        "a.b", "c.d", "host.fleet", "self.p.q"]
    counted = ast.parse("def f(host, counters: HostCounters, other):\n"
                        "    host.counters.steps += 1\n    counters.steps = 2\n"
                        "    c = host.counters\n    c.steps += 1\n    other.steps = 3\n"
                        "    host.counters.fleet = other\n")
    assert sorted(t for _, t in foreign_attribute_assignments(
        counted, frozenset({"steps"}))) == ["host.counters.fleet", "other.steps"]
    assert "steps" in counter_fields() and "swaps_failed" in counter_fields()
    fn = ast.parse("def step(pose, *, lockstep: bool):\n    return pose\n").body[0]
    assert isinstance(fn, ast.FunctionDef)
    assert "lockstep" in parameter_names(fn)
    assert function_lines(fn) == 2
