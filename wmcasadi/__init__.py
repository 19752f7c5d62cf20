"""wmcasadi: watermarks for replay-attack detection on nonlinear CasADi plants.

Pipeline: :class:`Plant` (CasADi) -> :class:`JacobianPolytope` (interval bounds of A_x)
-> certified incremental-gain LMIs (cvxpy + Clarabel) -> design of G, K, L
-> closed-loop CVODES simulation with observer, watermark, replay attack and detector.
"""

from __future__ import annotations

from . import plants as plants
from ._result import SimulationResult as SimulationResult
from .attacks import Attack as Attack
from .attacks import NoAttack as NoAttack
from .attacks import ReplayAttack as ReplayAttack
from .detector import ResidualEnergyDetector as ResidualEnergyDetector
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
from .noise import Noise as Noise
from .noise import NoiseSequence as NoiseSequence
from .noise import NoNoise as NoNoise
from .noise import UniformNoise as UniformNoise
from .plant import Plant as Plant
from .polytope import JacobianPolytope as JacobianPolytope
from .polytope import SchedulingParameter as SchedulingParameter
from .simulate import Scenario as Scenario
from .simulate import simulate as simulate
from .simulate import simulate_batch as simulate_batch
from .thresholds import TheoreticalThreshold as TheoreticalThreshold
from .thresholds import empirical_threshold as empirical_threshold
from .thresholds import observer_error_bound as observer_error_bound
from .thresholds import theoretical_threshold as theoretical_threshold
from .watermarks import BernoulliWatermark as BernoulliWatermark
from .watermarks import ChaoticWatermark as ChaoticWatermark
from .watermarks import DynamicWatermark as DynamicWatermark
from .watermarks import GaussianWatermark as GaussianWatermark
from .watermarks import NoWatermark as NoWatermark
from .watermarks import SampledWatermark as SampledWatermark
from .watermarks import Watermark as Watermark
from .watermarks import WatermarkPower as WatermarkPower

__version__ = "0.1.0"
