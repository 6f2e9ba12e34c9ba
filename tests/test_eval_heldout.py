"""The ``heldout-demo`` scenario: one fit per left-out demo, scored like ``initial``."""

from __future__ import annotations

import numpy as np
import pytest
from eval_doubles import LinearPoseDS, RecordingDS, synthetic_demos

from se3ds_gym import dtw_distance, quat_error, rollout
from se3ds_gym.evaluation import (
    HELDOUT_SCENARIO,
    SCENARIOS,
    EvaluationError,
    PolicySpec,
    TaskSource,
    UnknownNameError,
    evaluate_heldout,
    evaluate_offline,
    evaluate_sim,
    run_comparison,
    summarize,
)

REC = PolicySpec("rec", "eval_doubles:RecordingDS")


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=4, n_samples=40, seed=3)


def test_each_fold_is_trained_without_its_demo_and_scored_against_it(demos):
    RecordingDS.fitted_on.clear()
    eps, fits = evaluate_heldout(REC, demos, task="t", seeds=(0, 2))
    names = [d.name for d in demos]
    assert RecordingDS.fitted_on == [tuple(n for n in names if n != left) for left in names]
    assert [f.n_demos for f in fits] == [3] * 4
    assert [(e.seed, e.demo) for e in eps] == [(s, i) for s in (0, 2) for i in range(4)]
    assert {(e.scenario, e.mode, e.policy, e.task) for e in eps} == {
        (HELDOUT_SCENARIO, "offline", "rec", "t")
    }
    for e in eps:
        # independent computation: fit on the others, roll out from the left-out start
        d = demos[e.demo]
        m = LinearPoseDS().fit([x for j, x in enumerate(demos) if j != e.demo])
        r = rollout(m, d.pos[0], d.quat[0], dt=float(np.mean(d.dt)), n_steps=d.n_samples)
        assert e.dtw == pytest.approx(dtw_distance(d.pos, r.pos[0]), rel=1e-12)
        assert e.quat_error == pytest.approx(quat_error(d.quat, r.quat[0]), rel=1e-12)
        np.testing.assert_allclose(e.trajectory.pos[0], d.pos[0])


def test_heldout_differs_from_initial_when_the_demo_matters(demos):
    eps, _ = evaluate_heldout(REC, demos, task="t")
    full = RecordingDS().fit(demos)
    init = evaluate_offline(full, demos, policy_name="rec", task="t", scenarios=["initial"])
    assert all(a.demo == b.demo for a, b in zip(eps, init, strict=True))
    assert any(a.dtw != b.dtw for a, b in zip(eps, init, strict=True))


def test_a_subset_of_demos_and_bad_input(demos):
    eps, fits = evaluate_heldout(REC, demos, task="t", demo_indices=[2])
    assert [e.demo for e in eps] == [2] and len(fits) == 1
    with pytest.raises(EvaluationError, match=r"at least 2 demos.*got 1"):
        evaluate_heldout(REC, demos[:1], task="t")
    with pytest.raises(EvaluationError, match=r"out of range.*4 demos"):
        evaluate_heldout(REC, demos, task="t", demo_indices=[4])


def test_single_fit_evaluations_refuse_the_heldout_scenario(demos):
    assert HELDOUT_SCENARIO in SCENARIOS
    m = LinearPoseDS().fit(demos)
    with pytest.raises(UnknownNameError, match=r"evaluate_offline.*refits.*evaluate_heldout"):
        evaluate_offline(m, demos, policy_name="p", task="t", scenarios=[HELDOUT_SCENARIO])
    with pytest.raises(UnknownNameError, match=r"evaluate_sim.*evaluate_heldout"):
        evaluate_sim(m, None, demos, policy_name="p", task="t", scenarios=[HELDOUT_SCENARIO])


def test_comparison_runs_it_offline_next_to_the_other_scenarios(demos):
    src = [TaskSource("t", demos)]
    comp = run_comparison(src, [REC], scenarios=["initial", HELDOUT_SCENARIO])
    sc = [e.scenario for e in comp.episodes]
    assert sc == ["initial"] * 4 + [HELDOUT_SCENARIO] * 4
    assert len(comp.fits) == 1  # the fold fits are not timed as the task's fit
    assert comp.config["scenarios"] == ["initial", HELDOUT_SCENARIO]
    rows = summarize(comp.episodes, comp.fits)
    assert [r.scenario for r in rows] == ["initial", HELDOUT_SCENARIO]
    only = run_comparison(src, [REC], scenarios=[HELDOUT_SCENARIO])
    assert [e.scenario for e in only.episodes] == [HELDOUT_SCENARIO] * 4
    with pytest.raises(EvaluationError, match="offline only; add the 'offline' mode"):
        run_comparison(src, [REC], scenarios=[HELDOUT_SCENARIO], modes=["sim"])


def test_lpvds_policies_fit_one_model_per_fold():
    from se3ds_gym.envs import load_default_demos

    demos = load_default_demos("se3ds_gym/Pouring-v0")[:3]
    spec = PolicySpec("se3", "policies:SE3LPVDS", {"n_components": 2})
    eps, fits = evaluate_heldout(spec, demos, task="Pouring")
    assert len(eps) == len(fits) == 3
    assert all(np.isfinite(e.dtw) and not e.diverged for e in eps)
    assert all(f.n_demos == 2 and f.n_params > 0 for f in fits)
