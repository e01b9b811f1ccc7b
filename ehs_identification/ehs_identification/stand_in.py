"""A rig nobody tuned for: the rig plant with its uncertain values drawn from a seed.

What a catalogue gives least well, moved as the issue's hidden rig moves them: +/-30 % on the
bulk modulus, the valve's flow gain and its internal leakage, friction (Coulomb and breakaway
by one factor, so that breakaway stays above Coulomb), the spool's natural frequency anywhere
in 60-150 Hz. Used to test identification and gain transfer against a known truth, and as a
``--device-params`` file for a simulated stand-in rig. No rclpy.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ehs_plant_sim.plant_file import PlantRecords

SPREAD = 0.3                      # +/- relative, the values drawn uniformly
SPOOL_RANGE_HZ = (60.0, 150.0)


def draw(seed: int, nominal: PlantRecords) -> dict[str, float]:
    """The stand-in's values (by parameter name) for ``seed``."""
    rng = np.random.default_rng(seed)
    p, e = nominal.plant, nominal.effects

    def near(v: float) -> float:
        return float(v * rng.uniform(1.0 - SPREAD, 1.0 + SPREAD))

    bulk, kv, leak = (near(p.bulk_modulus_pa), near(p.valve_flow_gain_m3_per_s_v),
                      near(e.valve_leakage_m3_per_s_pa))
    friction = float(rng.uniform(1.0 - SPREAD, 1.0 + SPREAD))
    return {'bulk_modulus_pa': bulk, 'valve_flow_gain_m3_per_s_v': kv,
            'valve_leakage_m3_per_s_pa': leak,
            'coulomb_friction_n': e.coulomb_friction_n * friction,
            'static_friction_n': e.static_friction_n * friction,
            'spool_natural_frequency_hz': float(rng.uniform(*SPOOL_RANGE_HZ))}


def write_file(values: dict[str, float], path: str | Path, profile: str = 'rig') -> Path:
    """The stand-in as the simulator's ``ros__parameters`` file (``--device-params``)."""
    out = Path(path)
    out.write_text('/**/plant_sim:\n  ros__parameters:\n' + f'    plant_profile: {profile}\n'
                   + ''.join(f'    {k}: {v!r}\n' for k, v in values.items()))
    return out
