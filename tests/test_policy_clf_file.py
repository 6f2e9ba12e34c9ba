"""The CLFSE3DS model file (policies/clf/file.py, version 4; its schema policies/clf/schema.py)
from an untrusted source.

A saved model loads back bit for bit. Every value a file holds is checked on load: each field of
the header's scales, each hyperparameter, the unit, frame, parameter count and Lyapunov
objective, and each array. A mutated file either raises a ModelFileError that names the file, the
member or header field and the bound it broke, or, when the edit is harmless, loads a model that
passes its certificate and commands finite twists. The tests write mutated files by rewriting
the ``.npz``: the members are loaded, the header (a uint8 JSON member ``__header__``) or an array
is edited, and a new archive is written with ``np.savez``.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from policy_synthetic import synthetic_demos

from policies.clf import CLFSE3DS, SE3LPVDSPrior, check_clf_certificate
from policies.clf.fit import DataScales
from se3ds_gym import ModelFileError, integrate_pose
from se3ds_gym.quaternion import quat_normalize

#: The expected outcome of a mutation that leaves a valid model.
HARMLESS = None


# ---------------------------------------------------------------- fixtures and helpers
@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=3, n_samples=120, seed=11)


@pytest.fixture(scope="module")
def fitted(demos):
    """The variants of the model file: with the default prior (wide regression and all), without
    a prior, and with a prior but no wide regression."""
    return {
        "prior": CLFSE3DS().fit(demos),
        "none": CLFSE3DS(prior=None).fit(demos),
        "prior_no_wide": CLFSE3DS(prior=SE3LPVDSPrior(wide_bandwidth=None)).fit(demos),
    }


@pytest.fixture(scope="module")
def model(fitted):
    return fitted["prior"]


@pytest.fixture(scope="module")
def saved(model, tmp_path_factory):
    return model.save(tmp_path_factory.mktemp("clf_file") / "model")


@pytest.fixture(scope="module")
def saved_bare(fitted, tmp_path_factory):
    return fitted["none"].save(tmp_path_factory.mktemp("clf_file_bare") / "model")


@pytest.fixture(scope="module")
def probe(model):
    """Seeded poses where a loaded model must command finite twists: the demos' box scaled by 3
    with any orientation (both covers), poses near and at the attractor, and far-field poses."""
    rng = np.random.default_rng(2024)
    lo, hi = model.pos_bounds_
    centre, half = 0.5 * (lo + hi), 1.5 * (hi - lo)
    n = 200
    pos = centre + rng.uniform(-1.0, 1.0, size=(n, 3)) * half
    quat = quat_normalize(rng.normal(size=(n, 4)))
    ext = model.scales_.extent
    r = 10.0 ** rng.uniform(-8.0, -2.0, size=(20, 1))
    near = model.attractor_pos_ + r * ext * rng.normal(size=(20, 3))
    far = model.attractor_pos_ + ext * np.array([[2e6, 0, 0], [0, -3e7, 1e7], [1e9, 1e9, -1e9]])
    pos = np.concatenate([pos, pos, near, far, model.attractor_pos_[None]])
    q_att = np.tile(model.attractor_quat_, (len(near) + len(far) + 1, 1))
    quat = np.concatenate([quat, -quat, q_att])
    return pos, quat


def _members(path) -> tuple[dict, dict[str, np.ndarray]]:
    """The header (dict) and the arrays of a model file."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(bytes(arrays.pop("__header__")).decode())
    return header, arrays


def _write(path, header: dict, arrays: dict):
    raw = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    np.savez(path, __header__=raw, **arrays)
    return path


def _mutated(src, dst, *, header=None, arrays=None):
    """A copy of the model file ``src`` at ``dst`` with ``header(h)`` applied to its header dict
    and ``arrays(a)`` to its dict of arrays (both edit in place)."""
    h, a = _members(src)
    if header is not None:
        header(h)
    if arrays is not None:
        arrays(a)
    return _write(dst, h, a)


def _refused(path, pattern: str) -> ModelFileError:
    with pytest.raises(ModelFileError, match=pattern) as info:
        CLFSE3DS.load(path)
    assert path.name in str(info.value), "the message names the file"
    return info.value


def _harmless(path, probe) -> CLFSE3DS:
    loaded = CLFSE3DS.load(path)
    assert loaded.certificate_ is not None and loaded.certificate_.passed
    lin, ang = loaded.predict(*probe)
    assert np.all(np.isfinite(lin)) and np.all(np.isfinite(ang))
    return loaded


def _check(path, expected, probe):
    """Assert the outcome of loading a mutated file: refused with a message matching
    ``expected``, or (``HARMLESS``) a valid model with finite twists."""
    if expected is HARMLESS:
        return _harmless(path, probe)
    return _refused(path, expected)


def _field(name: str) -> str:
    """A message whose subject is the scales field ``name``."""
    return rf"header field 'scales\.{re.escape(name)}' (= \S+ )?must be"


# ---------------------------------------------------------------- round trip
@pytest.mark.parametrize("variant", ["prior", "none", "prior_no_wide"])
def test_round_trip_is_bit_identical(fitted, variant, probe, tmp_path):
    m = fitted[variant]
    path = m.save(tmp_path / "m")
    loaded = CLFSE3DS.load(path)
    pos, quat = probe
    for a, b in zip(m.predict(pos, quat), loaded.predict(pos, quat), strict=True):
        assert np.array_equal(a, b)
    assert np.array_equal(m.lyapunov_value(pos, quat), loaded.lyapunov_value(pos, quat))
    g, lg = m.guarantee_, loaded.guarantee_
    assert np.array_equal(g.rates, lg.rates)
    assert (g.log_v_tol, g.log_v_max, g.n_steps, g.convergence_time_s) == (
        lg.log_v_tol,
        lg.log_v_max,
        lg.n_steps,
        lg.convergence_time_s,
    )
    assert loaded.n_params_ == m.n_params_
    assert loaded.scales_ == m.scales_
    assert (loaded.pos_unit_, loaded.frame_) == (m.pos_unit_, m.frame_)
    for key, value in m.get_params(deep=False).items():
        other = getattr(loaded, key)
        if key in ("prior", "lyapunov"):
            assert (other is None) == (value is None)
            assert value is None or other.get_params() == value.get_params()
        else:
            assert other == value, key
    assert (loaded.flow_ is None) == (m.flow_ is None)
    assert (loaded.wide_samples_ is None) == (m.wide_samples_ is None)
    # the same poses, the same twists: the certificate checked on load is the fit's
    assert loaded.certificate_ == m.certificate_
    # and the loaded model writes the same file again
    again = loaded.save(tmp_path / "again")
    (h1, a1), (h2, a2) = _members(path), _members(again)
    assert h1 == h2
    assert a1.keys() == a2.keys()
    assert all(np.array_equal(a1[k], a2[k]) and a1[k].dtype == a2[k].dtype for k in a1)


def test_the_file_holds_the_documented_members(model, saved):
    header, arrays = _members(saved)
    assert header["kind"] == "CLFSE3DS" and header["version"] == 4
    own = {k for k in arrays if not k.startswith("prior_")}
    blocks = {f"{k}_{b}" for k in ("P0", "P", "mu") for b in ("pos", "quat")}
    assert own == {
        "attractor_pos", "attractor_quat", "samples", "targets", "pos_bounds", "rates",
        "wide_samples", "wide_values", "spacing", *blocks,
    }  # fmt: skip
    assert set(header["meta"]) == {
        "params", "scales", "pos_unit", "frame", "n_params", "lyapunov_objective", "prior",
    }  # fmt: skip
    assert header["meta"]["scales"] == model.scales_._asdict()
    assert arrays["rates"].shape == (32,)


def test_the_schema_declares_every_member_the_file_holds(saved):
    """The schema's own members are the file's (only a moved model adds the two move members),
    and the prior flow's are SE3LPVDS's, prefixed."""
    from policies import SE3LPVDS

    schema = CLFSE3DS.file_schema()
    _, arrays = _members(saved)
    own = {m.name for m in schema.members}
    assert own - set(arrays) == {"move_delta", "move_rotvec"}
    prior = {"prior_" + k for k in SE3LPVDS.file_schema().member_names()}
    assert schema.member_names() == own | prior
    moves = {"move_delta", "move_rotvec", "prior_move_delta", "prior_move_rotvec"}
    assert set(arrays) == schema.member_names() - moves


def test_a_file_whose_prior_flow_is_moved_is_refused(saved, tmp_path):
    """The prior flow is never moved (a CLFSE3DS moves through its own warp): a file that says
    it is, with the prior's move members, is refused naming the field."""
    meta, arrays = _members(saved)
    meta["meta"]["prior"]["moved"] = True
    arrays["prior_move_delta"] = np.zeros(3)
    arrays["prior_move_rotvec"] = np.zeros(3)
    path = _write(tmp_path / "moved_prior.npz", meta, arrays)
    _refused(path, r"'prior\.moved'.* must be false")


def test_a_model_with_quadratic_lyapunov_functions_round_trips(demos, tmp_path, probe):
    """No asymmetric term (``L = 0``: members ``P_b`` (0, 3, 3), ``mu_b`` (0, 3))."""
    from policies.clf import WSAQF

    m = CLFSE3DS(prior=None, lyapunov=WSAQF(n_terms=0)).fit(demos)
    loaded = _harmless(m.save(tmp_path / "q"), probe)
    assert loaded.lyapunov_pos_.p.shape == (0, 3, 3)
    for a, b in zip(m.predict(*probe), loaded.predict(*probe), strict=True):
        assert np.array_equal(a, b)


# ---------------------------------------------------------------- header: the scales
SCALE_BAD = {
    "negative": -1.0,
    "zero": 0.0,
    "nan string": "nan",
    "nan": float("nan"),
    "inf": float("inf"),
    "string": "abc",
    "bool": True,
    "list": [1.0],
}


@pytest.mark.parametrize("value", SCALE_BAD.values(), ids=SCALE_BAD.keys())
@pytest.mark.parametrize("name", DataScales._fields)
def test_every_scale_field_is_checked(saved, tmp_path, name, value, probe):
    def edit(h):
        h["meta"]["scales"][name] = value

    path = _mutated(saved, tmp_path / "m.npz", header=edit)
    if name == "wide_h" and value == 0.0:
        # 0 is the value that says "no wide regression": refused with one
        _refused(path, r"header field 'scales\.wide_h' = 0 must be > 0 with a wide regression")
    else:
        _refused(path, _field(name))


@pytest.mark.parametrize("name", DataScales._fields)
def test_a_missing_scale_field_is_named(saved, tmp_path, name):
    def edit(h):
        del h["meta"]["scales"][name]

    _refused(
        _mutated(saved, tmp_path / "m.npz", header=edit),
        rf"header field 'scales\.{name}' is missing",
    )


#: ``1e300`` in each field: the outcome the file's checks give.
HUGE = {
    # a mean demo duration of 1e300 s: the time the file states comes from its rates, not from
    # the horizon, and stays what it was (checked below)
    "time_scale": HARMLESS,
    "dt": r"header field 'scales\.dt' = 1e\+300 s must be less than header field 'scales\.time_sc",
    "extent": r"header field 'scales\.extent' = 1e\+300 must be the diagonal of member 'pos_bo",
    "w": r"header field 'scales\.w' = 1e\+300 must be at most 1e\+06 extents",
    "h": r"header field 'scales\.h' = 1e\+300 must be at most 1e\+06 extents",
    "wide_h": r"header field 'scales\.wide_h' = 1e\+300 must be at most 1e\+06 extents",
}


@pytest.mark.parametrize("name", list(HUGE))
def test_huge_scale_fields(saved, model, tmp_path, name, probe):
    def edit(h):
        h["meta"]["scales"][name] = 1e300

    loaded = _check(_mutated(saved, tmp_path / "m.npz", header=edit), HUGE[name], probe)
    if HUGE[name] is HARMLESS:
        g, lg = model.guarantee_, loaded.guarantee_
        assert np.array_equal(g.rates, lg.rates)
        assert (g.n_steps, g.convergence_time_s) == (lg.n_steps, lg.convergence_time_s)


@pytest.mark.parametrize(
    "name, value",
    [
        pytest.param(n, v, id=f"{n}={v:g}")
        for n in ("spread_pos", "spread_quat")
        for v in (1e300, 1e-300)
    ],
)
def test_extreme_spreads_are_refused_by_name(saved, tmp_path, name, value):
    def edit(h):
        h["meta"]["scales"][name] = value

    _refused(_mutated(saved, tmp_path / "m.npz", header=edit), _field(name))


@pytest.mark.parametrize("name", ["speed_pos", "speed_quat"])
def test_huge_speeds_are_refused_by_name(saved, tmp_path, name):
    def edit(h):
        h["meta"]["scales"][name] = 1e300

    _refused(_mutated(saved, tmp_path / "m.npz", header=edit), _field(name))


def _far_step_ratio(m) -> np.ndarray:
    """``V' / V`` after one Euler step at ``dt`` from poses 2e6 .. 1e8 extents away."""
    ext = m.scales_.extent
    pos = m.attractor_pos_ + ext * np.array(
        [[2e6, 0, 0], [0, -3e6, 1e6], [5e7, 1e7, 0], [0, 0, 1e8]]
    )
    quat = np.tile(m.attractor_quat_, (len(pos), 1))
    lin, ang = m.predict(pos, quat)
    v0 = m.lyapunov_value(pos, quat)
    return m.lyapunov_value(*integrate_pose(pos, quat, lin, ang, m.scales_.dt)) / v0


def test_far_field_of_the_saved_model_decreases_v(saved):
    assert np.all(_far_step_ratio(CLFSE3DS.load(saved)) < 1.0)


def test_a_far_field_made_unstable_by_speed_pos_is_refused(saved, tmp_path):
    def edit(h):
        h["meta"]["scales"]["speed_pos"] = 1e12

    path = _mutated(saved, tmp_path / "m.npz", header=edit)
    try:
        loaded = CLFSE3DS.load(path)
    except ModelFileError as exc:
        assert "speed_pos" in str(exc)
        return
    ratio = _far_step_ratio(loaded)
    assert np.all(ratio < 1.0), f"V' / V = {ratio}"


def test_wide_h_without_a_wide_regression_must_be_zero(saved_bare, tmp_path):
    def edit(h):
        h["meta"]["scales"]["wide_h"] = 1.0

    _refused(
        _mutated(saved_bare, tmp_path / "m.npz", header=edit),
        r"header field 'scales\.wide_h' = 1 must be 0 without a wide regression",
    )


# ---------------------------------------------------------------- header: hyperparameters
def _param(key, value):
    def edit(h):
        h["meta"]["params"][key] = value

    return edit


def _sub_param(obj, key, value):
    def edit(h):
        h["meta"]["params"][obj][key] = value

    return edit


def _drop_param(key):
    def edit(h):
        del h["meta"]["params"][key]

    return edit


def _bad(name: str) -> str:
    """A message refusing the hyperparameter ``name`` (dotted for a parameter object's)."""
    return rf"header field 'params\.{re.escape(name)}' must be"


PARAMS = {
    "bandwidth -1": (_param("bandwidth", -1), _bad("bandwidth")),
    "bandwidth nan": (_param("bandwidth", float("nan")), _bad("bandwidth")),
    "bandwidth 'wide'": (_param("bandwidth", "wide"), _bad("bandwidth")),
    "orientation_scale 0": (_param("orientation_scale", 0), _bad("orientation_scale")),
    "convergence_horizon 0": (_param("convergence_horizon", 0), _bad("convergence_horizon")),
    "convergence_horizon 1e9": (_param("convergence_horizon", 1e9), _bad("convergence_horizon")),
    # valid, but shorter than the time the file's rates bound
    "convergence_horizon 1": (
        _param("convergence_horizon", 1.0),
        r"member 'rates' \(1/s\): they bound .*beyond the horizon",
    ),
    "max_samples 2.5": (_param("max_samples", 2.5), _bad("max_samples") + " an integer"),
    "max_samples 0": (_param("max_samples", 0), _bad("max_samples") + " an integer"),
    "smoothing_window -1": (_param("smoothing_window", -1), _bad("smoothing_window")),
    "align_attractor 'x'": (_param("align_attractor", "x"), _bad("align_attractor")),
    "random_state -1": (_param("random_state", -1), _bad("random_state")),
    "random_state 2.5": (_param("random_state", 2.5), _bad("random_state")),
    "certify 'yes'": (_param("certify", "yes"), _bad("certify") + " a boolean"),
    "unknown key": (_param("rate", 2.0), r"header field 'params' has an unexpected entry 'rate'"),
    "missing key": (_drop_param("bandwidth"), r"header field 'params\.bandwidth' is missing"),
    "prior unknown key": (
        _sub_param("prior", "rate", 1),
        r"header field 'params\.prior' has an unexpected entry 'rate'",
    ),
    "prior a string": (
        _param("prior", "se3lpvds"),
        r"header field 'params\.prior' must be a JSON object",
    ),
    "prior agreement_power -1": (
        _sub_param("prior", "agreement_power", -1),
        _bad("prior.agreement_power"),
    ),
    "prior max_wide_samples 2.5": (
        _sub_param("prior", "max_wide_samples", 2.5),
        _bad("prior.max_wide_samples"),
    ),
    "prior wide_bandwidth -1": (
        _sub_param("prior", "wide_bandwidth", -1),
        _bad("prior.wide_bandwidth"),
    ),
    # no wide regression declared, but its arrays in the file
    "prior wide_bandwidth None": (
        _sub_param("prior", "wide_bandwidth", None),
        r"unexpected member '(wide_samples|wide_values|spacing)' \(the header says there is none",
    ),
    "lyapunov n_terms -1": (_sub_param("lyapunov", "n_terms", -1), _bad("lyapunov.n_terms")),
    "lyapunov n_terms 2.5": (_sub_param("lyapunov", "n_terms", 2.5), _bad("lyapunov.n_terms")),
    # valid, but not the arrays' number of terms
    "lyapunov n_terms 2": (
        _sub_param("lyapunov", "n_terms", 2),
        r"member 'P_pos' has shape \(3, 3, 3\), expected shape \(n_terms, 3, 3\) = \(2, 3, 3\)",
    ),
    "lyapunov max_iter 0": (_sub_param("lyapunov", "max_iter", 0), _bad("lyapunov.max_iter")),
    "lyapunov unknown key": (
        _sub_param("lyapunov", "tol", 1),
        r"header field 'params\.lyapunov' has an unexpected entry 'tol'",
    ),
    "lyapunov a string": (
        _param("lyapunov", "wsaqf"),
        r"header field 'params\.lyapunov' must be a JSON object",
    ),
    "params a list": (
        lambda h: h["meta"].__setitem__("params", []),
        r"header field 'params' must be a JSON object",
    ),
    # what only the fit reads: the model stays the same
    "max_samples 10": (_param("max_samples", 10), HARMLESS),
    "smoothing_window 0.5": (_param("smoothing_window", 0.5), HARMLESS),
    "certify False": (_param("certify", False), HARMLESS),
    "convergence_horizon 100": (_param("convergence_horizon", 100.0), HARMLESS),
    # read into the kernel: another model, which load certifies again
    "prior agreement_power 2": (_sub_param("prior", "agreement_power", 2.0), HARMLESS),
}


@pytest.mark.parametrize("edit, expected", PARAMS.values(), ids=PARAMS.keys())
def test_every_hyperparameter_is_checked(saved, model, tmp_path, edit, expected, probe):
    loaded = _check(_mutated(saved, tmp_path / "m.npz", header=edit), expected, probe)
    if expected is HARMLESS:
        # the stated time comes from the file's rates, whatever the hyperparameters say
        assert loaded.guarantee_.n_steps == model.guarantee_.n_steps


def test_harmless_fit_only_parameters_leave_the_twist_unchanged(saved, model, tmp_path, probe):
    def edit(h):
        h["meta"]["params"].update(max_samples=10, smoothing_window=0.5, certify=False)

    loaded = _harmless(_mutated(saved, tmp_path / "m.npz", header=edit), probe)
    for a, b in zip(model.predict(*probe), loaded.predict(*probe), strict=True):
        assert np.array_equal(a, b)


def test_editing_random_state_changes_neither_the_certificate_poses_nor_the_model(
    saved, model, tmp_path, probe
):
    def edit(h):
        h["meta"]["params"]["random_state"] = 987654

    loaded = _harmless(_mutated(saved, tmp_path / "m.npz", header=edit), probe)
    assert loaded.random_state == 987654
    plain = CLFSE3DS.load(saved)
    assert loaded.certificate_ == plain.certificate_ == model.certificate_
    assert loaded.certificate_.n_states == plain.certificate_.n_states
    # the comparison can fail: other poses give other worst values
    other = check_clf_certificate(plain, random_state=1)
    assert (other.worst_rate, other.worst_step_ratio, other.min_value) != (
        plain.certificate_.worst_rate,
        plain.certificate_.worst_step_ratio,
        plain.certificate_.min_value,
    )


# ---------------------------------------------------------------- header: the other fields
def _meta(key, value):
    def edit(h):
        h["meta"][key] = value

    return edit


def _drop_meta(key):
    def edit(h):
        del h["meta"][key]

    return edit


def _n_params(delta):
    def edit(h):
        h["meta"]["n_params"] += delta

    return edit


META = {
    "pos_unit furlong": (
        _meta("pos_unit", "furlong"),
        r"header field 'pos_unit' must be one of \['cm', 'm', 'mm'\], got 'furlong'",
    ),
    "pos_unit missing": (_drop_meta("pos_unit"), r"header field 'pos_unit' is missing"),
    "pos_unit 1": (_meta("pos_unit", 1), r"header field 'pos_unit' must be one of"),
    "frame ''": (_meta("frame", ""), r"header field 'frame' must be a string .*, got ''"),
    "frame 3": (_meta("frame", 3), r"header field 'frame' must be a string"),
    "frame missing": (_drop_meta("frame"), r"header field 'frame' is missing"),
    "n_params -5": (
        _meta("n_params", -5),
        r"header field 'n_params' must be an integer >= 0, got -5",
    ),
    "n_params 2.5": (_meta("n_params", 2.5), r"header field 'n_params' must be an integer >= 0"),
    "n_params '10'": (_meta("n_params", "10"), r"header field 'n_params' must be an integer >= 0"),
    "n_params nan": (
        _meta("n_params", float("nan")),
        r"header field 'n_params' must be an integer >= 0, got nan",
    ),
    "n_params true": (_meta("n_params", True), r"header field 'n_params' must be an integer >= 0"),
    "n_params missing": (_drop_meta("n_params"), r"header field 'n_params' is missing"),
    "n_params + 1": (
        _n_params(1),
        r"header field 'n_params' = \d+ must be the model's count \(\d+\)",
    ),
    "n_params - 1": (
        _n_params(-1),
        r"header field 'n_params' = \d+ must be the model's count \(\d+\)",
    ),
    "n_params 1e300": (
        _meta("n_params", 1e300),
        r"header field 'n_params' = [\d.]+ must be the model's count \(\d+\)",
    ),
    "scales a list": (_meta("scales", [1.0]), r"header field 'scales' must be a JSON object"),
    "scales missing": (_drop_meta("scales"), r"header field 'scales' is missing"),
}


@pytest.mark.parametrize("edit, expected", META.values(), ids=META.keys())
def test_every_header_field_is_checked(saved, tmp_path, edit, expected, probe):
    _check(_mutated(saved, tmp_path / "m.npz", header=edit), expected, probe)


def test_n_params_as_an_integral_float_is_accepted(saved, model, tmp_path, probe):
    def edit(h):
        h["meta"]["n_params"] = float(h["meta"]["n_params"])

    assert _harmless(_mutated(saved, tmp_path / "m.npz", header=edit), probe).n_params_ == (
        model.n_params_
    )


def _objective(edit_entries):
    def edit(h):
        edit_entries(h["meta"]["lyapunov_objective"])

    return edit


OBJECTIVE_ENTRIES = {
    "missing pos": (
        _objective(lambda o: o.pop("pos")),
        r"header field 'lyapunov_objective\.pos' is missing",
    ),
    "extra entry": (
        _objective(lambda o: o.__setitem__("x", 0.0)),
        r"header field 'lyapunov_objective' has an unexpected entry 'x'",
    ),
    "a list": (
        _meta("lyapunov_objective", [0.0, 0.0]),
        r"header field 'lyapunov_objective' must be a JSON object",
    ),
    "missing": (_drop_meta("lyapunov_objective"), r"header field 'lyapunov_objective' is missing"),
    "pos 0.5": (_objective(lambda o: o.__setitem__("pos", 0.5)), HARMLESS),
}


@pytest.mark.parametrize("edit, expected", OBJECTIVE_ENTRIES.values(), ids=OBJECTIVE_ENTRIES.keys())
def test_lyapunov_objective_entries_are_checked(saved, tmp_path, edit, expected, probe):
    _check(_mutated(saved, tmp_path / "m.npz", header=edit), expected, probe)


@pytest.mark.parametrize(
    "key, value", [("pos", 2.0), ("quat", -2.0), ("pos", float("nan")), ("quat", "x")]
)
def test_lyapunov_objective_values_are_refused_by_name(saved, tmp_path, key, value):
    def edit(h):
        h["meta"]["lyapunov_objective"][key] = value

    _refused(_mutated(saved, tmp_path / "m.npz", header=edit), rf"lyapunov_objective\W+{key}\b")


# ---------------------------------------------------------------- versions and the prior
@pytest.mark.parametrize("version", [1, 2, 3])
def test_first_clfse3ds_versions_are_refused_with_a_message_to_refit(saved, tmp_path, version):
    def edit(h):
        h["version"] = version

    pattern = rf"a version {version} CLFSE3DS file .*refit the model"
    _refused(_mutated(saved, tmp_path / "m.npz", header=edit), pattern)

    # whatever the file holds: refused before its members are read
    def old_layout(a):
        a.clear()
        a["params"] = np.arange(17.0)

    path = _mutated(saved, tmp_path / "old.npz", header=edit, arrays=old_layout)
    _refused(path, pattern)


@pytest.mark.parametrize("version", [0, 5, "4", True, None])
def test_unknown_versions_are_refused(saved, tmp_path, version):
    def edit(h):
        h["version"] = version

    _refused(_mutated(saved, tmp_path / "m.npz", header=edit), r"file version .* is not supported")


def _drop_prior_arrays(a):
    for k in [k for k in a if k.startswith("prior_")]:
        del a[k]


def test_a_prior_without_its_arrays_or_header_is_refused(saved, tmp_path):
    # the header of the prior flow but none of its arrays
    _refused(_mutated(saved, tmp_path / "a.npz", arrays=_drop_prior_arrays), r"missing array")
    # one of them missing
    _refused(
        _mutated(saved, tmp_path / "b.npz", arrays=lambda a: a.pop("prior_A_pos")),
        r"missing array 'prior_A_pos'",
    )
    # its arrays but no header
    _refused(
        _mutated(saved, tmp_path / "c.npz", header=_meta("prior", None)),
        r"header field 'prior' is null \(the header says the file has this model\)",
    )
    _refused(
        _mutated(saved, tmp_path / "d.npz", header=_meta("prior", [])),
        r"header field 'prior' must be a JSON object",
    )
    _refused(
        _mutated(saved, tmp_path / "e.npz", header=_drop_meta("prior")),
        r"header field 'prior' is missing \(the header says the file has this model\)",
    )


def _add(members: dict):
    return lambda a: a.update(members)


def test_a_model_without_a_prior_refuses_a_prior_header_or_arrays(saved, saved_bare, tmp_path):
    header, arrays = _members(saved)
    prior_arrays = {k: v for k, v in arrays.items() if k.startswith("prior_")}
    pattern = (
        r"unexpected (header field 'prior'|member 'prior_\w+') \(the header says there is none"
    )
    with_header = _meta("prior", header["meta"]["prior"])
    _refused(_mutated(saved_bare, tmp_path / "a.npz", header=with_header), pattern)
    _refused(_mutated(saved_bare, tmp_path / "b.npz", arrays=_add(prior_arrays)), pattern)
    one = _add({"prior_weights": arrays["prior_weights"]})
    _refused(_mutated(saved_bare, tmp_path / "c.npz", arrays=one), pattern)


def test_a_prior_declared_in_a_model_saved_without_one_is_refused(saved_bare, tmp_path):
    def edit(h):
        h["meta"]["params"]["prior"] = SE3LPVDSPrior(wide_bandwidth=None).get_params()

    _refused(
        _mutated(saved_bare, tmp_path / "m.npz", header=edit),
        r"header field 'prior' is null \(the header says the file has this model\)",
    )


# ---------------------------------------------------------------- arrays
def _scale(factor):
    return lambda x: x * factor


def _one(value):
    def f(x):
        x = x.astype(np.float64)
        x.reshape(-1)[x.size // 2] = value
        return x

    return f


def _longer(x):
    return np.concatenate([x, x[..., :1]], axis=-1)


#: ``x 1e300`` where the message is not that of a value outside the member's range.
HUGE_ARRAY = {
    "attractor_quat": r"member 'attractor_quat' must hold unit quaternions",
    "rates": r"member 'rates' \(1/s\): expected rates in \(0, ",
    "prior_attractor_quat": r"member 'prior_attractor_quat' must hold unit quaternions",
    "prior_means_quat": r"member 'prior_means_quat' must hold unit quaternions",
}


ARRAY_MEMBERS = (
    "attractor_pos", "attractor_quat", "samples", "targets", "pos_bounds", "wide_samples",
    "wide_values", "spacing", "rates", "P0_pos", "P_pos", "mu_pos", "P0_quat", "P_quat", "mu_quat",
    "prior_weights", "prior_covariances", "prior_attractor_pos", "prior_attractor_quat",
    "prior_pos_bounds", "prior_means_pos", "prior_A_pos", "prior_P_pos", "prior_means_quat",
    "prior_A_quat", "prior_P_quat",
)  # fmt: skip


def test_the_array_tests_cover_every_member(saved):
    assert sorted(_members(saved)[1]) == sorted(ARRAY_MEMBERS)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.parametrize("member", ARRAY_MEMBERS)
def test_every_array_is_checked(saved, tmp_path, member, probe):
    name = re.escape(member)

    def edit(f):
        return lambda a: a.__setitem__(member, f(a[member]))

    out_of_range = rf"member '{name}' holds \S+ at \[[\d, ]+\], expected a finite number in [\[(]"
    cases = {
        "x1e300": (_scale(1e300), HUGE_ARRAY.get(member, out_of_range)),
        "nan": (_one(np.nan), rf"member '{name}' holds nan at \[[\d, ]+\], expected a finite"),
        "inf": (_one(np.inf), rf"member '{name}' holds inf at \[[\d, ]+\], expected a finite"),
        "-inf": (_one(-np.inf), rf"member '{name}' holds -inf at \[[\d, ]+\], expected a fin"),
        "wrong shape": (_longer, rf"member '{name}' has shape \([\d, ]+\), expected shape"),
    }
    for key, (f, expected) in cases.items():
        path = _mutated(saved, tmp_path / f"{key}.npz", arrays=edit(f))
        try:
            _check(path, expected, probe)
        except (AssertionError, pytest.fail.Exception) as exc:
            raise AssertionError(f"{member} {key}: {exc}") from None
    _refused(
        _mutated(saved, tmp_path / "missing.npz", arrays=lambda a: a.pop(member)),
        rf"missing array '{name}'",
    )


@pytest.mark.parametrize("member", ARRAY_MEMBERS)
def test_a_scalar_in_place_of_an_array_is_refused(saved, tmp_path, member):
    def edit(a):
        a[member] = np.asarray(a[member].reshape(-1)[0])

    name = re.escape(member)
    _refused(_mutated(saved, tmp_path / "m.npz", arrays=edit), rf"member '{name}' has shape \(\)")


def test_far_values_of_the_attractor_position_are_refused(saved, model, tmp_path):
    # 1e10 times: beyond the bound of every position (1e9 demo units)
    def times(a):
        a["attractor_pos"] = a["attractor_pos"] * 1e10

    _refused(
        _mutated(saved, tmp_path / "a.npz", arrays=times),
        r"member 'attractor_pos' holds \S+ at \[0\], expected a finite number in \[-1e\+09, 1e\+",
    )

    # within that bound, but farther than 1e6 extents from the demos' box
    def far(a):
        a["attractor_pos"] = np.array([2e6 * model.scales_.extent, 0.0, 0.0])

    _refused(
        _mutated(saved, tmp_path / "b.npz", arrays=far),
        r"member 'pos_bounds' must be within 1e\+06 extents \(\S+\) of member 'attractor_pos'",
    )


def _set(member, f):
    def edit(a):
        a[member] = f(a[member].astype(np.float64).copy())

    return edit


def _at(index, value):
    def f(x):
        x[index] = value
        return x

    return f


def _add_at(index, delta):
    def f(x):
        x[index] += delta
        return x

    return f


_P0 = r"must be positive definite with eigenvalues >= 1e-06 and condition number at most 101"
_NOT_POSITIVE = r"holds \S+ at \[\d+\], expected a finite number > 0 in every element"

ARRAY_VALUES = {
    "P0_pos not positive definite": (_set("P0_pos", lambda x: -x), r"member 'P0_pos' " + _P0),
    "P0_quat singular": (
        _set("P0_quat", lambda x: np.diag([1.5, 1.5, 0.0])),
        r"member 'P0_quat' " + _P0,
    ),
    "P0_pos condition number 200": (
        _set("P0_pos", lambda x: np.diag([0.01, 1.0, 2.0])),
        r"member 'P0_pos' " + _P0 + r", got eigenvalues 0\.01\.\.2",
    ),
    "P0_pos not symmetric": (
        _set("P0_pos", _add_at((0, 1), 1e-3)),
        r"member 'P0_pos' must be a symmetric matrix",
    ),
    "P_pos[0] not PSD": (
        _set("P_pos", _at(0, -0.1 * np.eye(3))),
        r"member 'P_pos'\[0\] must be positive semidefinite",
    ),
    "P_quat[2] not PSD": (
        _set("P_quat", _at(2, np.diag([1.0, 1.0, -0.01]))),
        r"member 'P_quat'\[2\] must be positive semidefinite",
    ),
    "P_pos[1] beyond the factor bound": (
        _set("P_pos", _at(1, 40.0 * np.eye(3))),
        r"member 'P_pos'\[1\] must be positive semidefinite with eigenvalues at most 36",
    ),
    "P_quat[1] not symmetric": (
        _set("P_quat", _add_at((1, 0, 2), 1e-3)),
        r"member 'P_quat'\[1\] must be a symmetric matrix",
    ),
    "attractor_quat not unit": (
        _set("attractor_quat", lambda x: 1.001 * x),
        r"member 'attractor_quat' must hold unit quaternions",
    ),
    "attractor_quat zero": (
        _set("attractor_quat", lambda x: 0 * x),
        r"member 'attractor_quat' must hold unit quaternions",
    ),
    "rates x 1e-3": (
        _set("rates", lambda x: 1e-3 * x),
        r"member 'rates' \(1/s\): they bound .*beyond the horizon",
    ),
    "rates one negative": (_set("rates", _at(5, -1e-3)), r"member 'rates' " + _NOT_POSITIVE),
    "rates one zero": (_set("rates", _at(0, 0.0)), r"member 'rates' " + _NOT_POSITIVE),
    "rates all negative": (_set("rates", lambda x: -x), r"member 'rates' " + _NOT_POSITIVE),
    "rates one vanishing": (
        _set("rates", _at(0, 5e-324)),
        r"member 'rates' \(1/s\): they bound no finite time",
    ),
    "rates beyond the step bound": (
        _set("rates", _at(31, 11.0 / 0.05)),
        r"member 'rates' \(1/s\): expected rates in \(0, ",
    ),
    "pos_bounds inverted": (
        _set("pos_bounds", lambda x: x[::-1]),
        r"member 'pos_bounds' must hold the lower corner first",
    ),
    "pos_bounds widened": (
        _set("pos_bounds", _add_at((1, 0), 1.0)),
        r"header field 'scales\.extent' = \S+ must be the diagonal of member 'pos_bounds'",
    ),
    "samples orientation beyond w pi / 2": (
        _set("samples", lambda x: np.concatenate([x[:, :3], 10 * x[:, 3:]], axis=1)),
        r"member 'samples' must hold orientation coordinates \(columns 3-5\) within w pi / 2",
    ),
    "spacing negative": (
        _set("spacing", _at(3, -0.5)),
        r"member 'spacing' must hold distances >= 0 or -1",
    ),
    "spacing -2": (
        _set("spacing", _at(0, -2.0)),
        r"member 'spacing' holds -2\.0 at \[0\], expected a finite number in \[-1, ",
    ),
    "wide_values negative squared norm (pos)": (
        _set("wide_values", _at((7, 6), -1.0)),
        r"member 'wide_values' must hold squared norms >= 0 in columns 6, 7",
    ),
    "wide_values negative squared norm (quat)": (
        _set("wide_values", _at((0, 7), -1e-300)),
        r"member 'wide_values' must hold squared norms >= 0 in columns 6, 7",
    ),
    "samples none": (
        lambda a: a.update(samples=np.zeros((0, 6)), targets=np.zeros((0, 6))),
        r"member 'samples' has shape \(0, 6\): dimension m = 0 is not an integer in \[1, ",
    ),
    # harmless: -1 is the file's code for "no sample of another demo" (+inf)
    "spacing -1": (_set("spacing", _at(3, -1.0)), HARMLESS),
}


@pytest.mark.parametrize("edit, expected", ARRAY_VALUES.values(), ids=ARRAY_VALUES.keys())
def test_array_values_are_checked(saved, tmp_path, edit, expected, probe):
    _check(_mutated(saved, tmp_path / "m.npz", arrays=edit), expected, probe)


def test_the_other_cover_of_the_attractor_is_the_same_model(saved, model, tmp_path, probe):
    path = _mutated(saved, tmp_path / "m.npz", arrays=_set("attractor_quat", np.negative))
    loaded = _harmless(path, probe)
    for a, b in zip(model.predict(*probe), loaded.predict(*probe), strict=True):
        assert np.array_equal(a, b)
    assert loaded.certificate_ == model.certificate_


def test_a_file_of_another_kind_is_refused(saved, tmp_path):
    def edit(h):
        h["kind"] = "SE3LPVDS"

    _refused(_mutated(saved, tmp_path / "m.npz", header=edit), r"holds a 'SE3LPVDS' model")
