"""Long fuzz run over the targets of tests/fuzz (CI runs a bounded version of the same).

    /tmp/venv/bin/python bench/fuzz.py --seconds 60            # every target, 60 s each
    /tmp/venv/bin/python bench/fuzz.py --target router --seconds 600 --seed 7

Inputs are the committed seed corpus (tests/fuzz/corpus/), then random mutations of it
(bit flips, byte sets, truncation, insertion, splicing, deletion) and plain random bytes,
from a seeded generator. Each input is checked against the target's properties (no exception
escapes; garbage neither commands nor moves anything; the next valid frame is understood).
Prints inputs run and inputs per second per target; a failing input is written to
``--crash-dir`` (named by target and hash) and counted, and the run goes on.
"""

from __future__ import annotations

import argparse
import hashlib
import random
import sys
import time
import traceback
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from tests.fuzz.targets import (  # noqa: E402
    TARGET_CORPUS,
    DriverTarget,
    EmulatorTarget,
    FcServerTarget,
    RouterTarget,
    corpus,
    mutate,
)

FACTORIES = {
    "router": RouterTarget,
    "fc_server": FcServerTarget,
    "emulator_p2": lambda: EmulatorTarget(2),
    "emulator_p1": lambda: EmulatorTarget(1),
    "driver": DriverTarget,
}


def fuzz(name: str, seconds: float, seed: int, crash_dir: Path) -> dict:
    target = FACTORIES[name]()
    seeds = corpus(TARGET_CORPUS[name])
    rng = random.Random(seed)
    failures: dict[str, int] = {}
    n = 0
    t0 = time.perf_counter()
    try:
        queue = list(seeds)
        while True:
            elapsed = time.perf_counter() - t0
            if elapsed >= seconds:
                break
            if queue:
                data = queue.pop()
            elif rng.random() < 0.1:
                data = bytes(rng.randrange(256) for _ in range(rng.randrange(600)))
            else:
                data = mutate(rng.choice(seeds), rng, seeds)
            n += 1
            try:
                target.run(data)
            except Exception as exc:  # noqa: BLE001 - a finding: record it and go on
                key = f"{type(exc).__name__}: {str(exc)[:80]}"
                if key not in failures:
                    crash_dir.mkdir(parents=True, exist_ok=True)
                    path = crash_dir / f"{name}-{hashlib.sha1(data).hexdigest()[:12]}.bin"
                    path.write_bytes(data)
                    print(f"  {name}: {key} -> {path}", flush=True)
                    traceback.print_exc(limit=4)
                failures[key] = failures.get(key, 0) + 1
    finally:
        target.close()
    wall = time.perf_counter() - t0
    extra = f", faults {target.faults}" if hasattr(target, "faults") else ""
    return {"target": name, "inputs": n, "seconds": wall, "rate": n / wall if wall else 0.0,
            "failures": failures, "extra": extra}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--target", choices=sorted(FACTORIES), action="append",
                    help="target to run (repeatable; default: all)")
    ap.add_argument("--seconds", type=float, default=30.0, help="per target (default 30)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--crash-dir", type=Path, default=REPO / "out" / "fuzz-crashes",
                    help="where failing inputs are written (default out/fuzz-crashes, git-ignored)")
    args = ap.parse_args(argv)
    results = [fuzz(name, args.seconds, args.seed, args.crash_dir) for name in (args.target or FACTORIES)]
    print(f"\n{'target':<12} {'inputs':>9} {'inputs/s':>9} {'failing':>8}")
    for r in results:
        print(f"{r['target']:<12} {r['inputs']:>9} {r['rate']:>9.0f} {sum(r['failures'].values()):>8}{r['extra']}")
    total = sum(r["inputs"] for r in results)
    bad = sum(sum(r["failures"].values()) for r in results)
    print(f"total {total} inputs, {bad} failing")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
