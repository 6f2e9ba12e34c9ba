"""NODEPolicy's progress report: a tqdm bar on a terminal, a few plain lines in a log."""

from __future__ import annotations

import io
import sys

import pytest
from policy_synthetic import synthetic_demos

import baselines._node_torch as node_torch
from baselines import NODEPolicy

FAST = {"hidden_sizes": (8, 8), "n_iter": 40, "batch_size": 4, "eval_every": 10,
        "method": "rk4", "random_state": 0, "n_threads": 1}  # fmt: skip


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=2, n_samples=40, dt=0.05, seed=4)


def _fit_output(demos, monkeypatch, stream, **kw) -> str:
    monkeypatch.setattr(sys, "stderr", stream)
    NODEPolicy(**{**FAST, **kw}).fit(demos)
    monkeypatch.undo()
    return stream.getvalue()


def test_log_gets_plain_lines_not_carriage_returns(demos, monkeypatch):
    out = _fit_output(demos, monkeypatch, io.StringIO())
    assert "\r" not in out
    lines = out.splitlines()
    assert len(lines) == 1  # a fit shorter than the interval: only the final line
    assert lines[0].startswith("NODE fit: 40/40 iterations, ")
    assert "best=" in lines[0]


def test_log_lines_are_rate_limited(demos, monkeypatch):
    """With no interval every iteration would get a line; the interval is what limits them."""
    monkeypatch.setattr(node_torch, "LOG_INTERVAL_S", 0.0)
    out = _fit_output(demos, monkeypatch, io.StringIO())
    assert len(out.splitlines()) == FAST["n_iter"] + 1
    monkeypatch.setattr(node_torch, "LOG_INTERVAL_S", 3600.0)
    out = _fit_output(demos, monkeypatch, io.StringIO())
    assert len(out.splitlines()) == 1


def test_terminal_gets_the_bar_and_progress_false_gets_nothing(demos, monkeypatch):
    out = _fit_output(demos, monkeypatch, _Terminal())
    assert "\r" in out and "NODE fit" in out
    assert _fit_output(demos, monkeypatch, io.StringIO(), progress=False) == ""
    assert _fit_output(demos, monkeypatch, _Terminal(), progress=False) == ""
