"""The floors of the house: who may import whom (docs/architecture.md).

Every import statement in the project's packages, lazy ones inside functions included, is read
from the source (nothing is imported) and held against the floors, from the ground up:

1. ``foundation``: params schema and loaders, errors, protocol ids, control tables, maths.
2. ``modes``: pure controllers.
3. ``companion``: the program on the robot.
4. ``mav_sim_stub``: the simulated vehicle and the lockstep runner.
5. ``morphogear``: the command line and the off-board side (client helpers, mission runner).

An import may only point down (or within its own package). Inside a package, its folders
(subpackages) must not import each other in a loop. The off-board client and mission runner
import only the ground floor: a mission script's computer needs neither the robot's program
nor the simulator.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FLOORS = ("foundation", "modes", "companion", "mav_sim_stub", "morphogear")
OFFBOARD = ("morphogear/client.py", "morphogear/mission.py")


def _module_of(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import of one of the project's packages."""
    tree = ast.parse(path.read_text(), filename=str(path))
    me = _module_of(path).split(".")
    is_pkg = path.name == "__init__.py"
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = me if is_pkg else me[:-1]
                base = base[: len(base) - (node.level - 1)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            # "from pkg import sub" may name a submodule: count it as pkg.sub where it is one
            for a in node.names:
                sub = f"{name}.{a.name}"
                out.append((node.lineno, sub if _exists(sub) else name))
    return [(ln, m) for ln, m in out if m.split(".")[0] in FLOORS]


def _exists(module: str) -> bool:
    p = ROOT.joinpath(*module.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _sources(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _all_imports():
    for pkg in FLOORS:
        for path in _sources(pkg):
            for line, mod in _imports(path):
                yield pkg, path, line, mod


def test_the_floors_are_all_there():
    for pkg in FLOORS:
        assert (ROOT / pkg / "__init__.py").is_file(), pkg


def test_every_import_points_down_a_floor():
    bad = []
    for pkg, path, line, mod in _all_imports():
        target = mod.split(".")[0]
        if FLOORS.index(target) > FLOORS.index(pkg):
            bad.append(f"{path.relative_to(ROOT)}:{line} (floor {FLOORS.index(pkg) + 1}) imports {mod} "
                       f"(floor {FLOORS.index(target) + 1})")
    assert not bad, "imports that run up a floor:\n" + "\n".join(bad)


def test_the_offboard_side_imports_only_the_ground_floor():
    bad = []
    for rel in OFFBOARD:
        path = ROOT / rel
        for line, mod in _imports(path):
            if mod.split(".")[0] != "foundation" and not mod.startswith(("morphogear.client", "morphogear.mission")):
                bad.append(f"{rel}:{line} imports {mod}")
    assert not bad, "\n".join(bad)


def _folder(module: str) -> str:
    """The folder (package) a module lives in: ``companion.servo.driver`` -> ``companion.servo``."""
    parts = module.split(".")
    p = ROOT.joinpath(*parts)
    return module if (p / "__init__.py").is_file() else ".".join(parts[:-1])


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


@pytest.mark.parametrize("package", FLOORS)
def test_no_folder_loop_inside_a_package(package):
    graph: dict[str, set[str]] = defaultdict(set)
    where: dict[tuple[str, str], str] = {}
    for path in _sources(package):
        src = _folder(_module_of(path))
        for line, mod in _imports(path):
            if mod.split(".")[0] != package:
                continue
            dst = _folder(mod)
            if dst != src:
                graph[src].add(dst)
                where.setdefault((src, dst), f"{path.relative_to(ROOT)}:{line}")
    loop = _cycle(graph)
    assert loop is None, "folders importing each other in a loop: " + " -> ".join(loop) + "\n" + "\n".join(
        where[(a, b)] for a, b in zip(loop, loop[1:], strict=False) if (a, b) in where)


def test_the_checker_sees_a_forbidden_import(tmp_path):
    """The walk is not vacuous: a lazy import inside a function is found, relative ones resolved."""
    probe = ROOT / "modes" / "_floors_probe.py"
    probe.write_text("def f():\n    from companion.leg_loop.body import Body\n    from ..mav_sim_stub import physics\n")
    try:
        found = [m for _, m in _imports(probe)]
    finally:
        probe.unlink()
    assert "companion.leg_loop.body" in found and "mav_sim_stub.physics" in found
