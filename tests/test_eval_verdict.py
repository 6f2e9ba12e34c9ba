"""The report's one-sentence verdict: which policy is best where."""

from __future__ import annotations

import math

from se3ds_gym.evaluation._verdict import best_policy_sentence
from se3ds_gym.evaluation.results import SummaryRow


def _row(mode, scenario, policy, dtw, success=None):
    return SummaryRow(
        mode=mode,
        scenario=scenario,
        policy=policy,
        pos_unit="m",
        n_tasks=2,
        n_episodes=4,
        n_diverged=0,
        dtw_mean=dtw,
        dtw_per_sample_mean=dtw / 100,
        n_ref_samples=100,
        dtw_median=dtw,
        dtw_q1=dtw,
        dtw_q3=dtw,
        quat_error_mean=0.1,
        quat_error_median=0.1,
        quat_error_q1=0.1,
        quat_error_q3=0.1,
        quat_error_dtw_median=0.1,
        converged_fraction=1.0,
        success_rate=success,
        fit_time_s=0.1,
        n_params=10,
    )


def test_offline_lowest_dtw_and_sim_highest_success_then_dtw():
    rows = [
        _row("offline", "initial", "a", 2.0),
        _row("offline", "initial", "b", 1.0),
        _row("sim", "initial", "a", 0.5, success=1.0),
        _row("sim", "initial", "b", 0.2, success=0.5),
        _row("sim", "unmodeled", "a", 0.9, success=0.5),
        _row("sim", "unmodeled", "b", 0.4, success=0.5),
    ]
    s = best_policy_sentence(rows)
    assert "offline initial: b;" in s
    assert "sim initial: a;" in s
    assert s.endswith("sim unmodeled: b.")


def test_ties_name_every_winner_and_nan_never_wins():
    rows = [
        _row("offline", "initial", "a", 1.0),
        _row("offline", "initial", "b", 1.0),
        _row("offline", "initial", "c", math.nan),
        _row("offline", "perturbed", "a", math.nan),
        _row("offline", "perturbed", "c", 3.0),
    ]
    s = best_policy_sentence(rows)
    assert "offline initial: a and b;" in s
    assert "offline perturbed: c." in s


def test_nothing_to_compare_gives_no_sentence():
    assert best_policy_sentence([]) == ""
    assert best_policy_sentence([_row("offline", "initial", "a", 1.0)]) == ""
