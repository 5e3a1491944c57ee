"""Sessions that differ only in their noise: `run-sweep --seed` seeds the sim bench's scatter; the exact-form bench."""

from __future__ import annotations

import numpy as np
import pytest

from labrig.bench_file import BUILTIN_BENCHES, load_bench
from labrig.cli.sweep_cmds import seeded_bench
from labrig.robot import load_robot
from labrig.simworld.robot import SimRobot


def test_seed_sets_the_sim_scatter_seed_and_leaves_the_rest() -> None:
    bench = load_bench("sim")
    assert bench.sim is not None
    seeded = seeded_bench(bench, 7)
    assert seeded.sim is not None and seeded.sim.seed == 7
    assert seeded.sim.model_dump(exclude={"seed"}) == bench.sim.model_dump(exclude={"seed"})
    assert seeded_bench(bench, None) == bench
    real = load_bench("labrig/bench_files/real-example.toml")
    assert seeded_bench(real, 7) == real  # a real bench has no scatter to seed


def test_two_seeds_give_the_same_robot_with_other_scatter() -> None:
    profile = load_robot("60deg")
    robots = []
    for seed in (3, 4):
        gap = seeded_bench(load_bench("sim-exact"), seed).sim
        assert gap is not None
        robots.append(SimRobot(profile.params, profile.drive_amplitude_per_volt, gap, profile.name))
    freqs = (30e3, 34e3)
    assert [robots[0].mean_speed_mm_s(f, 75.0) for f in freqs] == [robots[1].mean_speed_mm_s(f, 75.0) for f in freqs]
    a = np.array([[r.speed_mm_s(f, 75.0, visit) for f in freqs for visit in (1, 2, 3)] for r in robots])
    assert not np.allclose(a[0], a[1])


def test_the_exact_form_bench_differs_from_the_model_only_in_kappa() -> None:
    assert "sim-exact" in BUILTIN_BENCHES
    bench = load_bench("sim-exact")
    assert bench.is_simulated and bench.sim is not None
    for name in ("60deg", "45deg"):
        gap = bench.sim.for_robot(name)
        assert gap.speed_gain == 1.0 and gap.backward_gain == 1.0 and gap.freq_shift_hz == 0.0
        assert not gap.freq_map_hz and gap.model_frequency(31e3) == 31e3
        assert gap.mu_k_factor == 1.0 and gap.damping is None and gap.kappa_factor == pytest.approx(0.9)
    profile = load_robot("60deg")
    robot = SimRobot(profile.params, profile.drive_amplitude_per_volt, bench.sim, profile.name)
    assert robot.true_params.model_dump(exclude={"kappa"}) == profile.params.model_dump(exclude={"kappa"})
