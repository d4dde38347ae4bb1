"""Grad-CAM for the speed actor (:mod:`.core`), its display (:mod:`.display`) and the
scoring of its maps against the simulator's ground truth (:mod:`.metrics`).

Everything is importable from the package itself, e.g. ``gradcam.gradcam(actor, None,
frames)`` or ``gradcam.spearman(x, y)``.
"""

from .core import *  # noqa: F401,F403
from .core import __all__ as _core
from .display import *  # noqa: F401,F403
from .display import __all__ as _display
from .metrics import *  # noqa: F401,F403
from .metrics import __all__ as _metrics

__all__ = [*_core, *_display, *_metrics]
