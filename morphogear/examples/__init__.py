"""Runnable MAVSDK mission scripts and mission files, shipped with the package.

* ``land_and_walk.py``: fly, land on the legs, walk a metre, walk a corner, grasp, fly home
  (``python -m morphogear.examples.land_and_walk``);
* ``land_and_walk.toml``: the same mission as data, for ``morphogear mission run`` (and the
  mission ``morphogear demo`` runs);
* ``pick_and_place.py``: go beside an object, grasp it, fly it 5 m, land, let go, walk away
  (``python -m morphogear.examples.pick_and_place``, against ``morphogear sim --scene
  pick_and_place``); ``pick_and_place.toml``: the same as data (``morphogear demo --mission
  pick_and_place``);
* ``rotor_assisted_canter.py``: the canter with the rotors carrying part of the weight
  (``python -m morphogear.examples.rotor_assisted_canter``).

They sit inside the package so that an installed wheel carries them: ``morphogear examples``
lists them and ``morphogear examples --copy DIR`` writes copies to edit.
"""

from __future__ import annotations

from pathlib import Path

EXAMPLES_DIR = Path(__file__).resolve().parent


def example_files() -> list[Path]:
    """The example scripts and mission files (not this module), sorted by name."""
    return sorted(p for p in EXAMPLES_DIR.iterdir()
                  if p.suffix in (".py", ".toml") and not p.name.startswith("_"))


def example_path(name: str) -> Path:
    """The shipped example called ``name`` (e.g. ``"land_and_walk.toml"``).

    Raises:
        FileNotFoundError: no example of that name (the message lists the ones there are).
    """
    path = EXAMPLES_DIR / name
    if path not in example_files():
        have = ", ".join(p.name for p in example_files())
        raise FileNotFoundError(f"no example {name!r} (there are: {have})")
    return path
