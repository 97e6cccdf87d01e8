"""The package as a user installs it (docs/install.md).

* The wheel, built the way PyPA's ``build`` builds it (an sdist, then the wheel from the sdist),
  carries the params and the example missions, and declares the extras by use.
* The robot install: that wheel in a fresh venv with its dependencies only (no extras), at the
  versions of constraints.txt, run from another folder: ``--version``, ``params show``, the
  companion's help, the examples; and a simulation command that says which extra to install.
* The robot's code imports no module of an extra (MuJoCo, matplotlib, Pillow), checked with an
  import blocker in this environment too, which needs no network.
* Every third-party import is declared, in the group its floor may use, and pinned in
  constraints.txt within the bounds pyproject.toml allows.
"""

from __future__ import annotations

import ast
import email.parser
import json
import os
import subprocess
import sys
import textwrap
import tomllib
import zipfile
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

from foundation.params import bundled_params_dir
from morphogear.examples import example_files
from tests import REPO

pytestmark = pytest.mark.timeout(900)

PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
EXTRAS = tuple(PYPROJECT["optional-dependencies"])
SIM_ONLY = ("mujoco", "matplotlib", "PIL")       # modules the robot install must not need


def _requirements(group: str) -> list[Requirement]:
    raw = PYPROJECT["dependencies"] if group == "core" else PYPROJECT["optional-dependencies"][group]
    return [Requirement(r) for r in raw]


def _clean_env(**extra: str) -> dict[str, str]:
    """The environment of a user's shell: no PYTHONPATH into this tree, no params override."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MORPHOGEAR_PARAMS", "VIRTUAL_ENV")}
    env.update(PYTHONUNBUFFERED="1", **extra)
    return env


# ---------------------------------------------------------------------------------------------
# The wheel


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    r = subprocess.run([sys.executable, "-m", "build", "--no-isolation", "--outdir", str(out), str(REPO)],
                       capture_output=True, text=True, timeout=300, env=_clean_env())
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    (whl,) = out.glob("morphogear-*.whl")
    return whl


def test_the_wheel_carries_the_params_the_examples_and_the_extras(wheel):
    version = PYPROJECT["version"]
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        meta = email.parser.Parser().parsestr(z.read(f"morphogear-{version}.dist-info/METADATA").decode())
        entry_points = z.read(f"morphogear-{version}.dist-info/entry_points.txt").decode()
    params = sorted(p.name for p in bundled_params_dir().iterdir() if p.suffix in (".toml", ".parm"))
    assert {"robot.toml", "gait.toml", "fc_defaults.parm"} <= set(params)
    assert not [n for n in params if f"foundation/params_data/{n}" not in names]
    assert not [p.name for p in example_files() if f"morphogear/examples/{p.name}" not in names]
    assert {"foundation/dialect/morphogear.xml", "companion/foxglove_layout.json"} <= names
    assert not [n for n in names if n.startswith("foundation/dialect/") and n.endswith(".py")
                and not n.endswith("__init__.py")]                    # generated on first use, not shipped
    assert "morphogear = morphogear.cli:main" in entry_points
    assert meta["Version"] == version
    assert sorted(meta.get_all("Provides-Extra")) == sorted(EXTRAS)
    requires = [Requirement(r) for r in meta.get_all("Requires-Dist")]

    def names_for(extra: str | None) -> set[str]:
        return {canonicalize_name(r.name) for r in requires
                if (r.marker is None) == (extra is None) and (extra is None or r.marker.evaluate({"extra": extra}))}

    core = names_for(None)
    assert {"numpy", "scipy", "pymavlink", "mavsdk", "dynamixel-sdk", "pyserial", "filterpy"} <= core
    assert not core & {"mujoco", "matplotlib", "pillow", "mavproxy", "pytest"}
    assert {"mujoco", "matplotlib", "pillow"} <= names_for("sim")
    assert names_for("mavproxy") == {"mavproxy"}
    assert names_for("foxglove") == {"foxglove-sdk"} and "foxglove-sdk" not in core
    assert "mavproxy" not in names_for("test")


@pytest.fixture(scope="module")
def robot_install(wheel, tmp_path_factory) -> dict[str, Path]:
    """The wheel and its dependencies (no extras) in a fresh venv, at the constraints' versions."""
    root = tmp_path_factory.mktemp("robot")
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q",
                        "-c", str(REPO / "constraints.txt"), str(wheel)],
                       capture_output=True, text=True, timeout=600, env=_clean_env())
    assert r.returncode == 0, "the robot install failed:\n" + r.stdout[-3000:] + r.stderr[-3000:]
    elsewhere = root / "somewhere-else"
    elsewhere.mkdir()
    return {"venv": venv, "python": py, "cwd": elsewhere}


def _run(inst: dict[str, Path], *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    bin_dir = inst["venv"] / "bin"
    cmd = [str(bin_dir / args[0]), *args[1:]]
    return subprocess.run(cmd, cwd=inst["cwd"], capture_output=True, text=True, timeout=timeout,
                          env=_clean_env(PATH=f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}"))


def test_the_installed_wheel_runs_from_another_folder(robot_install):
    r = _run(robot_install, "morphogear", "--version")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"morphogear {PYPROJECT['version']}"
    r = _run(robot_install, "morphogear", "params", "show", "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    params_dir = Path(data["params_dir"])
    assert params_dir.is_relative_to(robot_install["venv"].resolve()), params_dir   # the installed copy
    assert data["robot"]["body"]["mass_kg"] == 10.4 and data["gait"]["common"]["step_length_m"] == 0.21
    r = _run(robot_install, "morphogear", "examples")
    assert r.returncode == 0 and str(robot_install["venv"].resolve()) in r.stdout, r.stdout + r.stderr
    r = _run(robot_install, "python", "-m", "morphogear.examples.land_and_walk", "--help")
    assert r.returncode == 0 and "--connection" in r.stdout, r.stderr


def test_the_installed_wheel_generates_its_dialect(robot_install, tmp_path):
    """The dialect's library is made from the installed XML on first use, into the cache."""
    cache = tmp_path / "cache"
    probe = ("from foundation import dialect; m = dialect.module(); "
             "print(dialect.XML_PATH); print(m.__file__); print(m.MAVLINK_MSG_ID_MORPHOGEAR_STATUS)")
    bin_dir = robot_install["venv"] / "bin"
    r = subprocess.run([str(bin_dir / "python"), "-c", probe], cwd=robot_install["cwd"], capture_output=True,
                       text=True, timeout=120, env=_clean_env(MORPHOGEAR_CACHE_DIR=str(cache)))
    assert r.returncode == 0, r.stderr
    xml, lib, msg_id = r.stdout.split()
    assert Path(xml).is_relative_to(robot_install["venv"].resolve()) and Path(lib).parent == cache
    assert msg_id == "61000"


def test_the_robot_install_has_no_simulation_modules_and_runs_the_companion(robot_install):
    probe = textwrap.dedent(f"""
        import importlib.util, json, sys
        import companion.app, morphogear.client, morphogear.mission, morphogear.cli
        morphogear.cli.build_parser()
        print(json.dumps({{"installed": [m for m in ("mujoco",) if importlib.util.find_spec(m)],
                          "imported": [m for m in {SIM_ONLY!r} if m in sys.modules],
                          "foundation": sys.modules["foundation"].__file__}}))
    """)
    r = _run(robot_install, "python", "-c", probe)
    assert r.returncode == 0, r.stderr
    seen = json.loads(r.stdout)
    assert seen["installed"] == [] and seen["imported"] == [], seen
    assert Path(seen["foundation"]).is_relative_to(robot_install["venv"]), seen
    r = _run(robot_install, "morphogear", "companion", "--help")
    assert r.returncode == 0 and "--servos" in r.stdout, r.stderr


@pytest.mark.parametrize("command", [("sim", "--duration", "0.1"), ("demo",)])
def test_a_simulation_command_on_the_robot_install_names_the_extra(robot_install, command):
    r = _run(robot_install, "morphogear", *command)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'morphogear[sim]'" in lines[0] and "mujoco" in lines[0], r.stderr
    assert f"morphogear {command[0]}: error:" in lines[0]


# ---------------------------------------------------------------------------------------------
# The robot's imports, in this environment (no network): the simulation modules blocked

BLOCKER = textwrap.dedent(f"""
    import importlib.abc, sys

    class _RobotInstall(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in {SIM_ONLY!r}:
                raise ModuleNotFoundError(f"No module named {{name!r}} (blocked: a robot install)", name=name)
            return None

    sys.meta_path.insert(0, _RobotInstall())
""")


def _blocked(code: str, tmp_path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCKER + textwrap.dedent(code)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120, env=_clean_env())


def test_the_blocker_blocks(tmp_path):
    r = _blocked("import mujoco\n", tmp_path)
    assert r.returncode != 0 and "blocked: a robot install" in r.stderr


def test_the_companion_and_the_cli_import_without_the_simulation_modules(tmp_path):
    r = _blocked(f"""
        import contextlib, io, sys
        import companion.app, companion.servo.driver, companion.estimator, companion.calibration
        import morphogear.client, morphogear.mission
        from morphogear.cli import main
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            try:
                main(["companion", "--help"])
            except SystemExit as done:
                assert done.code == 0, done.code
        assert "--servos" in out.getvalue()
        assert main(["params", "show", "--json"]) == 0
        assert main(["sim", "--duration", "0.1"]) == 2
        assert main(["gait", "plot"]) == 2
        print("imported:", sorted(m for m in sys.modules if m.split(".")[0] in {SIM_ONLY!r}))
    """, tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert "imported: []" in r.stdout
    errors = [line for line in r.stderr.splitlines() if line.startswith("morphogear ")]
    assert errors == ["morphogear sim: error: this command needs the [sim] extra (module 'mujoco' is not "
                      "installed): pip install 'morphogear[sim]'",
                      "morphogear gait: error: this command needs the [sim] extra (module 'matplotlib' is not "
                      "installed): pip install 'morphogear[sim]'"], r.stderr


# ---------------------------------------------------------------------------------------------
# Every import declared

OURS = ("foundation", "modes", "companion", "mav_sim_stub", "morphogear", "tests", "bench")
# where an import sits -> the dependency groups it may use (the longest matching prefix wins)
ALLOWED = {
    "foundation": ("core",),
    "modes": ("core",),
    "companion": ("core",),
    "companion/foxglove_view.py": ("core", "foxglove"),   # --foxglove / --mcap, imported only then
    "companion/foxglove_export.py": ("core", "foxglove"),  # morphogear log export, imported only then
    "morphogear": ("core", "sim", "foxglove"),  # the CLI's simulation and Foxglove commands; the blocker test checks the rest
    "morphogear/client.py": ("core",),        # the off-board helpers a mission script imports
    "morphogear/mission.py": ("core",),
    "morphogear/examples": ("core",),
    "mav_sim_stub": ("core", "sim"),
    "mav_sim_stub/experiments/pool.py": ("core", "sim", "ray"),  # --ray: imported only then
    "tests": ("core", *EXTRAS),
    "bench": ("core", *EXTRAS),
}
# imported inside a try, used only when installed: module -> where and what for
OPTIONAL = {"imageio": "mav_sim_stub/physics/video.py writes an MP4 when it is there, else a GIF"}


def _third_party_imports() -> list[tuple[str, int, str]]:
    """(file relative to the repo, line, top-level module) of every import of a module that is
    neither the standard library's, nor ours, nor a script beside the importing file."""
    out = []
    for pkg in OURS:
        for path in sorted((REPO / pkg).rglob("*.py")):
            rel = path.relative_to(REPO).as_posix()
            for node in ast.walk(ast.parse(path.read_text(), filename=rel)):
                if isinstance(node, ast.Import):
                    mods = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                    mods = [node.module]
                else:
                    continue
                for mod in mods:
                    top = mod.split(".")[0]
                    if top in sys.stdlib_module_names or top in OURS:
                        continue
                    if (path.parent / f"{top}.py").exists() or (path.parent / top).is_dir():
                        continue
                    out.append((rel, node.lineno, top))
    return out


def _groups_of(rel: str) -> tuple[str, ...]:
    best = max((k for k in ALLOWED if rel == k or rel.startswith(k + "/")), key=len)
    return ALLOWED[best]


def test_the_import_walk_sees_the_imports_the_issue_named():
    found = {(rel, top) for rel, _, top in _third_party_imports()}
    assert ("companion/estimator.py", "scipy") in found and ("companion/servo/port.py", "serial") in found
    assert ("companion/estimator.py", "filterpy") in found
    assert any(rel.startswith("mav_sim_stub/") and top == "mujoco" for rel, top in found)


def test_every_third_party_import_is_declared_where_its_floor_may_use_it():
    dists = metadata.packages_distributions()
    declared = {g: {canonicalize_name(r.name) for r in _requirements(g)} for g in ("core", *EXTRAS)}
    bad = []
    for rel, line, top in _third_party_imports():
        if top in OPTIONAL:
            continue
        names = {canonicalize_name(d) for d in dists.get(top, ())}
        if not names:
            bad.append(f"{rel}:{line} imports {top}: no installed distribution provides it")
            continue
        groups = _groups_of(rel)
        if not any(names & declared[g] for g in groups):
            bad.append(f"{rel}:{line} imports {top} ({', '.join(sorted(names))}): not declared in "
                       f"{' or '.join(groups)}")
    assert not bad, "\n".join(bad)


def test_every_robot_dependency_is_imported_by_the_robot_code():
    dists = metadata.packages_distributions()
    used = set()
    for rel, _, top in _third_party_imports():
        if _groups_of(rel) == ("core",) or rel.startswith("morphogear/"):
            used |= {canonicalize_name(d) for d in dists.get(top, ())}
    unused = {canonicalize_name(r.name) for r in _requirements("core")} - used
    assert not unused, f"declared for the robot but imported by none of its code: {sorted(unused)}"


def test_libraries_whose_internals_the_code_uses_have_an_upper_bound():
    """companion/mavparse.py works on pymavlink's parser internals, companion/servo/port.py on
    dynamixel-sdk's PortHandler; the 4.x API of mavsdk is not the 3.x one."""
    reqs = {canonicalize_name(r.name): r for r in _requirements("core")}
    for name in ("pymavlink", "dynamixel-sdk", "mavsdk"):
        assert any(s.operator in ("<", "<=", "==", "~=") for s in reqs[name].specifier), reqs[name]


# ---------------------------------------------------------------------------------------------
# The constraints file


def _pins() -> dict[str, Version]:
    pins = {}
    for line in (REPO / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        name, sep, ver = line.partition("==")
        assert sep, f"constraints.txt: {line!r} is not NAME==VERSION"
        pins[canonicalize_name(name)] = Version(ver)
    return pins


def test_the_constraints_pin_every_requirement_within_its_bounds():
    pins = _pins()
    bad = []
    for group in ("core", *EXTRAS):
        for req in _requirements(group):
            pin = pins.get(canonicalize_name(req.name))
            if pin is None:
                bad.append(f"{req.name} ({group}) is not pinned")
            elif not req.specifier.contains(pin, prereleases=True):
                bad.append(f"{req.name}=={pin} is outside {req} ({group})")
    assert not bad, "\n".join(bad) + "\n(make constraints, then make test)"


def test_the_constraints_pin_everything_the_full_install_pulls_in():
    """Every distribution that morphogear[all extras] requires, directly or through another
    package (as installed here), has a pin: a new dependency cannot arrive unpinned."""
    pins, needed = _pins(), set()
    todo = [("morphogear", frozenset(EXTRAS))]
    while todo:
        name, extras = todo.pop()
        try:
            requires = metadata.requires(name) or []
        except metadata.PackageNotFoundError:
            continue
        for req in map(Requirement, requires):
            if req.marker is not None and not any(req.marker.evaluate({"extra": e}) for e in (extras or {""})):
                continue
            key = canonicalize_name(req.name)
            if key == "morphogear" or (key, frozenset(req.extras)) in needed:
                continue
            needed.add((key, frozenset(req.extras)))
            todo.append((key, frozenset(req.extras)))
    missing = sorted({k for k, _ in needed} - set(pins))
    assert not missing, f"required but not pinned in constraints.txt: {missing} (make constraints)"
