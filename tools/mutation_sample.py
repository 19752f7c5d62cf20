"""A seeded random sample of each module's mutants, for a mutmut run that fits a session.

A full run of the certificate-critical modules needs many CPU hours on a 2-core machine
(a surviving mutant re-runs every test that calls its function), so a run can instead take
a random sample of each module's mutants (mutant sampling, Wong and Mathur 1995): its
killed fraction estimates the module's mutation score, and every surviving mutant in the
sample is explained (docs/mutation.md).

Usage, from the checkout after ``mutmut run`` has generated ``mutants/`` (a first run can be
stopped once it prints "Running mutation testing")::

    python tools/mutation_sample.py --fraction 0.1 --least 20 > sample.txt
    mutmut run --max-children 2 $(cat sample.txt)      # only the sampled, unchecked ones
    python tools/mutation_sample.py --fraction 0.1 --least 20 --report

The same seed and fraction give the same sample as long as the mutants are the same.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import numpy as np


def verdicts(mutants: Path) -> dict[str, dict[str, int | None]]:
    """Module -> mutant name -> mutmut's exit code (None: not checked), from the .meta files."""
    out = {}
    for meta in sorted(mutants.glob("**/*.py.meta")):
        module = ".".join(meta.relative_to(mutants).with_suffix("").with_suffix("").parts)
        out[module] = json.loads(meta.read_text())["exit_code_by_key"]
    return out


def sample(
    codes: dict[str, dict[str, int | None]], fraction: float, least: int, seed: int
) -> dict[str, list[str]]:
    """``max(least, ceil(fraction n))`` of each module's ``n`` mutants, without replacement."""
    rng = np.random.default_rng(seed)
    chosen = {}
    for module, names in codes.items():
        k = min(len(names), max(least, int(np.ceil(fraction * len(names)))))
        chosen[module] = sorted(rng.choice(sorted(names), size=k, replace=False).tolist())
    return chosen


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fraction", type=float, default=0.1, help="of each module (0.1)")
    ap.add_argument("--least", type=int, default=20, help="mutants per module at least (20)")
    ap.add_argument("--seed", type=int, default=20261215)
    ap.add_argument("--mutants", type=Path, default=Path("mutants"))
    ap.add_argument("--report", action="store_true", help="verdicts of the sample per module")
    args = ap.parse_args()
    codes = verdicts(args.mutants)
    chosen = sample(codes, args.fraction, args.least, args.seed)
    if not args.report:  # the sampled mutants still to run, one name a line
        print("\n".join(n for m, names in chosen.items() for n in names if codes[m][n] is None))
        return
    from mutmut.__main__ import status_by_exit_code  # the dev extra

    total: collections.Counter[str] = collections.Counter()
    survivors = []
    for module, names in chosen.items():
        c = collections.Counter(status_by_exit_code[codes[module][n]] for n in names)
        total.update(c)
        # a timeout, a crash or a type error also means the tests noticed the mutant
        caught = sum(c[k] for k in ("killed", "timeout", "segfault", "caught by type check"))
        checked = caught + c["survived"] + c["suspicious"]
        score = f"{caught / checked:.0%}" if checked else "-"
        counts = " ".join(f"{k}={v}" for k, v in sorted(c.items()))
        print(f"| {module} | {len(codes[module])} | {len(names)} | {counts} | {score} |")
        survivors += [n for n in names if status_by_exit_code[codes[module][n]] == "survived"]
    print("total", dict(total))
    print("\n".join(f"survived: {n}" for n in survivors))


if __name__ == "__main__":
    main()
