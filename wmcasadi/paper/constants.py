"""Numbers printed in the paper's numerical example (Section VII), used by the CLI and tests."""

from __future__ import annotations

import numpy as np

from ..gains import Gains

__all__ = [
    "DEFAULT_RUNS",
    "FAST_RUNS",
    "PAPER_GAINS",
    "PAPER_INITIAL_GAINS",
    "PAPER_OPT_GAINS",
    "PAPER_TABLES",
    "paper_gains",
]

#: Runs per table row of ``wmcasadi reproduce``: the default finishes in under 10 minutes on a
#: 2-core machine under load, ``--fast`` in under 3 (docs/reproduce.md); the paper used 1000.
DEFAULT_RUNS, FAST_RUNS = 64, 16

#: Step 1 of Algorithm 2 with alpha = 4, G_init = 1 (K0, L0, G0 as printed).
PAPER_INITIAL_GAINS = Gains(
    K=np.array([[1.1525, 0.1535, 0.0755, 0.1651]]),
    L=np.array([[0.3974], [3.8453], [0.2410], [0.9848]]),
    G=np.array([[1.0]]),
    name="paper-initial",
)

#: After 30 iterations of Algorithm 2 (Kopt, Lopt, Gopt as printed).
PAPER_OPT_GAINS = Gains(
    K=np.array([[1.1426, 0.4401, 0.0673, 0.1895]]),
    L=np.array([[0.1623], [3.7539], [0.1596], [0.7642]]),
    G=np.array([[1.33]]),
    name="paper-opt",
)


#: The printed gain sets by the names the CLI and the setups take.
PAPER_GAINS: dict[str, Gains] = {"paper-initial": PAPER_INITIAL_GAINS, "paper-opt": PAPER_OPT_GAINS}


def paper_gains(name: str) -> Gains:
    """Return ``paper-initial`` or ``paper-opt``."""
    if name not in PAPER_GAINS:
        raise ValueError(f"unknown paper gain set {name!r}; expected one of {sorted(PAPER_GAINS)}")
    return PAPER_GAINS[name]


#: Tables I (chaotic) and II (Bernoulli) as printed: 1000 runs per row, rates in [0, 1],
#: delays in seconds. ``"initial"`` is the paper's "K0, L0, G0" row, ``"optimized"`` its
#: "Kopt, Lopt, Gopt" row. At alpha = 4 they are the printed gain sets above
#: (PAPER_INITIAL_GAINS, PAPER_OPT_GAINS); the alpha = 1 gains are not printed.
PAPER_TABLES: dict[str, dict[str, dict[str, dict[str, float]]]] = {
    "chaotic": {
        "alpha=4": {
            "initial": {"detection_rate": 1.0, "mean_delay": 3.79, "max_delay": 15.50},
            "optimized": {"detection_rate": 1.0, "mean_delay": 1.92, "max_delay": 10.61},
        },
        "alpha=1": {
            "initial": {"detection_rate": 0.874, "mean_delay": 10.28, "max_delay": 29.78},
            "optimized": {"detection_rate": 0.973, "mean_delay": 8.34, "max_delay": 29.74},
        },
    },
    "bernoulli": {
        "alpha=4": {
            "initial": {"detection_rate": 1.0, "mean_delay": 1.22, "max_delay": 4.37},
            "optimized": {"detection_rate": 1.0, "mean_delay": 0.66, "max_delay": 1.64},
        },
        "alpha=1": {
            "initial": {"detection_rate": 0.695, "mean_delay": 13.15, "max_delay": 29.87},
            "optimized": {"detection_rate": 0.996, "mean_delay": 6.01, "max_delay": 29.66},
        },
    },
}
