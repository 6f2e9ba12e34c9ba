"""The eval script refuses every bad value before the first fit: exit status 2 and one line
``se3ds-eval: error: ...`` naming the option or parameter."""

from __future__ import annotations

import re

import numpy as np
import pytest
from eval_doubles import CountingDS, synthetic_demos

from se3ds_gym.evaluation.cli import main

COUNT = "eval_doubles:CountingDS"


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """A RoboTasks9-layout folder with one small synthetic task (3 demos, 40 samples, cm)."""
    path = tmp_path_factory.mktemp("rt9")
    demos = synthetic_demos(n_demos=3, n_samples=40)
    arr = np.stack([np.concatenate([100 * d.pos, d.quat], axis=1) for d in demos])
    np.save(path / "toy.npy", arr)
    return path


def _run(argv, capsys):
    CountingDS.n_fits = 0
    code = main(argv)
    return code, capsys.readouterr().err


@pytest.mark.parametrize(
    "extra, message",
    [
        (
            ["--policies", f"{COUNT},se3-lpvds", "--param", "se3-lpvds.ridge=-1"],
            r"policy 'se3-lpvds': bad parameter: ridge: expected a number >= 0, got -1",
        ),
        (
            ["--policies", f"{COUNT},se3-lpvds", "--param", "se3-lpvds.n_components=abc"],
            r"policy 'se3-lpvds': bad parameter: n_components",
        ),
        (
            ["--policies", f"{COUNT},se3-lpvds", "--param", "se3-lpvds.background_weight=1.5"],
            r"background_weight: expected a number in \[0, 1\), got 1\.5",
        ),
        (
            ["--policies", f"{COUNT},decoupled-se3ds", "--param",
             'decoupled-se3ds.position_model="x"'],
            r"policy 'decoupled-se3ds': bad parameter: .*position_model must be an LPVDS",
        ),
        (
            ["--policies", f"{COUNT},node", "--param", "node.n_iter=-5"],
            r"policy 'node': bad parameter: n_iter: expected an int >= 0, got -5",
        ),
        (["--policies", COUNT, "--seeds", ","], r"--seeds: expected one or more integers"),
        (["--policies", COUNT, "--seeds", "0,-1"], r"--seeds: expected integers >= 0, got \[-1\]"),
        (["--policies", COUNT, "--sim-demos", "0"], r"--sim-demos: expected an integer >= 1"),
        (["--policies", COUNT, "--torch-threads", "0"], r"--threads must be >= 1, got 0"),
        (
            ["--policies", COUNT, "--cost-sizes", "-5"],
            r"--cost-sizes: expected total sample counts >= 6 .*3 demos.*'toy'.*got \[-5\]",
        ),
        (["--policies", COUNT, "--sample-rate-hz", "inf"], r"--sample-rate-hz: expected a finite"),
        (["--policies", COUNT, "--push-duration", "0"], r"--push-duration: expected a finite"),
    ],
    ids=[
        "ridge",
        "n-components",
        "background-weight",
        "decoupled-submodel",
        "node-n-iter",
        "seeds-empty",
        "seeds-negative",
        "sim-demos",
        "torch-threads",
        "cost-sizes",
        "sample-rate",
        "push-duration",
    ],
)  # fmt: skip
def test_bad_values_fail_before_any_fit(extra, message, folder, tmp_path, capsys):
    out = tmp_path / "o"
    code, err = _run(
        ["--robotasks9", str(folder), "--out", str(out), "--no-progress", *extra], capsys
    )
    assert code == 2, err
    assert err.startswith("se3ds-eval: error: ") and err.count("\n") == 1, err
    assert re.search(message, err), err
    assert CountingDS.n_fits == 0
    assert not any(out.iterdir()) if out.exists() else True


def test_a_task_file_instead_of_the_folder(folder, tmp_path, capsys):
    code, err = _run(
        ["--robotasks9", str(folder / "toy.npy"), "--out", str(tmp_path), "--policies", COUNT],
        capsys,
    )
    assert code == 2
    assert re.search(r"toy\.npy is a file; give the folder that holds the <task>\.npy", err), err


def test_good_values_still_run(folder, tmp_path, capsys):
    code, err = _run(
        [
            "--robotasks9",
            str(folder),
            "--out",
            str(tmp_path / "ok"),
            "--no-progress",
            "--policies",
            COUNT,
            "--cost-sizes",
            "6",
            "--push-duration",
            "0.5",
        ],
        capsys,
    )
    assert code == 0, err
    assert CountingDS.n_fits == 2  # the task, and the cost-sweep fit
