"""Re-run named mutants the way mutmut runs them, each in a fresh process.

mutmut forks its workers from a process that has run the whole suite; a test that waits on
a thread pool inherited without its threads hangs there (docs/mutation.md). This runs a
mutant's tests (from mutmut's stats, fastest first, ``-x``) in a new ``python -m pytest``
with ``MUTANT_UNDER_TEST`` set, prints the verdict, and with ``--write`` records it in
``mutants/**/*.py.meta`` (exit code 1 killed, 0 survived), as mutmut would have.

Usage, from the checkout: ``python tools/mutation_rerun.py [--write] NAME [NAME ...]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path


def tests_of(stats: dict, name: str) -> list[str]:
    """mutmut's tests for the mutant's function, fastest first."""
    tests = stats["tests_by_mangled_function_name"].get(name.rsplit("__mutmut_", 1)[0], [])
    duration = stats["duration_by_test"]
    return sorted(tests, key=lambda t: duration.get(t, float("inf")))


def write(mutants: Path, codes: dict[str, int]) -> None:
    """Record exit codes in the .meta files that hold these mutants."""
    for meta in mutants.glob("**/*.py.meta"):
        data = json.loads(meta.read_text())
        hit = {k: v for k, v in codes.items() if k in data["exit_code_by_key"]}
        if hit:
            data["exit_code_by_key"].update(hit)
            meta.write_text(json.dumps(data, indent=4))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("names", nargs="+")
    ap.add_argument("--mutants", type=Path, default=Path("mutants"))
    ap.add_argument("--write", action="store_true", help="record the verdicts in mutants/")
    args = ap.parse_args()
    stats = json.loads((args.mutants / "mutmut-stats.json").read_text())
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    codes = {}
    for name in args.names:
        tests = tests_of(stats, name)
        tic = time.perf_counter()
        res = subprocess.run(
            [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:randomly",
             "-p", "no:cacheprovider", *tests],
            cwd=args.mutants, env={**env, "MUTANT_UNDER_TEST": name},
            capture_output=True, text=True,
        )  # fmt: skip
        codes[name] = res.returncode
        last = res.stdout.strip().splitlines()[-1] if res.stdout.strip() else ""
        verdict = {0: "survived", 1: "killed"}.get(res.returncode, f"exit {res.returncode}")
        print(f"{name}: {verdict} ({len(tests)} tests, {time.perf_counter() - tic:.0f} s): {last}")
    if args.write:
        write(args.mutants, codes)


if __name__ == "__main__":
    main()
