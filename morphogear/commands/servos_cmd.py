"""``morphogear servos``: scan a Dynamixel bus, set a servo's id or bit rate, run an emulated bus.

* ``servos scan --port P --baud B --protocol 1|2 [--ids 1-16]``: ids, models, positions,
  voltage, temperature of every servo that answers.
* ``servos set-id --port P --id OLD --new-id NEW`` and ``servos set-baud --port P --id ID
  --new-baud RATE``: the usual set-up of new servos, each checked by a ping afterwards.
* ``servos emulate``: the robot's 16 servos (or ``--models``) on a pty for people without
  hardware; prints the pty path on the first line of stdout and serves until Ctrl-C/SIGTERM.
"""

from __future__ import annotations

import math
import signal
import sys
import threading


def _common(p, params_defaults: bool = True) -> None:
    p.add_argument("--port", required=True, help="serial device or pty path, e.g. /dev/ttyUSB0")
    p.add_argument("--baud", type=int, default=None,
                   help="bit rate (default: params/robot.toml bus.baud)")
    p.add_argument("--protocol", type=int, choices=(1, 2), default=None,
                   help="Dynamixel protocol (default: params/robot.toml bus.protocol)")
    p.add_argument("--latency-ms", type=float, default=16.0,
                   help="USB adapter latency timer the reply timeout allows for (default 16; 1 on a pty)")


def register(sub) -> None:
    p = sub.add_parser("servos", help="Dynamixel bus tools: scan, set-id, set-baud, emulate",
                       description="Tools for the leg servos' Dynamixel bus (real or emulated).")
    ssub = p.add_subparsers(dest="servos_command", metavar="ACTION", required=True)

    scan = ssub.add_parser("scan", help="list ids, models, positions, voltage, temperature")
    _common(scan)
    scan.add_argument("--ids", default=None,
                      help="ids to ping, e.g. 1-16 or 1,5,9 (default: P2 broadcast ping, P1 0-252)")
    scan.set_defaults(func=run_scan)

    sid = ssub.add_parser("set-id", help="give a servo a new id")
    _common(sid)
    sid.add_argument("--id", type=int, required=True, help="the servo's present id")
    sid.add_argument("--new-id", type=int, required=True, help="the id to give it")
    sid.set_defaults(func=run_set_id)

    sb = ssub.add_parser("set-baud", help="switch a servo to another bit rate")
    _common(sb)
    sb.add_argument("--id", type=int, required=True, help="the servo's id")
    sb.add_argument("--new-baud", type=int, required=True, help="the bit rate to switch it to")
    sb.set_defaults(func=run_set_baud)

    emu = ssub.add_parser("emulate", help="serve emulated servos on a pty until Ctrl-C")
    emu.add_argument("--protocol", type=int, choices=(1, 2), default=None,
                     help="default: params bus.protocol")
    emu.add_argument("--baud", type=int, default=None, help="default: params bus.baud")
    emu.add_argument("--models", default=None,
                     help="id:model list, e.g. 1:MX-28,2:MX-106 (default: the params' servo map)")
    emu.add_argument("--return-delay-us", type=int, default=None,
                     help="initial return delay of every servo (default: factory 500 us)")
    emu.add_argument("--no-wire-time", action="store_true",
                     help="answer at once instead of emulating the bit rate and return delay")
    emu.set_defaults(func=run_emulate)


def _bus_defaults(args) -> tuple[int, int]:
    from foundation.params import load_robot

    if args.baud is not None and args.protocol is not None:
        return args.baud, args.protocol
    robot = load_robot()
    return (args.baud if args.baud is not None else robot.bus.baud,
            args.protocol if args.protocol is not None else robot.bus.protocol)


def run_scan(args) -> int:
    from companion.servo.tools import parse_ids, scan

    baud, protocol = _bus_defaults(args)
    ids = parse_ids(args.ids) if args.ids else None
    found = scan(args.port, baud, protocol, ids, args.latency_ms)
    print(f"{len(found)} servo(s) on {args.port} at {baud} bit/s, protocol {protocol}")
    print(f"{'id':>3}  {'model':<8} {'number':>6}  {'position_deg':>12}  {'voltage_v':>9}  {'temp_c':>6}")
    for e in found:
        if e.model is None:
            print(f"{e.servo_id:>3}  {'unknown':<8} {e.model_number:>6}")
            continue
        print(f"{e.servo_id:>3}  {e.model:<8} {e.model_number:>6}  {math.degrees(e.position_rad):>12.2f}  "
              f"{e.voltage_v:>9.1f}  {e.temperature_c:>6.0f}")
    return 0 if found else 1


def run_set_id(args) -> int:
    from companion.servo.tools import set_id

    baud, protocol = _bus_defaults(args)
    set_id(args.port, baud, protocol, args.id, args.new_id, args.latency_ms)
    print(f"servo {args.id} is now id {args.new_id}")
    return 0


def run_set_baud(args) -> int:
    from companion.servo.tools import set_baud

    baud, protocol = _bus_defaults(args)
    set_baud(args.port, baud, protocol, args.id, args.new_baud, args.latency_ms)
    print(f"servo {args.id} now runs at {args.new_baud} bit/s")
    return 0


def _parse_models(text: str) -> dict[int, str]:
    out = {}
    for part in text.split(","):
        try:
            sid, model = part.split(":", 1)
            out[int(sid)] = model.strip()
        except ValueError:
            raise ValueError(f"--models expects id:model pairs like 1:MX-28, got {part!r}") from None
    return out


def run_emulate(args) -> int:
    from foundation.params import load_robot
    from mav_sim_stub.dynamixel import DynamixelBusEmulator

    robot = load_robot()
    protocol = args.protocol if args.protocol is not None else robot.bus.protocol
    baud = args.baud if args.baud is not None else robot.bus.baud
    models = _parse_models(args.models) if args.models else {s.id: s.model for s in robot.servos}
    emu = DynamixelBusEmulator(models, protocol=protocol, baud=baud, wire_time=not args.no_wire_time,
                               return_delay_us=args.return_delay_us)
    done = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        with emu:
            print(emu.path, flush=True)
            print(f"emulating {len(models)} servo(s), protocol {protocol}, {baud} bit/s, "
                  f"wire time {'on' if emu.wire_time else 'off'}; Ctrl-C to stop", file=sys.stderr, flush=True)
            try:
                while not done.wait(0.5):
                    pass
            except KeyboardInterrupt:
                pass
    finally:
        signal.signal(signal.SIGTERM, previous)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m morphogear.commands.servos_cmd ACTION ...``: the same commands, standalone."""
    import argparse

    parser = argparse.ArgumentParser(prog="morphogear")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["servos", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:
        from morphogear.cli import user_facing_errors

        if isinstance(exc, (*user_facing_errors(), ValueError)):
            print(f"morphogear servos: error: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
