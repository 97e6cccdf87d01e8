"""``morphogear examples``: where the shipped example missions are, and copies to edit.

The examples are package data (``morphogear/examples/``), so an installed wheel has them too:
``morphogear examples`` lists each with its path; ``--copy DIR`` writes copies to edit;
``python -m morphogear.examples.land_and_walk`` runs a script where it lies.
"""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("examples", help="list the example missions shipped with the package, or copy them",
                       description="List the example MAVSDK scripts and mission files that come with the "
                       "package, with their paths. Run a script with 'python -m morphogear.examples.NAME', "
                       "a mission file with 'morphogear mission run PATH'; --copy DIR writes copies to edit.")
    p.add_argument("--copy", metavar="DIR", default=None,
                   help="write a copy of every example into DIR (created if missing; a file already there "
                        "is not overwritten: the command refuses); default: only list them")
    p.set_defaults(func=run)


def run(args) -> int:
    """List the examples, or copy them into ``args.copy``.

    Raises:
        FileExistsError: a file of that name is already in the folder (nothing is written then).
    """
    import shutil
    from pathlib import Path

    from morphogear.examples import example_files

    files = example_files()
    if args.copy is None:
        for p in files:
            how = (f"python -m morphogear.examples.{p.stem}" if p.suffix == ".py"
                   else f"morphogear mission run {p}")
            print(f"{p.name:28} {how}")
        return 0
    dest = Path(args.copy).expanduser()
    taken = [p.name for p in files if (dest / p.name).exists()]
    if taken:
        raise FileExistsError(f"{dest}: already holds {', '.join(taken)}; nothing was written")
    dest.mkdir(parents=True, exist_ok=True)
    for p in files:
        shutil.copyfile(p, dest / p.name)
    print(f"wrote {len(files)} examples to {dest}/")
    return 0
