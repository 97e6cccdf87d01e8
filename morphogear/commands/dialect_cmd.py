"""``morphogear dialect``: the companion's MAVLink dialect for other programs.

``morphogear dialect path`` prints where ``morphogear.xml`` is (MAVSDK's ``load_custom_xml``, a
ground station's own generator); ``morphogear dialect install`` copies it beside pymavlink's own
definitions, where MAVProxy's ``--dialect morphogear`` and ``mavlogdump.py --dialect morphogear``
find it and generate it themselves (docs/dialect.md).
"""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("dialect", help="the companion's MAVLink dialect (morphogear.xml) for other programs",
                       description="The companion's MAVLink dialect: its commands and MORPHOGEAR_STATUS "
                       "(docs/dialect.md).")
    d = p.add_subparsers(dest="dialect_command", required=True, metavar="COMMAND")
    d.add_parser("path", help="print the path of morphogear.xml").set_defaults(func=run_path)
    i = d.add_parser("install", help="copy morphogear.xml beside pymavlink's definitions (for MAVProxy --dialect)",
                     description="Copy morphogear.xml into the definitions folder of this environment's "
                     "pymavlink, where 'mavproxy.py --dialect morphogear' (and mavlogdump.py) of the same "
                     "environment find it and generate the library on first use.")
    i.add_argument("--folder", default=None, help="copy it here instead (default: pymavlink's dialects/v20 folder)")
    i.set_defaults(func=run_install)


def run_path(args) -> int:
    from foundation.dialect import XML_PATH

    print(XML_PATH)
    return 0


def run_install(args) -> int:
    from pathlib import Path

    from foundation.dialect import install_for_pymavlink

    target = install_for_pymavlink(Path(args.folder) if args.folder else None)
    print(f"{target}: MAVProxy of this environment loads it with --dialect morphogear "
          "(MAVLink 2; pymavlink's own tools need MAVLINK20=1)")
    return 0
