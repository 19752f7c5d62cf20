"""wmcasadi: watermarks for replay-attack detection on nonlinear CasADi plants.

Pipeline: :class:`Plant` (CasADi) -> :class:`JacobianPolytope` (interval bounds of A_x)
-> certified incremental-gain LMIs (cvxpy + Clarabel) -> design of G, K, L
-> closed-loop CVODES simulation with observer, watermark, replay attack and detector.
"""

import lazy_loader

# Each public name is imported on first use (the names are listed in __init__.pyi): a
# Monte-Carlo command then never imports cvxpy, the LMI code or matplotlib.
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
__all__ = [name for name in __all__ if name != "plotting"]  # a star import draws no figure


__version__ = "0.1.0"
