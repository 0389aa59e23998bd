"""Wheat-like plots drawn by a seed, for the loads' latency benchmarks (bench_loads_latency,
bench_live_latency): each plot its own geometry, masses and friction, as a season's plan holds them.

l 600-1000 mm, h/l 0.5-0.85, s 8-25 mm with s/l >= 0.012 (exact mode's table), heads 1-4 g, stems
0.5-1.5 g, mu 0-0.3, EI lognormal around 40,000 N*mm^2 (CV 25 %), the bar at 150-400 mm/s (the
field's speeds); the stem count from ``stems`` (both ends included). Both benchmarks draw from here so
that a seed means the same plots in each.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from stemflex.solver.loads import StemLoads


@dataclass
class Plot:
    plot_id: str
    length_mm: float
    height_mm: float
    spacing_mm: float
    stems: int
    ei_n_mm2: float
    loads: StemLoads
    speed_mm_s: float
    peak_n: float = math.nan  # bench_loads_latency: the direct run's first-stem Fx peak at ei_n_mm2


def design(n: int, seed: int, stems: tuple[int, int] = (3, 8)) -> list[Plot]:
    """``n`` plots P1..Pn drawn by ``seed``; the first k of them do not depend on ``n``."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        length = float(rng.uniform(600.0, 1000.0))
        loads = StemLoads(round(float(rng.uniform(1.0, 4.0)), 2), round(float(rng.uniform(0.5, 1.5)), 2),
                          round(float(rng.uniform(0.0, 0.3)), 3))  # fmt: skip
        out.append(Plot(f"P{k + 1}", round(length, 1), round(length * float(rng.uniform(0.5, 0.85)), 1),
                        round(float(rng.uniform(max(8.0, 0.012 * length), 25.0)), 1),
                        int(rng.integers(stems[0], stems[1] + 1)),
                        round(40_000.0 * float(np.exp(rng.normal(0.0, 0.25))), 0), loads,
                        round(float(rng.uniform(150.0, 400.0)), 0)))  # fmt: skip
    return out


def overrides_of(p: Plot) -> dict[str, float | int]:
    """The plot start's (and the plan row's) geometry and loads, by their override keys."""
    return {"length_mm": p.length_mm, "height_mm": p.height_mm, "spacing_mm": p.spacing_mm, "beams": p.stems,
            "head_mass_g": p.loads.head_mass_g, "stem_mass_g": p.loads.stem_mass_g,
            "bar_friction": p.loads.bar_friction}  # fmt: skip
