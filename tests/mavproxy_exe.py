"""Where MAVProxy is, for the tests that run it as a real ground station, and the mark that
skips them, saying why, where the ``[mavproxy]`` extra is not installed."""

from __future__ import annotations

import importlib.util
import shutil
import sys
from pathlib import Path

import pytest


def _mavproxy_script() -> str | None:
    """The mavproxy.py of this interpreter's environment (else one on PATH); None without MAVProxy."""
    if importlib.util.find_spec("MAVProxy") is None:
        return None
    exe = Path(sys.executable).parent / "mavproxy.py"
    return str(exe) if exe.exists() else shutil.which("mavproxy.py")


MAVPROXY = _mavproxy_script()
needs_mavproxy = pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy is not installed: pip install "
                                    "'morphogear[mavproxy]' (make test installs it; it brings vtk and OpenCV)")
