"""Scenarios: offsets of the documented size, seeding and reproducibility, bad names."""

from __future__ import annotations

import numpy as np
import pytest
from eval_doubles import synthetic_demos

from se3ds_gym import quat_conjugate, quat_multiply, rotation_angle
from se3ds_gym.evaluation import (
    SCENARIOS,
    ScenarioConfig,
    UnknownNameError,
    check_scenarios,
    scenario_start,
    spatial_extent,
)


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=4, n_samples=41)


def test_spatial_extent_is_the_bounding_box_diagonal():
    d = synthetic_demos(n_demos=2)
    pos = np.concatenate([x.pos for x in d])
    want = np.sqrt(np.sum((pos.max(0) - pos.min(0)) ** 2))
    assert spatial_extent(d) == pytest.approx(want)


def test_initial_starts_at_the_demo_start(demos):
    for i in range(len(demos)):
        s = scenario_start(demos, i, "initial", seed=3, task="t")
        np.testing.assert_array_equal(s.pos0, demos[i].pos[0])
        np.testing.assert_array_equal(s.quat0, demos[i].quat[0])
        assert s.perturb_step is None


@pytest.mark.parametrize("frac, deg", [(0.2, 20.0), (0.05, 90.0), (0.5, 3.0)])
def test_unmodeled_offset_has_the_documented_size(demos, frac, deg):
    cfg = ScenarioConfig(pos_offset_fraction=frac, angle_offset_deg=deg)
    ext = spatial_extent(demos)
    for seed in range(5):
        for i in range(len(demos)):
            s = scenario_start(demos, i, "unmodeled", seed=seed, task="t", config=cfg)
            assert np.linalg.norm(s.pos0 - demos[i].pos[0]) == pytest.approx(frac * ext)
            rel = quat_multiply(s.quat0, quat_conjugate(demos[i].quat[0]))
            assert rotation_angle(rel) == pytest.approx(np.deg2rad(deg), abs=1e-9)


def test_perturbed_push_has_the_documented_size_and_place(demos):
    ext = spatial_extent(demos)
    s = scenario_start(demos, 1, "perturbed", seed=0, task="t")
    np.testing.assert_array_equal(s.pos0, demos[1].pos[0])
    assert s.perturb_step == round(0.3 * (demos[1].n_samples - 1)) == 12
    assert np.linalg.norm(s.perturb_pos) == pytest.approx(0.2 * ext)
    assert rotation_angle(s.perturb_quat) == pytest.approx(np.deg2rad(20.0))
    s = scenario_start(
        demos,
        1,
        "perturbed",
        seed=0,
        task="t",
        n_samples=101,
        config=ScenarioConfig(perturb_at_fraction=0.5),
    )
    assert s.perturb_step == 50


def test_offsets_are_seeded_and_reproducible(demos):
    a = scenario_start(demos, 2, "unmodeled", seed=7, task="openbox")
    b = scenario_start(demos, 2, "unmodeled", seed=7, task="openbox")
    np.testing.assert_array_equal(a.pos0, b.pos0)
    np.testing.assert_array_equal(a.quat0, b.quat0)
    # Another seed, task, demo or scenario draws another offset.
    for kw in ({"seed": 8}, {"task": "pouring"}):
        c = scenario_start(demos, 2, "unmodeled", **{"seed": 7, "task": "openbox", **kw})
        assert not np.allclose(c.pos0, a.pos0)
    d = scenario_start(demos, 3, "unmodeled", seed=7, task="openbox")
    assert not np.allclose(d.pos0 - demos[3].pos[0], a.pos0 - demos[2].pos[0])
    p = scenario_start(demos, 2, "perturbed", seed=7, task="openbox")
    assert not np.allclose(p.perturb_pos, a.pos0 - demos[2].pos[0])


def test_offsets_do_not_depend_on_global_random_state(demos):
    # The legacy global state is exactly what must not matter here.
    np.random.seed(1)  # noqa: NPY002
    a = scenario_start(demos, 0, "perturbed", seed=0, task="t")
    np.random.seed(2)  # noqa: NPY002
    np.random.random(100)  # noqa: NPY002
    b = scenario_start(demos, 0, "perturbed", seed=0, task="t")
    np.testing.assert_array_equal(a.perturb_pos, b.perturb_pos)
    np.testing.assert_array_equal(a.perturb_quat, b.perturb_quat)


def test_directions_are_spread_over_the_sphere(demos):
    # 200 seeds: the mean offset direction is near zero and every octant is visited.
    d = np.array(
        [
            scenario_start(demos, 0, "unmodeled", seed=s, task="t").pos0 - demos[0].pos[0]
            for s in range(200)
        ]
    )
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    assert np.linalg.norm(d.mean(0)) < 0.2
    assert len({tuple(x) for x in (d > 0).astype(int)}) == 8


def test_bad_names_and_config():
    with pytest.raises(UnknownNameError, match="valid scenarios: initial, unmodeled, perturbed"):
        check_scenarios(["initial", "sideways"])
    with pytest.raises(UnknownNameError, match="no scenario given"):
        check_scenarios([])
    assert check_scenarios(["perturbed", "initial", "perturbed"]) == ("perturbed", "initial")
    # appended last: the offsets' seeds use the index, so the paper's three keep theirs
    assert SCENARIOS == ("initial", "unmodeled", "perturbed", "heldout-demo", "new-goal")
    d = synthetic_demos()
    s = scenario_start(d, 1, "heldout-demo", seed=0, task="t")
    assert s.scenario == "heldout-demo" and s.perturb_step is None
    np.testing.assert_array_equal(s.pos0, d[1].pos[0])
    np.testing.assert_array_equal(s.quat0, d[1].quat[0])
    with pytest.raises(ValueError, match="perturb_at_fraction"):
        ScenarioConfig(perturb_at_fraction=1.0)
    with pytest.raises(ValueError, match="angle_offset_deg"):
        ScenarioConfig(angle_offset_deg=-1.0)
    with pytest.raises(ValueError, match="pos_offset_fraction"):
        ScenarioConfig(pos_offset_fraction=float("nan"))
    with pytest.raises(ValueError, match="seed"):
        scenario_start(synthetic_demos(), 0, "unmodeled", seed=-1, task="t")
