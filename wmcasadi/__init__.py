"""wmcasadi: watermarks for replay-attack detection on nonlinear CasADi plants.

Pipeline: :class:`Plant` (CasADi) -> :class:`JacobianPolytope` (interval bounds of A_x)
-> certified incremental-gain LMIs (cvxpy + Clarabel) -> design of G, K, L
-> closed-loop CVODES simulation with observer, watermark, replay attack and detector.
"""

import importlib
from typing import Any

import lazy_loader

# Each public name is imported on first use (the names are listed in __init__.pyi): a
# Monte-Carlo command then never imports cvxpy, the LMI code or matplotlib.
_attached, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)


def __getattr__(name: str) -> Any:
    if name == "plants":  # a module of wmcasadi.model, which lazy_loader looks up as an attribute
        return importlib.import_module(".model.plants", __name__)
    return _attached(name)


__version__ = "0.1.0"
