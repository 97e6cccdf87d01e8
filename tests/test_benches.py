"""Every benchmark in bench/ still starts: its imports resolve against the present tree and its
``--help`` explains it (a bench is run by hand, so nothing else notices when one rots)."""

import subprocess
import sys

import pytest

from tests import REPO

BENCHES = sorted((REPO / "bench").glob("*.py"))


@pytest.mark.parametrize("path", BENCHES, ids=[p.stem for p in BENCHES])
def test_bench_help(path):
    p = subprocess.run([sys.executable, str(path), "--help"], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "usage:" in p.stdout and len(p.stdout.splitlines()) >= 3, p.stdout
