"""Benchmark runner: ``python -m bench list`` | ``python -m bench run NAME [--quick]``."""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

from .scenarios import SCENARIOS

RESULTS = Path(__file__).resolve().parent / "results"


def _machine() -> dict:
    return {"python": platform.python_version(), "machine": platform.machine(),
            "processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "node": platform.node()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench")
    sub = parser.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="list the scenarios")
    run = sub.add_parser("run", help="run a scenario")
    run.add_argument("name", choices=sorted(SCENARIOS))
    run.add_argument("--quick", action="store_true", help="a shorter version (smoke run)")
    args = parser.parse_args(argv)
    if args.cmd == "list":
        for name in sorted(SCENARIOS):
            doc = (SCENARIOS[name].__doc__ or "").strip().splitlines()[0]
            print(f"{name:20s} {doc}")
        return 0
    fn = SCENARIOS[args.name]
    start = time.perf_counter()
    result = fn(quick=args.quick)
    result.setdefault("scenario", args.name)
    result.setdefault("wall_time_s", time.perf_counter() - start)
    result["quick"] = args.quick
    result["machine"] = _machine()
    RESULTS.mkdir(parents=True, exist_ok=True)
    out = RESULTS / f"{args.name}.json"
    out.write_text(json.dumps(result, indent=1, default=float))
    print("\nmetrics:")
    for k, v in result.get("metrics", {}).items():
        print(f"  {k:40s} {v}")
    print(f"wrote {out}")
    return 0 if result.get("passed", True) else 1


if __name__ == "__main__":
    sys.exit(main())
