"""One identification from bags to files: what ``./ehs identify`` and the commissioning's
identify stage both do. No rclpy.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from ehs_common.parameter_files import Sections, read_parameter_file
from ehs_identification import recordings
from ehs_identification.fit import FitSettings, Identification, fit_traces, identify
from ehs_identification.free_parameters import default_free
from ehs_identification.parameter_out import identified_sections, write_parameter_file
from ehs_identification.plots import plot_fit
from ehs_plant_sim.plant_file import plant_records


@dataclass(frozen=True)
class IdentifyRun:
    """What :func:`identify_bags` fitted and wrote."""

    result: Identification
    recordings: list[recordings.Recording]
    sections: Sections       # what the parameter file holds
    params: Path             # the ros__parameters file
    figure: Path             # measured against simulated


def identify_bags(bags: Sequence[str | Path], out: str | Path, structure: str = 'rig',
                  params_file: str = '', free: Sequence[str] = (),
                  settings: FitSettings | None = None, figure: str | Path = '',
                  progress: Callable[[str], None] | None = None) -> IdentifyRun:
    """Load ``bags``, fit ``free`` (the structure's defaults if empty) of the ``structure``
    model started from ``params_file``, write the parameter file ``out`` and its figure (next
    to it unless ``figure``). Raises IdentificationError or ParameterError, one line."""
    settings = settings or FitSettings()
    base = read_parameter_file(params_file) if params_file else []
    start = plant_records(base, '', structure)
    recs = [recordings.load(b) for b in bags]
    for r in recs:
        if progress:
            progress(f'{r.name}: {len(r)} samples ({r.duration_s:g} s at '
                     f'{r.period_s * 1e3:g} ms)')
    res = identify(recs, start, list(free) or list(default_free(structure)), settings,
                   progress)
    sections = identified_sections(res, structure, base, start)
    path = write_parameter_file(out, sections, res, [str(b) for b in bags])
    png = plot_fit(fit_traces(recs, res, settings), recs[0].period_s,
                   Path(figure) if figure else path.with_suffix('.png'),
                   f'{recs[0].name}: the identified {structure} model against the readings')
    return IdentifyRun(res, recs, sections, path, png)
