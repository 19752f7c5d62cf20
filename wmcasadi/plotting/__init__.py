"""All matplotlib code of wmcasadi; result objects' ``plot()`` methods delegate here.

Every function takes a result and ``ax=None`` and returns ``(fig, axes)``.
"""

from __future__ import annotations

from .simulation import plot_detector as plot_detector
from .simulation import plot_states as plot_states
