import numpy as np
import pytest
from hmmlearn.hmm import GaussianHMM

from hsmm import HSMM, HSMMError, features_to_pose, pose_to_features, unwrap_heading
from hsmm.em import _pad, decode, emission_log_likelihood, forward_backward, init_params
from hsmm.forward import forward_variable
from hsmm.model import forward_variables, references

DUR = np.array([20.0, 30.0, 25.0, 15.0])


@pytest.fixture(scope="module")
def truth() -> HSMM:
    """A known left-to-right HSMM in 2-D; the last state is terminal."""
    return HSMM.from_params(
        means=np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 3.0], [12.0, 8.0]]),
        covariances=np.array(
            [np.diag([0.4, 0.2]), np.eye(2) * 0.3, [[0.3, 0.1], [0.1, 0.3]], np.eye(2) * 0.2]
        ),
        transmat=np.eye(4, k=1),
        startprob=np.eye(4)[0],
        duration_means=DUR,
        duration_stds=np.array([2.0, 3.0, 2.0, 2.0]),
    )


@pytest.fixture(scope="module")
def demos(truth):
    return [truth.sample(random_state=seed)[0] for seed in range(6)]


@pytest.fixture(scope="module")
def model(demos):
    return HSMM(4).fit(demos)


@pytest.mark.parametrize("init", ["time", "kmeans"])
def test_recovers_known_hsmm(truth, demos, init):
    m = HSMM(4, init=init, random_state=0).fit(demos)
    assert m.converged_
    np.testing.assert_allclose(m.means_, truth.means_, atol=0.3)
    np.testing.assert_allclose(m.duration_means_, DUR, rtol=0.15)
    np.testing.assert_array_equal(m.transmat_, np.eye(4, k=1))  # order 0 -> 1 -> 2 -> 3
    np.testing.assert_array_equal(np.diag(m.transmat_), 0)
    assert m.transmat_[-1].sum() == 0  # terminal last state
    np.testing.assert_array_equal(m.startprob_, np.eye(4)[0])


def test_reproduction_time_share_and_forward_rows(model):
    n = int(DUR.sum())
    alpha = model.forward_variable(n)
    np.testing.assert_allclose(alpha.sum(axis=1), 1.0, atol=1e-12)
    share = np.bincount(model.state_sequence(n), minlength=4)
    np.testing.assert_allclose(share, model.duration_means_, rtol=0.15, atol=1.0)
    q = model.state_sequence(n)
    assert (np.diff(q) >= 0).all() and q[0] == 0 and q[-1] == 3
    means, covs = model.reference(n)
    np.testing.assert_array_equal(means, model.means_[q])
    np.testing.assert_array_equal(covs, model.covariances_[q])
    # beyond the demonstrations' length the terminal state is kept
    assert model.state_sequence(3 * n)[-1] == 3


def _naive_forward(initial, transmat, pmf, n_steps):
    """Textbook residual-duration recursion (shift the table one step at a time)."""
    a = initial.copy()
    terminal = transmat.sum(axis=1) == 0
    out = [a.sum(axis=1)]
    for _ in range(n_steps - 1):
        end = a[:, 0].copy()
        a = (
            np.concatenate([a[:, 1:], np.zeros((len(a), 1))], axis=1)
            + (transmat.T @ end)[:, None] * pmf
        )
        a[terminal, 0] += end[terminal]
        out.append(a.sum(axis=1))
    return np.array(out)


@pytest.mark.parametrize("chain", ["ergodic", "forward-only"])
def test_forward_variable_matches_naive_recursion_and_sampling(truth, chain):
    # an ergodic chain runs the recursion step by step, a left-to-right one (with skips)
    # state by state
    rng = np.random.default_rng(3)
    k, d = 5, 12
    trans = rng.random((k, k)) * (1 - np.eye(k))
    if chain == "forward-only":
        trans = np.triu(trans, 1)
        trans[-1] = 0.0
    rows = trans.sum(axis=1, keepdims=True)
    trans = np.divide(trans, rows, out=np.zeros_like(trans), where=rows > 0)
    trans[2] = 0.0  # one terminal state inside the chain
    pmf = rng.random((k, d))
    pmf /= pmf.sum(axis=1, keepdims=True)
    initial = rng.random((k, d))
    initial /= initial.sum()
    np.testing.assert_allclose(
        forward_variable(initial, trans, pmf, 60),
        _naive_forward(initial, trans, pmf, 60),
        atol=1e-13,
    )
    # Monte Carlo: the empirical state frequencies of sampled sequences match the forward variable
    seqs = np.array([truth.sample(100, random_state=s)[1] for s in range(400)])
    freq = np.stack([(seqs == i).mean(axis=0) for i in range(4)], axis=1)
    assert np.abs(freq - truth.forward_variable(100)).max() < 0.1


def test_soft_references_are_each_steps_mean_and_inverted_widened_covariance(model):
    # one precision per state, indexed by the state path: the same values as inverting
    # every step's covariance (plus min_std^2 on the diagonal)
    from mpc_stl.references import soft_references

    timings = [model, model.with_timing(duration_shifts=[0, -5, 12, 0], skip=[1])]
    for m, (means, precisions) in zip(
        timings, soft_references(timings, 90, None, 0.3), strict=True
    ):
        ref_means, ref_covs = m.reference(90)
        np.testing.assert_array_equal(means, ref_means)
        np.testing.assert_array_equal(precisions, np.linalg.inv(ref_covs + 0.09 * np.eye(2)))


def test_many_timings_reproduce_in_one_pass_as_each_alone(model, truth):
    """The planner's screening path: one model under many timings (duration supports of
    different lengths, a skipped state), with and without a start, in one recursion."""
    timings = [
        model,
        model.with_timing(duration_shifts=[30, 0, 0, 0]),
        model.with_timing(duration_shifts=[0, -5, 12, 0], skip=[1]),
        model.with_timing(duration_shifts=[0, 0, 0, 40]),
    ]
    assert len({m.duration_pmf().shape[1] for m in timings}) > 1  # padded to one length
    for start in (None, truth.means_[2]):
        batch = forward_variables(timings, 90, start)
        assert batch.shape == (len(timings), 90, model.n_states)
        for m, alone, (means, covs) in zip(
            timings, batch, references(timings, 90, start), strict=True
        ):
            np.testing.assert_allclose(alone, m.forward_variable(90, start), rtol=0, atol=1e-14)
            ref_means, ref_covs = m.reference(90, start)
            np.testing.assert_array_equal(means, ref_means)
            np.testing.assert_array_equal(covs, ref_covs)
    with pytest.raises(HSMMError, match="at least one"):
        forward_variables([], 10)
    with pytest.raises(HSMMError, match="n_steps"):
        forward_variables(timings, 0)
    other = HSMM(3, random_state=0).fit([np.random.default_rng(0).normal(size=(30, 2))])
    with pytest.raises(HSMMError, match="one number of states"):
        forward_variables([model, other], 10)


def test_conditioning_on_mid_path_observation(model, truth):
    for state in (1, 2):
        q = model.state_sequence(40, start=truth.means_[state])
        assert q[0] == state and q[-1] >= state
    # the remaining time in a state entered at an unknown time is shorter than a fresh visit
    fresh = np.sum(model.with_timing(skip=[0]).state_sequence(100) == 1)
    mid = np.sum(model.state_sequence(100, start=truth.means_[1]) == 1)
    assert mid < fresh


def test_with_timing_and_with_means_return_new_models(model):
    n = 120
    base = model.state_sequence(n)
    longer = model.with_timing(duration_shifts=[10, 0, 0, 0])
    assert np.sum(longer.state_sequence(n) == 0) >= np.sum(base == 0) + 8
    np.testing.assert_array_equal(model.state_sequence(n), base)  # original untouched
    clipped = model.with_timing(duration_shifts=[-1000, 0, 0, 0])
    assert clipped.duration_means_[0] == 1.0
    skipped = model.with_timing(skip=[1])
    q = skipped.state_sequence(n)
    assert 1 not in q and set(q) == {0, 2, 3}
    assert skipped.transmat_[0, 2] == 1.0 and skipped.skipped_[1]
    np.testing.assert_allclose(skipped.forward_variable(n)[:, 1], 0.0)
    both = skipped.with_timing(skip=np.array([True, False, False, False]))
    np.testing.assert_array_equal(both.startprob_, [0, 0, 1, 0])
    moved = model.with_means(model.means_ + np.array([0.0, 1.0]))
    np.testing.assert_allclose(moved.reference(n)[0][:, 1], model.reference(n)[0][:, 1] + 1.0)
    assert not model.means_.flags.writeable
    with pytest.raises(HSMMError, match="integers"):
        model.with_timing(duration_shifts=[0.5, 0, 0, 0])
    with pytest.raises(HSMMError, match="every state"):
        model.with_timing(skip=[0, 1, 2, 3])
    with pytest.raises(HSMMError, match="state indices"):
        model.with_timing(skip=[7])
    with pytest.raises(HSMMError, match="shape"):
        model.with_means(np.zeros((3, 2)))


def test_save_load_round_trip_and_bad_files(model, demos, tmp_path):
    path = model.with_timing(duration_shifts=[2, 0, -1, 0], skip=[2]).save(tmp_path / "m.npz")
    loaded = HSMM.load(path)
    original = model.with_timing(duration_shifts=[2, 0, -1, 0], skip=[2])
    for name in (
        "means_",
        "covariances_",
        "transmat_",
        "hmm_transmat_",
        "startprob_",
        "duration_means_",
        "duration_stds_",
        "skipped_",
    ):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(original, name))
    np.testing.assert_array_equal(loaded.state_sequence(90), original.state_sequence(90))
    assert loaded.score(demos) == pytest.approx(original.score(demos))
    (tmp_path / "junk.npz").write_text("not a model")
    with pytest.raises(HSMMError, match=r"junk\.npz"):
        HSMM.load(tmp_path / "junk.npz")
    with pytest.raises(HSMMError, match="no such file"):
        HSMM.load(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", means=np.zeros((2, 2)))
    with pytest.raises(HSMMError, match="format"):
        HSMM.load(tmp_path / "other.npz")
    with np.load(path) as data:
        bad = dict(data)
    bad["transmat"] = bad["transmat"] * 2
    np.savez(tmp_path / "bad.npz", **bad)
    with pytest.raises(HSMMError, match=r"bad.npz: invalid model: transmat row 0"):
        HSMM.load(tmp_path / "bad.npz")


def _hmmlearn(model: HSMM) -> GaussianHMM:
    ref = GaussianHMM(model.n_states, covariance_type="full", init_params="", params="")
    ref.startprob_ = np.array(model.startprob_)
    ref.transmat_ = np.array(model.hmm_transmat_)
    ref.means_ = np.array(model.means_)
    ref.covars_ = np.array(model.covariances_)
    return ref


@pytest.mark.parametrize("left_to_right", [True, False])
def test_hmm_part_matches_hmmlearn(demos, left_to_right):
    model = HSMM(4, left_to_right=left_to_right, init="kmeans", random_state=1).fit(demos)
    ref = _hmmlearn(model)
    lengths = [len(x) for x in demos]
    assert model.score(demos) == pytest.approx(ref.score(np.concatenate(demos), lengths), rel=1e-10)
    # posteriors and Viterbi paths of the padded batch agree per demo
    params = init_params(
        demos, 4, method="time", left_to_right=left_to_right, reg_covar=1e-6, random_state=None
    )
    ref = _hmmlearn(
        HSMM.from_params(
            params.means,
            params.covariances,
            np.eye(4, k=1),
            np.eye(4)[0],
            DUR,
            DUR / 10,
            hmm_transmat=params.transmat,
        )
    )
    ref.startprob_ = params.startprob
    for demo, path in zip(demos, decode(demos, params), strict=True):
        np.testing.assert_array_equal(path, ref.decode(demo)[1])
    data, mask = _pad(demos)
    _, gamma, _ = forward_backward(
        emission_log_likelihood(data, mask, params), params.startprob, params.transmat, mask
    )
    for i, demo in enumerate(demos):
        np.testing.assert_allclose(gamma[i, : len(demo)], ref.predict_proba(demo), atol=1e-8)


def test_em_increases_likelihood(demos):
    short = HSMM(4, n_iter=1).fit(demos)
    long = HSMM(4, n_iter=50).fit(demos)
    assert long.score(demos) > short.score(demos)


def test_features_round_trip_and_wrap():
    theta = np.array([3.1, -3.1, 0.0, 1.0])
    poses = np.column_stack([np.arange(4.0), np.ones(4), theta])
    f = pose_to_features(poses)
    np.testing.assert_allclose(f[:, 2:], np.column_stack([np.cos(theta), np.sin(theta)]))
    np.testing.assert_allclose(features_to_pose(f), poses)
    assert np.abs(np.diff(f[:2], axis=0)[0, 2:]).max() < 0.1  # no jump at +-pi
    assert np.abs(np.diff(unwrap_heading(poses)[:2, 2])) < 0.1
    with pytest.raises(HSMMError, match="3 columns"):
        pose_to_features(np.zeros((5, 2)))


def test_bad_input_errors():
    good = np.zeros((20, 2)) + np.arange(20)[:, None]
    with pytest.raises(HSMMError, match="no demonstrations"):
        HSMM(3).fit([])
    nan = good.copy()
    nan[5, 1] = np.nan
    with pytest.raises(HSMMError, match=r"demo 1 has non-finite values .* row 5"):
        HSMM(3).fit([good, nan])
    with pytest.raises(HSMMError, match="demo 1 has D=3 columns but demo 0 has D=2"):
        HSMM(3).fit([good, np.zeros((20, 3))])
    with pytest.raises(HSMMError, match="demo 0 has 2 samples, fewer than n_states=3"):
        HSMM(3).fit([good[:2], good])
    with pytest.raises(HSMMError, match="2-D"):
        HSMM(3).fit([np.arange(10.0)])
    for bad in (0, -1, 2.5, True):
        with pytest.raises(HSMMError, match="n_states"):
            HSMM(bad)
    with pytest.raises(HSMMError, match="init"):
        HSMM(3, init="random")
    with pytest.raises(HSMMError, match="not fitted"):
        HSMM(3).reference(10)
    model = HSMM(2).fit([good, good + 0.1])
    with pytest.raises(HSMMError, match="start must have shape"):
        model.reference(10, start=[1.0, 2.0, 3.0])
    with pytest.raises(HSMMError, match="n_steps"):
        model.forward_variable(0)
    assert issubclass(HSMMError, ValueError)


def test_duration_truncation_and_far_means():
    """The automatic truncation keeps all but ~3e-7 of each Gaussian duration (and no more
    than it needs); a mean far beyond the truncation still gives a valid distribution, all of
    its mass at the longest duration."""
    from scipy.stats import norm

    from hsmm.durations import auto_max_duration, duration_pmf

    means, stds = np.array([10.0, 40.0]), np.array([2.0, 3.0])
    d_max = auto_max_duration(means, stds)
    tail = norm.sf((d_max - means) / stds)
    assert tail.max() <= 3e-7 and norm.sf((d_max - 1 - means[1]) / stds[1]) > 1e-7
    pmf = duration_pmf(np.array([3.0, 1000.0]), np.array([1.0, 1.0]), 20)
    np.testing.assert_allclose(pmf.sum(axis=1), 1.0)
    assert pmf[1, -1] == 1.0 and pmf[0].argmax() == 2


def test_skipping_a_dead_end_makes_a_terminal_state():
    from hsmm.timing import bypass

    # 0 -> 1 (a terminal state) or 2; 2 -> 1: skipping 1 leaves 0 -> 2 and 2 with no exit
    trans = np.array([[0.0, 0.5, 0.5], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    new_trans, new_start = bypass(trans, np.array([1.0, 0.0, 0.0]), np.array([False, True, False]))
    np.testing.assert_array_equal(new_trans, [[0, 0, 1], [0, 0, 0], [0, 0, 0]])
    np.testing.assert_array_equal(new_start, [1, 0, 0])


def test_a_skipped_state_gets_no_mass_when_conditioning_on_it(truth):
    """Conditioning on an observation at a skipped state's mean puts the first step on the
    other states (the skipped one has probability 0 throughout)."""
    skipped = truth.with_timing(skip=[1])
    alpha = skipped.forward_variable(30, start=truth.means_[1])
    np.testing.assert_allclose(alpha[:, 1], 0.0)
    np.testing.assert_allclose(alpha.sum(axis=1), 1.0)


def test_messages_name_the_input(truth, tmp_path):
    def reason(call) -> str:
        with pytest.raises(HSMMError) as info:
            call()
        return str(info.value)

    assert reason(lambda: truth.with_timing(skip=[7])) == (
        "skip must be state indices in 0..3, got [7]"
    )
    assert reason(lambda: truth.with_timing(skip=[0.5])).startswith("skip must be state indices")
    assert reason(lambda: truth.with_means(np.zeros((3, 2)))) == (
        "means must have shape (4, 2), got (3, 2)"
    )
    assert reason(lambda: pose_to_features(np.zeros((5, 2)))) == (
        "xy_theta must have 3 columns, got shape (5, 2)"
    )
    assert reason(lambda: unwrap_heading(np.zeros((5, 4)))) == (
        "xy_theta must have 3 columns, got shape (5, 4)"
    )
    assert reason(lambda: features_to_pose(np.zeros(3))) == (
        "features must have 4 columns, got shape (3,)"
    )
    cyclic = HSMM.from_params(
        means=np.zeros((2, 1)),
        covariances=np.ones((2, 1, 1)),
        transmat=np.array([[0.0, 1.0], [1.0, 0.0]]),
        startprob=np.array([1.0, 0.0]),
        duration_means=np.array([3.0, 3.0]),
        duration_stds=np.array([1.0, 1.0]),
    )
    assert reason(lambda: cyclic.sample(random_state=0)) == (
        "sample: n_steps is required for a model without a terminal state"
    )
    np.save(tmp_path / "array.npy", np.zeros(3))
    assert reason(lambda: HSMM.load(tmp_path / "array.npy")).endswith(
        "not an HSMM .npz file (a single array, not an archive)"
    )
    assert repr(HSMM(3)) == "HSMM(n_states=3, left_to_right=True, init='time', not fitted)"
    assert repr(truth).endswith(", fitted)")


def test_single_poses_convert_too():
    np.testing.assert_allclose(
        pose_to_features([1.0, 2.0, np.pi / 2]), [1.0, 2.0, 0.0, 1.0], atol=1e-12
    )
    np.testing.assert_allclose(features_to_pose([1.0, 2.0, 0.0, 1.0]), [1.0, 2.0, np.pi / 2])


def test_from_params_builds_the_hmm_with_the_same_mean_durations(truth):
    """Without ``hmm_transmat`` the HMM part stays ``1 - 1/mu`` and leaves along the HSMM's
    transitions with the rest; a terminal state stays for good. A mean of 1 step is allowed."""
    stay = 1.0 - 1.0 / DUR
    expected = np.diag(stay) + np.eye(4, k=1) * (1.0 - stay)[:, None]
    expected[3] = [0.0, 0.0, 0.0, 1.0]
    np.testing.assert_allclose(truth.hmm_transmat_, expected)
    np.testing.assert_allclose(truth.precisions_, np.linalg.inv(truth.covariances_))
    params = {
        "means": np.zeros((2, 1)),
        "covariances": np.ones((2, 1, 1)),
        "transmat": np.array([[0.0, 1.0], [0.0, 0.0]]),
        "startprob": np.array([1.0, 0.0]),
        "duration_means": np.array([1.0, 4.0]),
        "duration_stds": np.array([1.0, 1.0]),
    }
    one_step = HSMM.from_params(**params)
    np.testing.assert_allclose(one_step.hmm_transmat_, [[0.0, 1.0], [0.0, 1.0]])
    assert HSMM.from_params(**params, max_duration=7).duration_pmf().shape == (2, 7)

    def reason(**changes) -> str:
        with pytest.raises(HSMMError) as info:
            HSMM.from_params(**(params | changes))
        return str(info.value)

    assert reason(startprob=np.array([0.5, 0.4])) == "startprob row 0 sums to 0.9, not 1"
    assert reason(hmm_transmat=np.eye(2) * 0.5) == "hmm_transmat row 0 sums to 0.5, not 1"
    assert reason(duration_means=np.array([0.5, 4.0])).startswith("duration_means must be >= 1")
    assert reason(covariances=np.array([[[1.0]], [[-1.0]]])) == (
        "covariance of state 1 is not positive definite (min eigenvalue -1)"
    )
    assert reason(skipped=np.array([True, False])).startswith("skip")
    # a skipped state that only the start distribution reaches
    terminal = {"transmat": np.zeros((2, 2)), "startprob": np.array([0.5, 0.5])}
    assert reason(**terminal, skipped=np.array([True, False])).startswith("skip")


def test_geometric_durations_of_hmm_self_transitions():
    """A stay probability ``a`` gives a geometric duration: mean ``1/(1-a)``, std
    ``sqrt(a)/(1-a)``; the cap bounds the mean."""
    from hsmm.durations import geometric_durations

    mean, std = geometric_durations(np.array([0.0, 0.9, 1.0]), cap=50.0)
    np.testing.assert_allclose(mean, [1.0, 10.0, 50.0])
    np.testing.assert_allclose(std, [0.0, np.sqrt(0.9) / 0.1, np.sqrt(0.98) * 50.0])


def test_viterbi_is_the_most_probable_path_by_enumeration():
    import itertools

    from hsmm.em import viterbi

    rng = np.random.default_rng(4)
    log_b = rng.normal(0.0, 2.0, (5, 3))
    start = np.array([0.5, 0.3, 0.2])
    trans = rng.dirichlet(np.ones(3), 3)

    def log_p(path) -> float:
        out = np.log(start[path[0]]) + log_b[0, path[0]]
        for t in range(1, len(path)):
            out += np.log(trans[path[t - 1], path[t]]) + log_b[t, path[t]]
        return out

    best = max(itertools.product(range(3), repeat=5), key=log_p)
    assert viterbi(log_b, start, trans).tolist() == list(best)


def test_posteriors_stay_finite_when_likelihoods_differ_by_thousands():
    """The forward-backward scaling is per time step: a step whose likelihoods are all
    ``e^-2000`` smaller still gives posteriors that sum to 1."""
    from hsmm.em import forward_backward

    log_b = np.log(np.array([[[0.9, 0.1], [0.5, 0.5], [0.2, 0.8]]]))
    log_b[0, 1] -= 2000.0
    _, post, _ = forward_backward(log_b, np.array([0.5, 0.5]), np.array([[0.8, 0.2], [0.3, 0.7]]))
    np.testing.assert_allclose(post.sum(axis=-1), 1.0)


def test_more_messages_name_the_input(truth):
    with pytest.raises(HSMMError) as info:
        HSMM(3).sample()
    assert str(info.value) == "this HSMM is not fitted yet: call fit(demos) or HSMM.from_params"
    with pytest.raises(HSMMError) as info:
        truth.score([np.zeros((10, 3))])
    assert str(info.value) == "demos have D=3, the model D=2"
    with pytest.raises(HSMMError) as info:
        HSMM(2).fit(5)
    assert str(info.value) == "demos must be a list of (T, D) arrays, got int"
    with pytest.raises(HSMMError, match=r"^demo 0 is not a numeric array"):
        HSMM(2).fit([[["a", "b"]] * 5])
