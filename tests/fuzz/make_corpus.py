"""Write the seed corpus under tests/fuzz/corpus/ (committed; rerun only to change it).

    /tmp/venv/bin/python -m tests.fuzz.make_corpus

Seeds per kind: valid frames/packets, truncated ones, bit-flipped ones, garbage, and mixes.
"""

from __future__ import annotations

import random

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mav_sim_stub.dynamixel import wire
from tests.fuzz.targets import CORPUS_DIR, KEY


def _mavlink_seeds() -> dict[str, bytes]:
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signer = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    signer.signing.secret_key = KEY
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = 1
    v1 = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    hb = fc.heartbeat_encode(13, 3, 81, 4, 4).pack(fc)
    arm = gcs.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs)
    walk = gcs.command_long_encode(1, 191, 31010, 0, 1.0, 0.2, 0, 0, 0, 0, 0).pack(gcs)
    grip = gcs.command_int_encode(1, 0, 0, 211, 0, 0, 1, 1, 0, 0, 0, 0, 0).pack(gcs)
    mode = gcs.set_mode_encode(1, 1, 4).pack(gcs)
    target = gcs.set_position_target_local_ned_encode(0, 1, 1, 1, 0xDF8, 1, 2, -3, 0, 0, 0, 0, 0, 0, 0, 0).pack(gcs)
    text = fc.statustext_encode(6, b"x" * 50, 0, 0).pack(fc)
    signed = signer.command_long_encode(1, 191, 31010, 0, 1.0, 0.2, 0, 0, 0, 0, 0).pack(signer)
    hb_v1 = v1.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(v1)
    rng = random.Random(9)
    flipped = bytearray(arm)
    flipped[14] ^= 0x10
    unknown = bytearray(hb)
    unknown[7:10] = (0xABCD).to_bytes(3, "little")
    return {
        "heartbeat": hb, "arm": arm, "walk": walk, "gripper_int": grip, "set_mode": mode,
        "position_target": target, "statustext": text, "signed_walk": signed, "heartbeat_v1": hb_v1,
        "truncated_arm": arm[:17], "bitflip_arm": bytes(flipped), "unknown_id": bytes(unknown),
        "false_start_long": b"\xfd\xff\x00\x00\x00\x01\x01" + hb * 3,
        "false_start_v1": b"\xfe\xff" + walk,
        "bad_incompat": b"\xfd\x09\x04" + hb[3:],
        "garbage": bytes(rng.randrange(256) for _ in range(200)),
        "stx_run": b"\xfd" * 40 + b"\xfe" * 40,
        "mix": hb + arm[:9] + walk + b"\x00\xfd" + text,
    }


def _dxl_seeds(protocol: int) -> dict[str, bytes]:
    pk = wire.packet_p2 if protocol == 2 else wire.packet_p1
    goal = 116 if protocol == 2 else 30
    present = 132 if protocol == 2 else 36
    if protocol == 2:
        read = pk(1, 0x02, bytes([present, 0, 4, 0]))
        write = pk(1, 0x03, bytes([goal, 0]) + (2100).to_bytes(4, "little"))
        torque = pk(2, 0x03, bytes([64, 0, 0]))
        sync = pk(0xFE, 0x83, bytes([goal, 0, 4, 0]) + b"".join(bytes([i]) + (2048 + i).to_bytes(4, "little")
                                                               for i in (1, 2, 3)))
        sync_read = pk(0xFE, 0x82, bytes([present, 0, 4, 0, 1, 2, 3]))
        ping = pk(0xFE, 0x01)
    else:
        read = pk(1, 0x02, bytes([present, 2]))
        write = pk(1, 0x03, bytes([goal]) + (2100).to_bytes(2, "little"))
        torque = pk(2, 0x03, bytes([24, 0]))
        sync = pk(0xFE, 0x83, bytes([goal, 2]) + b"".join(bytes([i]) + (2048 + i).to_bytes(2, "little")
                                                          for i in (1, 2, 3)))
        sync_read = pk(1, 0x92, bytes([0, 2, 1, present, 2, 2, present]))
        ping = pk(1, 0x01)
    flipped = bytearray(write)
    flipped[-3] ^= 0x04
    rng = random.Random(protocol)
    return {
        "read": read, "write_goal": write, "torque_off": torque, "sync_write": sync,
        "group_read": sync_read, "ping": ping, "truncated_write": write[:-3],
        "bitflip_write": bytes(flipped), "header_run": b"\xff" * 12 + read,
        "long_len": (b"\xff\xff\xfd\x00\x01\xff\x03" if protocol == 2 else b"\xff\xff\x01\xff") + write,
        "garbage": bytes(rng.randrange(256) for _ in range(120)),
        "ff_run": b"\xff" * 3000 + read,      # overflowed the parser's recursion (fixed)
        "stale_then_read": (b"\xff\xff\x01\x03\xfd" if protocol == 1 else b"\xff\xff\xfd\x00\x01\x20\x00"),
    }


def _reply_seeds() -> dict[str, bytes]:
    def status(sid, err, params=b""):
        return wire.packet_p2(sid, err, params, status=True)

    ok = status(1, 0, (2048).to_bytes(4, "little"))
    flipped = bytearray(ok)
    flipped[9] ^= 0x01
    return {
        "status_ok": ok, "status_error_bits": status(1, 0x80 | 0x01), "status_short": status(1, 0, b"\x00"),
        "status_wrong_id": status(99, 0, (2048).to_bytes(4, "little")), "bitflip_status": bytes(flipped),
        "truncated_status": ok[:8], "two_status": ok + status(2, 0, (1000).to_bytes(4, "little")),
        "stuffed": status(1, 0, b"\xff\xff\xfd\x00"), "garbage": bytes(random.Random(3).randrange(256) for _ in range(64)),
        "empty": b"",
    }


def main() -> None:
    kinds = {"mavlink": _mavlink_seeds(), "dxl_p2": _dxl_seeds(2), "dxl_p1": _dxl_seeds(1),
             "dxl_reply": _reply_seeds()}
    for kind, seeds in kinds.items():
        d = CORPUS_DIR / kind
        d.mkdir(parents=True, exist_ok=True)
        for name, data in seeds.items():
            (d / f"{name}.bin").write_bytes(data)
        print(f"{kind}: {len(seeds)} seeds in {d}")


if __name__ == "__main__":
    main()
