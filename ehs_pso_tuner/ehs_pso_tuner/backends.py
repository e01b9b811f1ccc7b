"""Which evaluator a session's backend asks for (a module of its own: the Dask evaluator's
workers run the local evaluators, so neither of those modules may import the other's)."""
from __future__ import annotations

from collections.abc import Callable

from ehs_pso_tuner.evaluators import GraphEvaluator, TwinEvaluator
from ehs_pso_tuner.session import Evaluator
from ehs_pso_tuner.session_settings import TuningSettings


def evaluator_for(settings: TuningSettings) -> Callable[[TuningSettings], Evaluator]:
    """The evaluator a session's backend asks for: Dask workers (``workers`` > 1 or a
    ``cluster``), else one graph instance here, else the in-process twin."""
    if settings.backend.distributed:
        from ehs_pso_tuner.distributed import DaskEvaluator  # (imports dask: only if asked)
        return DaskEvaluator
    return GraphEvaluator if settings.backend.kind == 'graph' else TwinEvaluator
