"""``commission.md``: the fit, the tuning and the confirmation of a commissioning run, side by
side, with the figures each stage drew."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ehs_app.commission_settings import CommissionSettings


def write_report(out: Path, s: CommissionSettings, done: dict[str, Any]) -> Path:
    """Write and return ``out/commission.md``."""
    ident, tune, confirm = done['identify'], done['tune'], done['confirm']
    g = s.graph
    lines = [
        '# Commissioning report', '',
        f'Rig: {g.describe()}; nodes\' parameters: {g.params_file or "Table 1"}'
        + (f'; the simulated plant\'s own file: {g.device_params_file}'
           if g.device_params_file else ''), '',
        '| stage | wall [s] | output |', '|---|---:|---|',
        f'| excite | {done["excite"]["wall_s"]} | `{done["excite"]["bag"]}` '
        f'({done["excite"]["reference"]}, {done["excite"]["samples"]} samples) |',
        f'| identify | {ident["wall_s"]} | `{ident["params"]}` |',
        f'| tune (twin) | {tune["wall_s"]} | `{tune["session"]}` ({tune["evaluations"]} '
        'episodes) |',
        f'| confirm (rig) | {confirm["wall_s"]} | `{confirm["tuned"]["bag"]}` |', '',
        f'## Fit ({s.structure} model, loop delay {ident["delay_samples"]} samples)', '',
        '| parameter | start | identified | 95 % interval |', '|---|---:|---:|---|']
    lines += [f'| `{e["name"]}` | {e["start"]:.5g} | {e["value"]:.5g} | '
              f'[{e["low"]:.5g}, {e["high"]:.5g}] |' for e in ident['estimates']]
    lines += ['', 'Fit NRMSE: ' + ', '.join(f'{k} {100 * v:.1f} %'
                                             for k, v in ident['nrmse'].items()), '']
    lines += [f'- note: {n}' for n in ident.get('notes', [])]
    lines += ['',
              f'![fit]({Path(ident["figure"]).name})', '',
              '## Tuning and confirmation', '',
              f'PSO {s.pso.particles} x {s.pso.iterations} in the twin of the identified '
              f'model; episode {s.episode.reference}, {s.episode.duration_s:g} s, mode '
              f'{s.episode.mode}.', '',
              '| gains | k1, k2, k3 | ITAE twin | ITAE rig | rig / twin | overshoot rig [%] '
              '| steady-state error rig [N] | rig end |', '|---|---|---:|---:|---:|---:|---:|---|']
    for name, row in confirm.items():
        if not isinstance(row, dict):
            continue
        tw, rg = row['twin']['itae_n_s2'], row['rig'].get('itae_n_s2', float('nan'))
        k = ', '.join(f'{v:g}' for v in row['gains'])
        ratio = rg / tw if tw else float('nan')
        lines.append(f'| {name} | {k} | {tw:.4g} | {rg:.4g} | {ratio:.3f} '
                     f'| {row["rig"].get("overshoot_pct", float("nan")):.2f} | '
                     f'{row["rig"].get("steady_state_error_n", float("nan")):.1f} | '
                     f'{row["rig_end"]} |')
        if row.get('reason'):
            lines.append(f'|  | {row["reason"]} |  |  |  |  |  |  |')
    lines += ['', 'Every stage re-runs by hand: `./ehs identify` on the excitation bag, '
              '`./ehs tune --twin --params` on the identified file, `./ehs episode` with the '
              'tuned gains on the rig.', '']
    path = out / 'commission.md'
    path.write_text('\n'.join(lines))
    return path
