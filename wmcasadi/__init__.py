"""wmcasadi: watermarks for replay-attack detection on nonlinear CasADi plants.

Pipeline: :class:`Plant` (CasADi) -> :class:`JacobianPolytope` (interval bounds of A_x)
-> certified incremental-gain LMIs (cvxpy + Clarabel) -> design of G, K, L
-> closed-loop CVODES simulation with observer, watermark, replay attack and detector.
"""

from __future__ import annotations

from . import plants as plants
from .exceptions import CertificateError as CertificateError
from .exceptions import DimensionError as DimensionError
from .exceptions import FileFormatError as FileFormatError
from .exceptions import InfeasibleDesignError as InfeasibleDesignError
from .exceptions import InvalidInputError as InvalidInputError
from .exceptions import NonSmoothError as NonSmoothError
from .exceptions import SimulationError as SimulationError
from .exceptions import UnboundedJacobianError as UnboundedJacobianError
from .exceptions import WmcasadiError as WmcasadiError
from .gains import Gains as Gains
from .plant import Plant as Plant
from .polytope import JacobianPolytope as JacobianPolytope
from .polytope import SchedulingParameter as SchedulingParameter

__version__ = "0.1.0"
