"""Large batches are predicted in chunks: the same twists as one call on the whole batch, and a
memory that does not grow with the batch beyond the inputs and outputs."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from memory_probe import peak_mib
from model_kinds import fitting_demos
from threadpoolctl import threadpool_limits

from baselines import NODEPolicy
from baselines import node as node_module
from policies import LPVDS, SE3LPVDS, QuaternionDS, _kernels


def _states(rng, n, scale=30.0):
    pos = np.array([10.0, -5.0, 20.0]) + rng.normal(scale=scale, size=(n, 3))
    quat = rng.normal(size=(n, 4))
    return pos, quat / np.linalg.norm(quat, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def lpv_models():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        demos = fitting_demos()
        return [cls(n_components=6).fit(demos) for cls in (SE3LPVDS, LPVDS, QuaternionDS)]


@pytest.mark.parametrize("n", [1500, 3000])  # the serial and the parallel kernel
@pytest.mark.parametrize("chunk", [7, 777])
def test_the_kernel_in_chunks_gives_the_same_twists_and_gates(lpv_models, monkeypatch, n, chunk):
    rng = np.random.default_rng(n)
    pos, quat = _states(rng, n)
    for model in lpv_models:
        whole = _kernels.evaluate(model._kernel, pos, quat, want_gamma=True)
        monkeypatch.setattr(_kernels, "CHUNK_STATES", chunk)
        parts = _kernels.evaluate(model._kernel, pos, quat, want_gamma=True)
        chunked = model.predict(pos, quat)
        monkeypatch.undo()
        for a, b in zip(whole, parts, strict=True):
            np.testing.assert_array_equal(a, b)
        for a, b in zip(model.predict(pos, quat), chunked, strict=True):
            np.testing.assert_array_equal(a, b)


def test_the_kernel_scratch_does_not_grow_with_the_batch(lpv_models, monkeypatch):
    model = lpv_models[0]
    k = model.n_components_
    n = 200_000
    pos, quat = _states(np.random.default_rng(0), n)
    outputs = n * 6 * 8 / 2**20
    bound = outputs + 2 * k * 8 * _kernels.CHUNK_STATES / 2**20 + 1.0
    chunked = peak_mib(lambda: _kernels.evaluate(model._kernel, pos, quat))
    monkeypatch.setattr(_kernels, "CHUNK_STATES", n)
    whole = peak_mib(lambda: _kernels.evaluate(model._kernel, pos, quat))
    assert chunked < bound < whole  # the scratch of a whole batch: 2 K doubles per state


@pytest.fixture(scope="module")
def nodes():
    demos = fitting_demos()
    fast = {"n_iter": 3, "eval_every": 1, "progress": False, "method": "rk4"}
    return (
        NODEPolicy((64, 64), **fast).fit(demos),
        NODEPolicy((16,), time_input=True, **fast).fit(demos),
    )


def _predict(policy, pos, quat, t):
    return policy.predict(pos, quat, **({"t": t} if policy.time_input else {}))


@pytest.mark.parametrize("n", [1, 2, 63, 64, 65, 129, 1000])
def test_node_predict_in_chunks_gives_the_rows_of_one_whole_call(nodes, monkeypatch, n):
    rng = np.random.default_rng(n)
    pos, quat = _states(rng, n)
    t = rng.uniform(0.0, 10.0, n)
    for policy in nodes:
        monkeypatch.setattr(node_module, "PREDICT_CHUNK_BYTES", 1 << 40)
        assert policy._chunk_rows() >= n  # one call
        with threadpool_limits(1):
            whole = _predict(policy, pos, quat, t)
        whole_threads = _predict(policy, pos, quat, t)
        monkeypatch.setattr(node_module, "PREDICT_CHUNK_BYTES", 1)
        assert policy._chunk_rows() == 64  # the smallest chunk
        with threadpool_limits(1):
            parts = _predict(policy, pos, quat, t)
        parts_threads = _predict(policy, pos, quat, t)
        monkeypatch.undo()
        for a, b, c, d in zip(whole, parts, whole_threads, parts_threads, strict=True):
            np.testing.assert_array_equal(a, b)  # one BLAS thread: every row alike
            scale = np.abs(a).max() + 1.0
            np.testing.assert_allclose(c, a, rtol=0, atol=1e-13 * scale)
            np.testing.assert_allclose(d, a, rtol=0, atol=1e-13 * scale)


def test_node_chunks_are_sized_to_the_widest_layer(nodes, monkeypatch):
    wide, narrow = nodes
    for policy, width in ((wide, 64), (narrow, 16)):
        rows = policy._chunk_rows()
        assert rows % 64 == 0
        assert rows * 4 * 8 * (width + 16) <= node_module.PREDICT_CHUNK_BYTES
        assert (rows + 64) * 4 * 8 * (width + 16) > node_module.PREDICT_CHUNK_BYTES


def test_node_predict_memory_does_not_grow_with_the_batch(nodes, monkeypatch):
    policy = nodes[0]
    n = 100_000
    pos, quat = _states(np.random.default_rng(1), n)
    io = n * (4 + 6) * 8 / 2**20  # the normalised quaternions and the twist
    bound = io + 1.5 * node_module.PREDICT_CHUNK_BYTES / 2**20 + 2.0
    chunked = peak_mib(lambda: policy.predict(pos, quat))
    monkeypatch.setattr(node_module, "PREDICT_CHUNK_BYTES", 1 << 40)
    whole = peak_mib(lambda: policy.predict(pos, quat))
    assert chunked < bound < whole  # a whole batch: about 4 activations of 64 doubles per row


def test_the_serial_and_the_parallel_kernel_agree_bit_for_bit(lpv_models):
    """What makes any chunking of the kernel exact: a state's twist does not depend on the
    batch it is in, nor on the loop (serial below 2048 states, parallel above)."""
    n = 3 * _kernels._PARALLEL_MIN_BATCH
    pos, quat = _states(np.random.default_rng(5), n)
    for model in lpv_models:
        whole = _kernels.evaluate(model._kernel, pos, quat, want_gamma=True)
        for s in range(0, n, 1000):
            part = _kernels.evaluate(model._kernel, pos[s : s + 1000], quat[s : s + 1000],
                                     want_gamma=True)  # fmt: skip
            for a, b in zip(part, whole, strict=True):
                np.testing.assert_array_equal(a, b[s : s + 1000])


def test_decoupled_predict_in_chunks(lpv_models, monkeypatch):
    from policies import DecoupledSE3DS

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = DecoupledSE3DS(LPVDS(n_components=3), QuaternionDS(n_components=3))
        model.fit(fitting_demos())
    pos, quat = _states(np.random.default_rng(6), 3000)
    whole = model.predict(pos, quat)
    monkeypatch.setattr(_kernels, "CHUNK_STATES", 700)
    for a, b in zip(whole, model.predict(pos, quat), strict=True):
        np.testing.assert_array_equal(a, b)
    lists = model.predict(pos.tolist(), quat.tolist())  # not an array: one call
    np.testing.assert_array_equal(lists[1], whole[1])
    with pytest.raises(ValueError, match=r"quat: contains 1 non-finite value"):
        model.predict(pos, np.vstack([quat[:-1], [np.nan, 0, 0, 0]]))
