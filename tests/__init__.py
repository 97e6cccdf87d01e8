"""The test suite; ``REPO`` is the source tree's root (the tests read its files and run in it)."""

from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
