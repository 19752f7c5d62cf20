"""wmcasadi: watermarks for replay-attack detection on nonlinear CasADi plants.

Pipeline: :class:`Plant` (CasADi) -> :class:`JacobianPolytope` (interval bounds of A_x)
-> certified incremental-gain LMIs (cvxpy + Clarabel) -> design of G, K, L
-> closed-loop CVODES simulation with observer, watermark, replay attack and detector.
"""

from __future__ import annotations

from . import plants as plants
from ._result import SimulationResult as SimulationResult
from .analysis import contraction_rates as contraction_rates
from .analysis import detection_gain as detection_gain
from .analysis import lower_incremental_gain as lower_incremental_gain
from .analysis import performance_gain as performance_gain
from .analysis import upper_incremental_gain as upper_incremental_gain
from .attacks import Attack as Attack
from .attacks import NoAttack as NoAttack
from .attacks import ReplayAttack as ReplayAttack
from .certificates import GainCertificate as GainCertificate
from .certificates import RateCertificate as RateCertificate
from .chaotic import ChaoticWatermark as ChaoticWatermark
from .chaotic import WatermarkPower as WatermarkPower
from .design import codesign as codesign
from .design import design_watermark_gain as design_watermark_gain
from .design import initial_design as initial_design
from .design_result import DesignResult as DesignResult
from .design_result import IterationRecord as IterationRecord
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
from .rates import observer_certificate_for_bound as observer_certificate_for_bound
from .simulate import Scenario as Scenario
from .simulate import simulate as simulate
from .simulate import simulate_batch as simulate_batch
from .thresholds import TheoreticalThreshold as TheoreticalThreshold
from .thresholds import detector_threshold as detector_threshold
from .thresholds import empirical_threshold as empirical_threshold
from .thresholds import observer_error_bound as observer_error_bound
from .thresholds import theoretical_threshold as theoretical_threshold
from .tradeoff import TradeoffResult as TradeoffResult
from .tradeoff import tradeoff as tradeoff
from .watermarks import BernoulliWatermark as BernoulliWatermark
from .watermarks import DynamicWatermark as DynamicWatermark
from .watermarks import GaussianWatermark as GaussianWatermark
from .watermarks import NoWatermark as NoWatermark
from .watermarks import SampledWatermark as SampledWatermark
from .watermarks import Watermark as Watermark

__version__ = "0.1.0"


def __getattr__(name: str) -> object:
    # wm.plotting without importing matplotlib on ``import wmcasadi``
    if name == "plotting":
        import importlib

        return importlib.import_module(".plotting", __name__)
    raise AttributeError(f"module 'wmcasadi' has no attribute {name!r}")
