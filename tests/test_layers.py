"""The architecture, read from the source (issues 18 and 28), with no exception list.

Every dependency of every module under fitorobot_nav/ and fitorobot_msgs_py/ goes down the
layers or stays in its own unit, and no chain of imports comes back to where it started.
A dependency is any import (module level or inside a function; an ``if TYPE_CHECKING:``
import counts too: a type a module needs belongs in a room below it) and any string that
names a module of the tree (``"fitorobot_nav.app.cli:main"`` in a registry, the argument of
``importlib.import_module``): each such string must resolve to a module, and to a name
that module defines. The order holds between packages and inside two of them: core's rooms
(models, planning, estimation, control, sim, bottom to top) and app's (the configuration
and the run plan below what runs them). No function is over 60 lines, the declarative
tables in ``TABLES`` aside. The last test plants each kind of violation in a copy of the
tree and checks that these tests see it.
"""

from __future__ import annotations

import ast
import functools
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fitorobot_nav", "fitorobot_msgs_py")

#: bottom to top; a module may use its own unit and the layers below
LAYERS: tuple[tuple[str, ...], ...] = (
    ("fitorobot_nav", "fitorobot_nav.params", "fitorobot_nav.exitcodes"),
    ("fitorobot_nav.core",),
    ("fitorobot_msgs_py",),  # the messages: above core (which never sees one), below every transport
    ("fitorobot_nav.runtime",),  # the node API and the transports
    ("fitorobot_nav.nodes", "fitorobot_nav.bags"),  # side by side: neither uses the other
    ("fitorobot_nav.reporting",),
    ("fitorobot_nav.app",),
    # python -m fitorobot_nav, and the console-script shim of installs made before app/ existed
    ("fitorobot_nav.__main__", "fitorobot_nav.cli"),
)

#: rooms inside a unit, bottom to top: module prefixes (a module takes the longest that fits)
ROOMS: dict[str, tuple[tuple[str, ...], ...]] = {
    "fitorobot_nav.core": (
        ("fitorobot_nav.core", "fitorobot_nav.core.models", "fitorobot_nav.core.frames",
         "fitorobot_nav.core.metrics"),  # the robot's models and the plain geometry and statistics
        ("fitorobot_nav.core.planning", "fitorobot_nav.core.path_planner", "fitorobot_nav.core.navigation"),
        ("fitorobot_nav.core.estimation", "fitorobot_nav.core.filters", "fitorobot_nav.core.fused",
         "fitorobot_nav.core.fused_localizer", "fitorobot_nav.core.slip", "fitorobot_nav.core.slip_filter",
         "fitorobot_nav.core.vision"),
        ("fitorobot_nav.core.control", "fitorobot_nav.core.tracks"),
        ("fitorobot_nav.core.sim",),
    ),
    "fitorobot_nav.app": (
        ("fitorobot_nav.app.config_checks", "fitorobot_nav.app.paths"),  # what reads the user's files
        ("fitorobot_nav.app.config",),
        ("fitorobot_nav.app.plan",),  # the run plan: below the launcher and the in-process runner
        ("fitorobot_nav.app",),  # everything else: the runners, the commands, the experiments
    ),
}

#: functions over 60 lines that are declarative tables (one entry a line), by qualified name
TABLES: frozenset[str] = frozenset()

#: TEMPORARY (issue 28): over 60 lines today, in files that other work of the same session is
#: changing (the tube MPC's certificates, paths, the Kalman core and the localiser registry);
#: each is to be split there, and its name taken off this list
ALLOWED_LONG: frozenset[str] = frozenset()

MAX_LINES = 60
_NAMED = re.compile(r"^(fitorobot_nav|fitorobot_msgs_py)(\.[A-Za-z_]\w*)+(:[A-Za-z_]\w*)?$")


@dataclass
class Tree:
    """The modules under ``root`` and what each one uses: (target, how, text) with ``how``
    import | type-checking | string."""

    root: Path
    files: dict[str, Path] = field(default_factory=dict)
    uses: dict[str, set[tuple[str, str, str]]] = field(default_factory=dict)
    unresolved: list[str] = field(default_factory=list)


@functools.cache
def _parse(text: str) -> ast.Module:
    """A module's syntax tree, parsed once per text (the planted copies share all files but one)."""
    return ast.parse(text)


def _read(path: Path) -> ast.Module:
    return _parse(path.read_text(encoding="utf-8"))


def _modules(root: Path) -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for f in (root / pkg).rglob("*.py"):
            parts = f.relative_to(root).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _owner(name: str, mods: dict[str, Path]) -> str | None:
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


def _defines(path: Path, attr: str) -> bool:
    """Whether module ``path`` binds ``attr`` at its top level (def, class, assignment, import)."""
    for node in _read(path).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and node.name == attr:
            return True
        targets: list[ast.expr] = []
        if isinstance(node, ast.Assign):
            targets = node.targets
        elif isinstance(node, ast.AnnAssign):
            targets = [node.target]
        if any(isinstance(t, ast.Name) and t.id == attr for t in targets):
            return True
        if isinstance(node, (ast.Import, ast.ImportFrom)) and any((a.asname or a.name) == attr for a in node.names):
            return True
    return False


Ref = tuple[tuple[str, ...], str, str, str | None]  # (names, best first; how; text; a string's name)


@functools.cache
def _refs(text: str, me: str, is_pkg: bool) -> tuple[Ref, ...]:
    """What one module's source refers to, before it is matched against a tree."""
    found: list[Ref] = []

    def visit(node: ast.AST, how: str) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.body:
                visit(child, "type-checking")
            for child in node.orelse:
                visit(child, how)
            return
        if isinstance(node, ast.Import):
            found.extend(((a.name,), how, f"import {a.name}", None) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = me.split(".")[: len(me.split(".")) - node.level + (1 if is_pkg else 0)]
                base = ".".join(up + ([base] if base else []))
            found.extend(((f"{base}.{a.name}", base), how, f"from {base} import {a.name}", None) for a in node.names)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and _NAMED.match(node.value):
            mod, _, attr = node.value.partition(":")
            found.append(((mod,), "string", repr(node.value), attr))
        for child in ast.iter_child_nodes(node):
            visit(child, how)

    visit(_parse(text), "import")
    return tuple(found)


def _uses(text: str, me: str, is_pkg: bool, mods: dict[str, Path], unresolved: list[str]
          ) -> set[tuple[str, str, str]]:
    found: set[tuple[str, str, str]] = set()
    for names, how, shown, attr in _refs(text, me, is_pkg):
        name = next((n for n in names if n in mods), names[-1])
        owner = _owner(name, mods)
        if how == "string" and (owner != names[0] or (attr and not _defines(mods[names[0]], attr))):
            unresolved.append(f"{me}: {shown} names no module of the tree, or a name it does not define")
        if owner is not None and owner != me:
            found.add((owner, how, shown))
    return found


def read_tree(root: Path = ROOT) -> Tree:
    t = Tree(root, _modules(root))
    for m, f in t.files.items():
        t.uses[m] = _uses(f.read_text(encoding="utf-8"), m, f.name == "__init__.py", t.files, t.unresolved)
    return t


def _longest(module: str, prefixes: tuple[str, ...]) -> str | None:
    best = None
    for u in prefixes:
        if (module == u or module.startswith(u + ".")) and (u != "fitorobot_nav" or module == u):
            if best is None or len(u) > len(best):
                best = u
    return best


def place(module: str) -> tuple[int, str, int]:
    """(layer, unit, room): the unit is the longest layer entry the module is in; the room
    its index in the unit's ROOMS (0 where the unit has none)."""
    hits = [(i, u) for i, units in enumerate(LAYERS) if (u := _longest(module, units)) is not None]
    assert hits, f"{module} is in no layer: place it in LAYERS"
    layer, unit = max(hits, key=lambda h: len(h[1]))
    rooms = ROOMS.get(unit, ())
    if not rooms:
        return layer, unit, 0
    found = [(k, p) for k, prefixes in enumerate(rooms) if (p := _longest(module, prefixes)) is not None]
    assert found, f"{module} is in no room of {unit}: place it in ROOMS"
    return layer, unit, max(found, key=lambda h: len(h[1]))[0]


def against_the_order(tree: Tree) -> list[str]:
    bad = []
    for m, deps in sorted(tree.uses.items()):
        lm, um, rm = place(m)
        for d, how, text in sorted(deps):
            ld, ud, rd = place(d)
            if ld > lm or (ld == lm and ud != um) or (ud == um and rd > rm):
                bad.append(f"{m} ({um}, room {rm}) uses {d} ({ud}, room {rd}): {how} {text}")
        if um == "fitorobot_msgs_py":  # the message package stands alone
            bad += [f"{m} uses {d}: {how} {text}" for d, how, text in sorted(deps) if not d.startswith(um)]
    return bad


def circles(tree: Tree) -> list[list[str]]:
    """Strongly connected components of the import graph (imports and type-checking imports;
    a registry string is a lazy reference, checked against the order only)."""
    graph = {m: sorted({d for d, how, _ in deps if how != "string"}) for m, deps in tree.uses.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def strong(v: str) -> None:  # Tarjan
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def long_functions(root: Path = ROOT) -> list[str]:
    out = []
    for pkg in PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            mod = ".".join(f.relative_to(root).with_suffix("").parts)
            for node, qual in _functions(_read(f), mod):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                if n > MAX_LINES and qual not in TABLES | ALLOWED_LONG:
                    out.append(f"{f.relative_to(root)}:{node.lineno} {qual}: {n} lines")
    return out


def _functions(tree: ast.AST, prefix: str) -> list[tuple[ast.FunctionDef | ast.AsyncFunctionDef, str]]:
    out: list[tuple[ast.FunctionDef | ast.AsyncFunctionDef, str]] = []
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            out.append((node, f"{prefix}.{node.name}"))
            out += _functions(node, f"{prefix}.{node.name}")
        elif isinstance(node, ast.ClassDef):
            out += _functions(node, f"{prefix}.{node.name}")
        else:
            out += _functions(node, prefix)
    return out


def problems(root: Path = ROOT) -> list[str]:
    """Everything the tests below assert on, as one list (for the planted copies)."""
    tree = read_tree(root)
    return [*against_the_order(tree), *(f"circle: {c}" for c in circles(tree)), *tree.unresolved,
            *long_functions(root)]


# ------------------------------------------------------------------ the tree as it is


def test_every_dependency_goes_down_the_layers_and_rooms() -> None:
    bad = against_the_order(read_tree())
    assert not bad, "dependencies against the layers:\n" + "\n".join(bad)


def test_no_import_circles() -> None:
    found = circles(read_tree())
    assert not found, f"import circles: {found}"


def test_every_registry_string_resolves() -> None:
    tree = read_tree()
    assert not tree.unresolved, "\n".join(tree.unresolved)
    strings = sum(how == "string" for deps in tree.uses.values() for _, how, _ in deps)
    assert strings >= 30, strings  # the registries are read (35 strings today)


def test_no_function_is_over_60_lines() -> None:
    long = long_functions()
    assert not long, "\n".join(long)


def test_the_long_function_lists_name_only_long_functions() -> None:
    """An entry of TABLES or ALLOWED_LONG that is no longer a function over 60 lines (split,
    renamed, moved) is taken off: the lists only shrink."""
    long = set()
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            mod = ".".join(f.relative_to(ROOT).with_suffix("").parts)
            long |= {q for node, q in _functions(_read(f), mod) if (node.end_lineno or node.lineno) - node.lineno >= MAX_LINES}
    stale = sorted((TABLES | ALLOWED_LONG) - long)
    assert not stale, f"no longer functions over {MAX_LINES} lines: {stale}"


def test_the_reader_sees_what_it_must() -> None:
    mods = {"fitorobot_nav.core.a": Path(), "fitorobot_nav.core.b": Path(), "fitorobot_nav.app.c": Path()}
    src = ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from fitorobot_nav.app import c\n"
           "def f():\n    from . import b\n    import fitorobot_nav.app.c\n")
    got = _uses(src, "fitorobot_nav.core.a", False, mods, [])
    assert {(d, how) for d, how, _ in got} == {("fitorobot_nav.app.c", "type-checking"),
                                               ("fitorobot_nav.core.b", "import"), ("fitorobot_nav.app.c", "import")}
    assert place("fitorobot_nav.core.sim.plant") == (1, "fitorobot_nav.core", 4)
    assert place("fitorobot_nav.core.planning")[2] < place("fitorobot_nav.core.control.base")[2]
    assert place("fitorobot_nav.bags.recorder")[0] == place("fitorobot_nav.nodes.common")[0] == 4
    assert place("fitorobot_nav.app.plan")[2] < place("fitorobot_nav.app.launcher")[2]


# ------------------------------------------------------------------ planted violations

_FN_150 = "\n\ndef planted_long():\n" + "".join(f"    x{k} = {k}\n" for k in range(149)) + "    return x0\n"

#: (name, file, text appended to it, words the report must contain)
PLANTED = [
    ("import_module of app inside core", "fitorobot_nav/core/models.py",
     "\n\ndef planted():\n    import importlib\n\n    return importlib.import_module('fitorobot_nav.app.cli')\n",
     "fitorobot_nav.core.models (fitorobot_nav.core, room 0) uses fitorobot_nav.app.cli"),
    ("registry string from core to app", "fitorobot_nav/core/control/registry.py",
     "\nPLANTED = {'x': 'fitorobot_nav.app.cli:main'}\n",
     "fitorobot_nav.core.control.registry (fitorobot_nav.core, room 3) uses fitorobot_nav.app.cli"),
    ("150-line function in core", "fitorobot_nav/core/frames.py", _FN_150,
     "fitorobot_nav.core.frames.planted_long: 151 lines"),
    ("type-checking import against core's rooms", "fitorobot_nav/core/planning.py",
     "\nfrom typing import TYPE_CHECKING\n\nif TYPE_CHECKING:\n    from fitorobot_nav.core.control.base import Controller\n",
     "fitorobot_nav.core.planning (fitorobot_nav.core, room 1) uses fitorobot_nav.core.control.base"),
    ("import against core's rooms", "fitorobot_nav/core/models.py",
     "\n\ndef planted():\n    from fitorobot_nav.core.sim import plant\n\n    return plant\n",
     "fitorobot_nav.core.models (fitorobot_nav.core, room 0) uses fitorobot_nav.core.sim.plant"),
    ("relative import out of core", "fitorobot_nav/core/vision/geometry.py",
     "\n\ndef planted():\n    from ...nodes import common\n\n    return common\n",
     "fitorobot_nav.core.vision.geometry (fitorobot_nav.core, room 2) uses fitorobot_nav.nodes.common"),
    ("a circle inside one room", "fitorobot_nav/core/sim/terrain.py",
     "\nfrom fitorobot_nav.core.sim import plant as _plant  # noqa\n", "circle: ['fitorobot_nav.core.sim.plant'"),
    ("a type-checking circle", "fitorobot_nav/core/sim/params.py",
     "\nfrom typing import TYPE_CHECKING\n\nif TYPE_CHECKING:\n    from fitorobot_nav.core.sim.plant import Plant\n",
     "circle: ['fitorobot_nav.core.sim.params', 'fitorobot_nav.core.sim.plant'"),
    ("a message type in core", "fitorobot_nav/core/metrics.py", "\nfrom fitorobot_msgs_py import Odometry\n",
     "fitorobot_nav.core.metrics (fitorobot_nav.core, room 0) uses fitorobot_msgs_py"),
    ("the messages using the stack", "fitorobot_msgs_py/helpers.py", "\nimport fitorobot_nav.params\n",
     "fitorobot_msgs_py.helpers uses fitorobot_nav.params"),
    ("nodes using bags", "fitorobot_nav/nodes/tf.py", "\nimport fitorobot_nav.bags.recorder\n",
     "fitorobot_nav.nodes.tf (fitorobot_nav.nodes, room 0) uses fitorobot_nav.bags.recorder"),
    ("the run plan using its runner", "fitorobot_nav/app/plan.py",
     "\n\ndef planted():\n    from fitorobot_nav.app import launcher\n\n    return launcher\n",
     "fitorobot_nav.app.plan (fitorobot_nav.app, room 2) uses fitorobot_nav.app.launcher"),
    ("a registry string naming nothing", "fitorobot_nav/nodes/registry.py",
     "\nPLANTED = {'x': 'fitorobot_nav.nodes.plant_node:no_such_factory'}\n",
     "fitorobot_nav.nodes.registry: 'fitorobot_nav.nodes.plant_node:no_such_factory' names no module"),
    ("a registry string naming a missing module", "fitorobot_nav/runtime/api.py",
     "\nPLANTED = {'x': 'fitorobot_nav.runtime.no_such_backend:Transport'}\n",
     "'fitorobot_nav.runtime.no_such_backend:Transport' names no module"),
]


@pytest.fixture(scope="module")
def clean_copy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tree copied once, checked clean (the planted copies start from it)."""
    root = tmp_path_factory.mktemp("tree")
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, root / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "config"))
    assert problems(root) == []
    return root


@pytest.mark.parametrize("name, rel, text, words", PLANTED, ids=[p[0] for p in PLANTED])
def test_a_planted_violation_is_caught(clean_copy: Path, tmp_path: Path, name: str, rel: str, text: str,
                                       words: str) -> None:
    root = tmp_path / "tree"
    shutil.copytree(clean_copy, root)
    target = root / rel
    assert target.is_file(), rel
    target.write_text(target.read_text(encoding="utf-8") + text, encoding="utf-8")
    found = problems(root)
    assert any(words in line for line in found), (name, found)


def _run_walk():  # type: ignore[no-untyped-def]
    import importlib.util

    spec = importlib.util.spec_from_file_location("run_walk", ROOT / "tools" / "run_walk.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_run_options_reach_every_node_in_a_short_walk_down() -> None:
    """Issue 28's figure, by tools/run_walk.py (the call-graph walk of the run options, a
    one-second default run under sys.setprofile): the command line to each node's factory in
    at most 6 modules and no climb back. Measured: 4 modules (app.cli -> app.plan ->
    app.launch -> nodes.X), 0 climbs, on every one of the six nodes."""
    rw = _run_walk()
    walk = rw.trace([])
    paths = rw.per_node(walk.steps)
    assert {p.rsplit(".", 1)[1] for p in paths} == {"plant_node", "localiser_node", "planner_node",
                                                   "controller_node", "track_loops_node", "evaluation_node"}
    node, path = rw.longest(walk)
    assert len(set(path)) <= 6 and rw.climbs(path) == [], (node, path)
    # the tool can fail: the hand-over through the transport (what the runner did before) is a climb back
    old = ["fitorobot_nav.app.cli", "fitorobot_nav.app.launch", "fitorobot_nav.runtime.inproc",
           "fitorobot_nav.nodes.plant_node"]
    assert rw.climbs(old) == [("fitorobot_nav.runtime.inproc", "fitorobot_nav.nodes.plant_node")]
