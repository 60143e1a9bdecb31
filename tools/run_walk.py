"""Follow the run options from the command line to the nodes, as the program runs.

    python3 tools/run_walk.py [--list] [RUN OPTIONS ...]

Runs ``fitorobot-nav run --quiet --duration 1 [RUN OPTIONS]`` in this process under
``sys.setprofile`` and follows one object: the ``RunOptions`` the command line builds.
An object is *the options or made from them* when it is that instance, is returned by a
call that was handed one, or is a part of one (a dataclass field, a mapping value, a list
or tuple item: a run plan's graph, a node's parameters). Plain values (numbers, strings,
None, empty tuples) are not followed: they are read off the options, not the options
travelling. Every call into a ``fitorobot_nav`` module that is handed such an object is one
step of the walk; the walk ends at the node factories (``make_node``: what a node does with
its parameter file is the node's own business) and when the bus starts spinning.

A *climb back* is a step into a module on a higher floor than the step before: floors are
the layers of tests/test_layers.py (params 0, core 1, runtime 2, nodes and bags 3,
reporting 4, app 5). The figure per node is the walk from the command line to that node's
factory, without the steps spent building the other nodes; the script prints the largest.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import types
from collections.abc import Mapping
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

FLOORS = (("fitorobot_nav.app", 5), ("fitorobot_nav.cli", 5), ("fitorobot_nav.__main__", 5),
          ("fitorobot_nav.reporting", 4), ("fitorobot_nav.nodes", 3), ("fitorobot_nav.bags", 3),
          ("fitorobot_nav.runtime", 2), ("fitorobot_nav.core", 1), ("fitorobot_msgs_py", 0),
          ("fitorobot_nav", 0))
_PLAIN = (type(None), bool, int, float, complex, str, bytes, type, types.ModuleType, types.FunctionType,
          types.BuiltinFunctionType, types.MethodType)


#: objects the interpreter shares (None, small integers, the empty string): never the options' own
_SHARED = {id(v) for v in (None, "", *range(-5, 257))}


def _fresh(text: str) -> str:
    """``text`` as a new string object (not the interned literal), so that the walk can tell
    the command line's value from every other equal string."""
    return "".join(list(text))


#: every run option given on the command line, so that each value the options carry is the
#: command line's own object (the defaults' values, except the seed, kept above the small integers)
RUN_ARGS = ("--scenario", "circle", "--controller", "mpc", "--terrain", "gravel", "--localization", "fused",
            "--transport", "inproc", "--slip-source", "auto", "--duration", "1", "--seed", "1000",
            "--initial-error", "0", "0", "0", "--config", str(ROOT / "config" / "default.yaml"),
            "--profile", "book")


def floor(module: str) -> int:
    return next(f for prefix, f in FLOORS if module == prefix or module.startswith(prefix + "."))


class Walk:
    """The tracer: ``followed`` holds the ids (and a reference, so that no id is reused) of
    the options and of everything made from them."""

    def __init__(self, values: bool = False) -> None:
        self.values = values  # follow every value made from the options, not only the run's own objects
        self.followed: dict[int, Any] = {}
        self.returns: set[int] = set()  # frames handed a followed object: their result is followed too
        self.steps: list[tuple[str, str, str | None]] = []  # (module, function, node factory on the stack)
        self.done = False

    def follow(self, obj: Any, depth: int = 0) -> None:
        if type(obj).__module__ == "numpy":
            return  # arrays are values: a plan's trajectory samples
        if isinstance(obj, _PLAIN) or id(obj) in self.followed or depth > 6 or (type(obj) is tuple and not obj):
            return
        if not self.values and not _run_object(obj):
            return
        self.followed[id(obj)] = obj
        if type(obj).__name__ == "RunOptions" and self.values:  # its values too: each the command line's own object
            for f in dataclasses.fields(obj):
                v = getattr(obj, f.name)
                if isinstance(v, (str, int, float)) and not isinstance(v, bool) and id(v) not in _SHARED:
                    self.followed[id(v)] = v
        if type(obj).__name__ == "NodeSpec" and not self.values:
            self.followed[id(obj.parameters)] = obj.parameters  # the node's piece: its parameter file
            return
        if dataclasses.is_dataclass(obj):
            parts: Any = (getattr(obj, f.name) for f in dataclasses.fields(obj))
        elif isinstance(obj, Mapping):
            parts = obj.values()
        elif isinstance(obj, (list, tuple, set, frozenset)):
            parts = obj
        else:
            return
        for p in parts:
            self.follow(p, depth + 1)

    def _handed(self, frame: types.FrameType) -> bool:
        code = frame.f_code
        n = code.co_argcount + code.co_kwonlyargcount + bool(code.co_flags & 4) + bool(code.co_flags & 8)
        for name in code.co_varnames[:n]:
            v = frame.f_locals.get(name)
            if id(v) in self.followed and v is not None:
                return True
            if type(v).__name__ == "RunOptions":  # the walk starts where the command line builds them
                self.follow(v)
                return True
        return False

    def __call__(self, frame: types.FrameType, event: str, arg: Any) -> None:
        if self.done:
            return
        module = frame.f_globals.get("__name__", "")
        if event == "return":
            if id(frame) in self.returns:
                self.returns.discard(id(frame))
                if frame.f_code.co_name == "create_node":
                    self.followed[id(arg)] = arg  # the node's handle: its parameter file inside
                self.follow(arg)
                if frame.f_code.co_name == "__init__":  # a constructor's result is its self
                    self.follow(frame.f_locals.get("self"))
            return
        if event != "call" or not (module.startswith("fitorobot_nav") or module.startswith("fitorobot_msgs_py")):
            return
        if frame.f_code.co_name == "spin_until":
            self.done = True
            sys.setprofile(None)  # the nodes are built: the rest of the run is not traced
            return
        factory = _factory_on_stack(frame.f_back)
        if factory is not None:
            return  # inside a node factory: the node reads its own parameter file
        if _constructing(frame):
            return  # a dataclass being built (its generated __init__, its __post_init__): a put-down, not a stay
        if self._handed(frame):
            self.returns.add(id(frame))
            is_factory = frame.f_code.co_name == "make_node" and module.startswith("fitorobot_nav.nodes.")
            self.steps.append((module, frame.f_code.co_qualname, module if is_factory else None))


def _factory_on_stack(frame: types.FrameType | None) -> str | None:
    while frame is not None:
        m = frame.f_globals.get("__name__", "")
        if frame.f_code.co_name == "make_node" and m.startswith("fitorobot_nav.nodes."):
            return str(m)
        frame = frame.f_back
    return None


#: the run's own objects: what the object walk follows (with --values: every value made from them)
RUN_TYPES = ("RunOptions", "StackConfig", "RunPlan", "GraphPlan", "NodeSpec")


def _run_object(obj: Any) -> bool:
    return type(obj).__name__ in RUN_TYPES or (type(obj) is tuple and all(_run_object(o) for o in obj))


def _constructing(frame: types.FrameType | None) -> bool:
    """A dataclass's generated ``__init__`` (compiled from ``<string>``) or its
    ``__post_init__`` on the stack, below the command line's ``main`` (what called it, a
    test runner's code compiled from a string among it, is not the walk's)."""
    while frame is not None:
        if frame.f_code.co_name == "main" and frame.f_globals.get("__name__") == "fitorobot_nav.app.cli":
            return False
        if frame.f_code.co_filename == "<string>" or frame.f_code.co_name == "__post_init__":
            return True
        frame = frame.f_back
    return False


def rooms(steps: list[tuple[str, str, str | None]]) -> list[str]:
    """The modules of the walk in the order entered, consecutive repeats collapsed."""
    out: list[str] = []
    for m, _, _ in steps:
        if not out or out[-1] != m:
            out.append(m)
    return out


def climbs(path: list[str]) -> list[tuple[str, str]]:
    return [(a, b) for a, b in zip(path, path[1:]) if floor(b) > floor(a)]


def per_node(steps: list[tuple[str, str, str | None]]) -> dict[str, list[str]]:
    """Each node's walk: the steps before its factory, less the other nodes' factories (and
    the creation of their handles, the step just before each of them)."""
    out: dict[str, list[str]] = {}
    for k, (_, _, factory) in enumerate(steps):
        if factory is None:
            continue
        mine = [s for j, s in enumerate(steps[:k])
                if s[2] is None and not (j + 1 < k and steps[j + 1][2] is not None)]
        out[factory] = ["fitorobot_nav.app.cli", *rooms([*mine, steps[k]])]
    return out


def trace(run_args: list[str], values: bool = False) -> Walk:
    """The walk of one ``run --quiet --duration 1`` with ``run_args`` (see the module's text)."""
    import contextlib
    import io

    from fitorobot_nav.app.cli import main as cli_main

    walk = Walk(values=values)
    with tempfile.TemporaryDirectory() as tmp:
        argv_run = [_fresh(a) for a in ("run", "--quiet", "--out", str(Path(tmp) / "out"), *RUN_ARGS, *run_args)]
        sys.setprofile(walk)
        try:
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                rc = cli_main(argv_run)
        finally:
            sys.setprofile(None)
    if rc not in (0, 3, 4):  # a one-second run is marked degraded or timed out: it does not matter here
        raise RuntimeError(f"the run exited {rc}")
    return walk


def longest(walk: Walk) -> tuple[str, list[str]]:
    """The node whose walk has the most modules plus climbs back, and that walk."""
    worst: tuple[str, list[str]] = ("", [])
    for node, path in sorted(per_node(walk.steps).items()):
        if len(set(path)) + len(climbs(path)) > len(set(worst[1])) + len(climbs(worst[1])):
            worst = (node, path)
    return worst


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--list", action="store_true", help="list every step (module, function)")
    p.add_argument("--values", action="store_true",
                   help="follow every value made from the options (strings, sections, results), not only the "
                        "run's own objects (the options, the configuration, the plan, its graph and node specs)")
    args, run_args = p.parse_known_args(argv)
    try:
        walk = trace(run_args, args.values)
    except RuntimeError as exc:
        print(exc, file=sys.stderr)
        return 1
    if args.list:
        for m, fn, _ in walk.steps:
            print(f"  {floor(m)}  {m}:{fn}")
    whole = ["fitorobot_nav.app.cli", *rooms(walk.steps)]
    print(f"whole walk (all nodes): {len(set(whole))} modules, {len(climbs(whole))} climbs back, {len(walk.steps)} steps")
    for node, path in sorted(per_node(walk.steps).items()):
        c = climbs(path)
        print(f"to {node.rsplit('.', 1)[1]}: {len(set(path))} modules, {len(c)} climbs back: {' -> '.join(path)}"
              + (f"  [climbs: {', '.join(f'{a} -> {b}' for a, b in c)}]" if c else ""))
    node, path = longest(walk)
    print(f"longest walk to a node: {len(set(path))} modules, {len(climbs(path))} climbs back ({node})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
