"""vesselguide's benchmarks: speed of the controller, plant, SITL, bridge and replay, and
control quality of the adaptive law against three baselines.

``python -m benchmarks [--quick] [--out benchmarks/results.json]``; in code,
:func:`run` (keyword-only, returns the results dict) and :func:`main` (``argv -> int``).
Timing lives here, never in tests.
"""

from .suite import FIGURES, main, report, run

__all__ = ["FIGURES", "main", "report", "run"]
