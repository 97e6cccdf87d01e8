"""Land on uneven ground with real processes and print how level the body ended and which feet
carry it, from the sim's world truth: the figures the landing gear is judged by.

    nice -n 10 python bench/land_uneven.py --scene slope --runs 3

Each run starts ``morphogear sim --scene SCENE --truth ...`` and ``morphogear companion``, flies a
MAVSDK mission (take off to 2 m, fly 5 m north, land; the ``slope`` and ``step`` scenes put
their uneven ground there) and prints, for the moment the landing gear said how it landed: the
companion's own verdict (its STATUSTEXT), the body's tilt in the truth, each foot's load (N),
and where the body landed. The target: tilt under 3 deg with every foot carrying weight.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from morphogear.mission import Step  # noqa: E402
from tests.e2e.vehicle_harness import fly_scene_mission  # noqa: E402


def one_landing(scene: str, out: Path) -> str:
    steps = [Step("wait_healthy", {"timeout_s": 60.0}), Step("arm"), Step("takeoff", {"altitude_m": 2.0}),
             Step("fly", {"north_m": 5.0, "east_m": 0.0}), Step("land"), Step("sleep", {"seconds": 15.0})]
    report, stamped, truth = fly_scene_mission(scene, steps, out, 200.0)
    said = [(t, text) for t, text in stamped if re.search(r"> \w+: landed", text)]
    if not said:
        failed = [f"{r.step.kind}: {r.error}" for r in report.results if not r.ok]
        gear = [text.strip().removeprefix("> ") for _, text in stamped if "landing" in text or "landed" in text]
        return ("the landing gear never said how it landed" + (f" (failed: {'; '.join(failed)})" if failed else "")
                + "".join(f"\n    gear: {x}" for x in gear[-4:]))
    t_said, text = said[0]
    window = [d for t, d in truth.samples if t_said - 0.4 <= t <= t_said]
    if not window:
        return f"no truth around the landing; the gear said: {text.strip()}"
    tilt = max(d["tilt_deg"] for d in window)
    feet = [min(d["feet_n"][i] for d in window) for i in range(4)]
    n, e = window[-1]["body"][:2]
    return (f"tilt {tilt:.1f} deg, feet {', '.join(f'{f:.0f}' for f in feet)} N, body at ({n:.2f}, {e:.2f}) m NE\n"
            f"    gear: {text.strip().removeprefix('> ')}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="slope", help="a shipped scene with uneven ground 5 m north (default slope)")
    ap.add_argument("--runs", type=int, default=1, help="landings to make (default 1)")
    args = ap.parse_args(argv)
    for k in range(args.runs):
        with tempfile.TemporaryDirectory(prefix="land_uneven_") as d:
            print(f"run {k + 1}/{args.runs} on {args.scene}: {one_landing(args.scene, Path(d))}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
