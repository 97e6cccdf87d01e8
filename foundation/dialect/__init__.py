"""The companion's MAVLink dialect: ``morphogear.xml`` and the pymavlink library made from it.

``morphogear.xml`` (package data beside this file) includes ArduPilot's ``ardupilotmega.xml`` and
adds the companion's commands (``MAV_CMD_MORPHOGEAR_*``, ids 61000-61007) and its status message
(``MORPHOGEAR_STATUS``, id 61000); docs/dialect.md describes them field by field.

The Python library is never kept in the source tree, where it could drift from the XML:
:func:`module` generates it with pymavlink's own generator (``mavgen``) on first use, into a
cache folder (:func:`cache_dir`), under a name keyed by the XML's hash and pymavlink's version,
and imports it as ``pymavlink.dialects.v20.morphogear`` (so ``mavutil.set_dialect("morphogear")``
finds it in the same process). A changed XML or another pymavlink release generates a fresh
one. Two processes that start together may both generate it; each writes its own temporary
file and renames it into place, so neither reads a half-written module.

:func:`install_for_pymavlink` copies the XML beside pymavlink's own definitions, where another
program's pymavlink (MAVProxy's ``--dialect morphogear``, ``mavlogdump.py --dialect morphogear``)
generates it by itself.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import os
import shutil
import sys
import tempfile
import threading
from pathlib import Path
from types import ModuleType

from foundation.errors import MorphoGearError

XML_PATH = Path(__file__).with_name("morphogear.xml")
DIALECT_NAME = "morphogear"
MODULE_NAME = f"pymavlink.dialects.v20.{DIALECT_NAME}"
CACHE_ENV = "MORPHOGEAR_CACHE_DIR"      # where the generated library goes (default: the user's cache)
INCLUDE = "ardupilotmega.xml"
ID_RANGE = range(61000, 61100)          # the command and message ids the dialect owns

_lock = threading.Lock()
_module: ModuleType | None = None


class DialectError(MorphoGearError):
    """The dialect could not be generated or loaded (the reason names the step and the file)."""


def xml_text() -> str:
    """The dialect's XML, as shipped."""
    return XML_PATH.read_text(encoding="utf-8")


def _pymavlink_definitions() -> Path:
    """The folder of pymavlink's own MAVLink 2 definitions (``ardupilotmega.xml`` and the files
    it includes), which pymavlink ships beside its generated libraries."""
    import pymavlink.dialects.v20 as v20

    return Path(v20.__file__).resolve().parent


def _pymavlink_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("pymavlink")
    except PackageNotFoundError:        # a source checkout of pymavlink
        return "unknown"


def library_key() -> str:
    """What the generated library depends on, as a short hash: the XML's bytes, pymavlink's
    version (its generator and the definitions the XML includes) and the Python version."""
    h = hashlib.sha256(XML_PATH.read_bytes())
    h.update(f"|pymavlink {_pymavlink_version()}|python {sys.version_info[0]}.{sys.version_info[1]}".encode())
    return h.hexdigest()[:16]


def cache_dir() -> Path:
    """Where the generated library is kept: ``$MORPHOGEAR_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/morphogear/dialect`` (``~/.cache/...``), else, when that cannot be
    written, a folder of this user's in the system's temporary folder.

    Raises:
        DialectError: ``$MORPHOGEAR_CACHE_DIR`` is set but cannot be created or written.
    """
    env = os.environ.get(CACHE_ENV)
    if env:
        d = Path(env)
        try:
            d.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DialectError(f"${CACHE_ENV}={env}: cannot create it: {exc}") from exc
        if not os.access(d, os.W_OK):
            raise DialectError(f"${CACHE_ENV}={env}: not writable")
        return d
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    for d in (base / "morphogear" / "dialect",
              Path(tempfile.gettempdir()) / f"morphogear-{os.getuid()}" / "dialect"):
        try:
            d.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(d, os.W_OK):
            return d
    raise DialectError(f"no writable cache folder for the generated dialect (set ${CACHE_ENV})")


def generate(out_py: Path, *, validate: bool = False) -> Path:
    """Generate the Python library of the dialect into ``out_py`` with pymavlink's mavgen.

    ``validate`` checks the XML (and the files it includes) against MAVLink's schema first,
    which needs ``lxml``; without lxml mavgen skips the check and says so.

    Raises:
        DialectError: mavgen refused the XML (its output is in the message).
    """
    from pymavlink.generator import mavgen, mavparse

    out_py = Path(out_py)
    out_py.parent.mkdir(parents=True, exist_ok=True)
    include = _pymavlink_definitions() / INCLUDE
    if not include.is_file():
        raise DialectError(f"pymavlink has no {INCLUDE} at {include}: it is needed to generate the dialect")
    text = xml_text()
    tag = f"<include>{INCLUDE}</include>"
    if tag not in text:
        raise DialectError(f"{XML_PATH}: expected {tag}")
    with tempfile.TemporaryDirectory(prefix="morphogear-dialect-") as tmp:
        # the include resolves against the folder of the file that includes it: point it at
        # pymavlink's own copy (ardupilotmega.xml then finds common.xml and the rest beside it)
        xml = Path(tmp) / f"{DIALECT_NAME}.xml"
        xml.write_text(text.replace(tag, f"<include>{include}</include>"), encoding="utf-8")
        # (mavgen names its output NAME.py whatever it is given: the partial file ends in .py too)
        partial = out_py.with_name(f".{out_py.stem}.{os.getpid()}.{threading.get_ident()}.partial.py")
        opts = mavgen.Opts(str(partial), wire_protocol=mavparse.PROTOCOL_2_0, language="Python3",
                           validate=validate)
        said = io.StringIO()
        try:
            with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
                ok = mavgen.mavgen(opts, [str(xml)])
        except SystemExit:              # mavgen exits on some errors
            ok = False
        except Exception as exc:        # noqa: BLE001 - the generator raises assorted errors
            said.write(f"{type(exc).__name__}: {exc}")
            ok = False
        if not ok or not partial.is_file():
            with contextlib.suppress(OSError):
                partial.unlink()
            tail = "\n".join(said.getvalue().strip().splitlines()[-8:])
            raise DialectError(f"mavgen refused {XML_PATH.name}:\n{tail}")
        os.replace(partial, out_py)
    return out_py


def library_path() -> Path:
    """Where the generated library for this XML and this pymavlink is (or will be) cached."""
    return cache_dir() / f"{DIALECT_NAME}_{library_key()}.py"


def module() -> ModuleType:
    """The dialect's pymavlink library (``MAVLink``, ``MAVLink_morphogear_status_message``,
    ``MAV_CMD_MORPHOGEAR_*``, every ardupilotmega message), generated on first use.

    Raises:
        DialectError: it could not be generated or imported.
    """
    global _module
    with _lock:
        if _module is not None:
            return _module
        path = library_path()
        if not path.is_file():
            generate(path)
        spec = importlib.util.spec_from_file_location(MODULE_NAME, path)
        if spec is None or spec.loader is None:
            raise DialectError(f"{path}: cannot be imported")
        mod = importlib.util.module_from_spec(spec)
        try:
            spec.loader.exec_module(mod)
        except Exception as exc:        # noqa: BLE001 - a damaged cache file: say which
            raise DialectError(f"{path}: the generated dialect does not import ({exc}); delete it "
                               "and it is generated again") from exc
        import pymavlink.dialects.v20 as v20

        sys.modules[MODULE_NAME] = mod
        setattr(v20, DIALECT_NAME, mod)
        _module = mod
        return mod


def install_for_pymavlink(folder: Path | None = None) -> Path:
    """Copy ``morphogear.xml`` into pymavlink's definitions folder (or ``folder``), where
    pymavlink's ``mavutil.set_dialect("morphogear")`` finds it in any program (MAVProxy's
    ``--dialect morphogear``) and generates the library beside it. Returns the copy's path.

    Raises:
        DialectError: the folder cannot be written (pymavlink installed for another user: use
            a virtual environment, or run it as that user).
    """
    d = Path(folder) if folder is not None else _pymavlink_definitions()
    target = d / f"{DIALECT_NAME}.xml"
    try:
        shutil.copyfile(XML_PATH, target)
        stale = d / f"{DIALECT_NAME}.py"          # a library generated from an older copy
        if stale.exists():
            stale.unlink()
    except OSError as exc:
        raise DialectError(f"cannot write {target}: {exc}") from exc
    return target
