"""The weak-limit sticky HDP-HMM (train/labels/hdphmm.py): tests that a wrong sampler fails."""
import itertools

import numpy as np
import pytest

from train.labels import hdphmm as H
from train.labels import scripted as S


generate = S.regime_sequence
agreement = S.relabelled_agreement


def n_segments(z):
    return 1 + int(np.sum(z[1:] != z[:-1]))


def random_model(L, rng):
    A = rng.dirichlet(np.ones(L), size=L)
    pi0 = rng.dirichlet(np.ones(L))
    mu = rng.normal(0, 1, L)
    var = rng.uniform(0.3, 1.5, L)
    return A, pi0, mu, var


def brute_force(y, starts, A, pi0, mu, var):
    """(log p(y), {z: p(z | y)}) by enumerating every state sequence."""
    L = len(pi0)
    ll = H.gaussian_loglik(y, mu, var)
    joint = {}
    for z in itertools.product(range(L), repeat=len(y)):
        lp = 0.0
        for t, k in enumerate(z):
            lp += np.log(pi0[k]) if starts[t] else np.log(A[z[t - 1], k])
            lp += ll[t, k]
        joint[z] = lp
    vals = np.array(list(joint.values()))
    logz = np.logaddexp.reduce(vals)
    return logz, {z: np.exp(v - logz) for z, v in joint.items()}


@pytest.mark.parametrize("lengths", [(5,), (2, 3), (1, 2, 2)])
def test_forward_normaliser_equals_enumeration(lengths):
    rng = np.random.default_rng(sum(lengths) * 7 + len(lengths))
    A, pi0, mu, var = random_model(3, rng)
    y = rng.normal(0, 1.5, sum(lengths))
    starts = np.zeros(len(y), dtype=bool)
    starts[np.cumsum((0,) + lengths[:-1])] = True
    _, logz = H.forward(H.gaussian_loglik(y, mu, var), A, pi0, starts)
    exact, _ = brute_force(y, starts, A, pi0, mu, var)
    assert logz == pytest.approx(exact, abs=1e-9)


def test_forward_survives_far_outliers():
    # likelihoods that underflow exp() without the per-row scaling
    rng = np.random.default_rng(3)
    A, pi0, mu, var = random_model(3, rng)
    y = np.array([0.0, 60.0, -45.0, 0.5])
    starts = np.array([True, False, False, False])
    _, logz = H.forward(H.gaussian_loglik(y, mu, var), A, pi0, starts)
    exact, _ = brute_force(y, starts, A, pi0, mu, var)
    assert np.isfinite(logz) and logz == pytest.approx(exact, rel=1e-9)


def test_backward_sampling_draws_the_exact_posterior():
    rng = np.random.default_rng(11)
    A, pi0, mu, var = random_model(2, rng)
    y = np.array([-0.4, 0.9, 0.2, 1.4])
    starts = np.array([True, False, True, False])  # two sequences
    exact_logz, post = brute_force(y, starts, A, pi0, mu, var)
    alpha, _ = H.forward(H.gaussian_loglik(y, mu, var), A, pi0, starts)
    n = 20000
    counts = {}
    for _ in range(n):
        z = tuple(H.backward_sample(alpha, A, starts, rng))
        counts[z] = counts.get(z, 0) + 1
    tv = 0.5 * sum(abs(counts.get(z, 0) / n - p) for z, p in post.items())
    assert tv < 0.02, f"total variation {tv:.3f} between FFBS draws and the exact posterior"


def test_backward_sampling_follows_the_transitions_forward_not_backward():
    """A cyclic, strongly one-way chain (0 -> 1 -> 2 -> 0): a sampler that read A[k, :] for
    A[:, k] is 0.88 away in total variation here (0.01 in the test above, under its bound)."""
    A = np.array([[0.1, 0.8, 0.1], [0.1, 0.1, 0.8], [0.8, 0.1, 0.1]])
    pi0, mu, var = np.array([0.5, 0.3, 0.2]), np.array([-1.0, 0.0, 1.0]), np.ones(3)
    y = np.array([-0.5, 0.3, 0.8, -0.2, 0.1])
    starts = np.array([True, False, False, False, False])
    _, post = brute_force(y, starts, A, pi0, mu, var)
    alpha, _ = H.forward(H.gaussian_loglik(y, mu, var), A, pi0, starts)
    rng = np.random.default_rng(0)
    n, counts = 20000, {}
    for _ in range(n):
        z = tuple(H.backward_sample(alpha, A, starts, rng))
        counts[z] = counts.get(z, 0) + 1
    tv = 0.5 * sum(abs(counts.get(z, 0) / n - p) for z, p in post.items())
    assert tv < 0.04, f"total variation {tv:.3f} between FFBS draws and the exact posterior"


def test_viterbi_is_the_most_probable_sequence():
    rng = np.random.default_rng(5)
    for _ in range(5):
        A, pi0, mu, var = random_model(3, rng)
        y = rng.normal(0, 1.5, 5)
        starts = np.array([True, False, False, True, False])
        _, post = brute_force(y, starts, A, pi0, mu, var)
        best = max(post, key=post.get)
        assert tuple(H.viterbi(H.gaussian_loglik(y, mu, var), A, pi0, starts)) == best


def test_table_counts_have_the_crp_expectation():
    rng = np.random.default_rng(0)
    beta = np.array([0.5, 0.3, 0.2])
    n = np.array([[40, 3, 0], [5, 60, 2], [0, 0, 1]])
    alpha, kappa = 2.0, 10.0
    draws = np.mean([H.sample_tables(n, alpha, beta, kappa, rng) for _ in range(4000)], axis=0)
    conc = alpha * beta[None, :] + kappa * np.eye(3)
    expected = np.array([[sum(c / (i + c) for i in range(m)) for m, c in zip(nr, cr)] for nr, cr in zip(n, conc)])
    assert np.allclose(draws, expected, atol=0.08)
    assert np.all(H.sample_tables(n, alpha, beta, kappa, rng) <= n)


@pytest.mark.parametrize("means,sd,seed", [((-1.0, 0.0, 1.0), 0.3, 0), ((-2.0, -1.0, 0.0, 1.0, 2.0), 0.25, 1)])
def test_recovers_known_segmentations(means, sd, seed):
    y, z = generate(means, sd, 2500, np.random.default_rng(100 + seed))
    cfg = H.HMMConfig(L=10, sweeps=120, burn_in=80)
    res = H.fit([y], cfg, H.NIX2Prior.from_data(y, 0.02), seed=seed)
    assert len(res.used_states()) == len(means)
    assert agreement(res.z[0], z, len(means)) >= 0.95
    assert np.allclose(np.sort(res.mu[np.unique(res.z[0])]), means, atol=0.1)


def test_recovery_across_several_sequences():
    rng = np.random.default_rng(7)
    seqs, truth = zip(*[generate((-1.0, 0.0, 1.0), 0.3, n, rng) for n in (600, 900, 300, 700)])
    res = H.fit(list(seqs), H.HMMConfig(L=8, sweeps=100, burn_in=60), H.NIX2Prior.from_data(np.concatenate(seqs), 0.02), seed=3)
    assert [len(z) for z in res.z] == [600, 900, 300, 700]
    assert agreement(np.concatenate(res.z), np.concatenate(truth), 3) >= 0.95


def test_more_stickiness_gives_fewer_longer_segments():
    # regimes that overlap: without stickiness the sampler flickers between them
    y, _ = generate((-0.6, 0.0, 0.6), 0.5, 2000, np.random.default_rng(21))
    prior = H.NIX2Prior.from_data(y, 0.02)
    segs = {}
    for kappa in (0.0, 200.0):
        res = H.fit([y], H.HMMConfig(L=8, kappa=kappa, sweeps=80, burn_in=50), prior, seed=2)
        segs[kappa] = n_segments(res.z[0])
    assert segs[200.0] < 0.5 * segs[0.0], segs
    assert 2000 / segs[200.0] > 40  # mean segment length


def test_used_states_do_not_grow_with_the_truncation():
    """Over seeds, not at one: about one seed in eight keeps a fourth state at L = 40 (a review
    found the single-seed version passing or failing with any change to the random stream)."""
    y, _ = generate((-1.0, 0.0, 1.0), 0.3, 2000, np.random.default_rng(31))
    prior = H.NIX2Prior.from_data(y, 0.02)
    for L in (5, 40):
        fits = [H.fit([y], H.HMMConfig(L=L, sweeps=100, burn_in=60), prior, seed=seed) for seed in range(4)]
        used = [len(r.used_states()) for r in fits]
        assert used.count(3) >= 3 and max(used) <= 4, (L, used)
        assert max(r.n_sampled_states for r in fits) <= 5, L  # before merging duplicates


def test_duplicate_states_are_merged_and_distinct_ones_kept():
    rng = np.random.default_rng(0)
    y = np.concatenate([rng.normal(0, 0.3, 300), rng.normal(0, 0.3, 300), rng.normal(2, 0.3, 300)])
    z = np.repeat([0, 1, 2], 300)  # states 0 and 1 hold the same distribution
    prior = H.NIX2Prior.from_data(y, 0.02)
    merged = H.merge_indistinguishable(y, z, prior)
    assert len(np.unique(merged)) == 2
    assert len(np.unique(merged[:600])) == 1 and merged[0] != merged[-1]
    # a split by noise level alone (same mean) is still one state
    y2 = np.concatenate([rng.normal(0, 0.1, 300), rng.normal(0, 0.5, 300)])
    assert len(np.unique(H.merge_indistinguishable(y2, np.repeat([0, 1], 300), prior))) == 1


def test_seeded_and_resampled_concentrations():
    y, z = generate((-1.0, 0.0, 1.0), 0.3, 1500, np.random.default_rng(41))
    cfg = H.HMMConfig(L=8, sweeps=80, burn_in=50, resample_concentrations=True)
    a = H.fit([y], cfg, seed=9)
    b = H.fit([y], cfg, seed=9)
    assert np.array_equal(a.z[0], b.z[0]) and np.array_equal(a.loglik, b.loglik)
    assert agreement(a.z[0], z, 3) >= 0.95
    alpha, kappa, gamma = np.array(a.concentrations).T
    assert np.all(np.isfinite(alpha)) and np.all(alpha > 0) and np.all(kappa > 0) and np.all(gamma > 0)
    assert not np.allclose(kappa, kappa[0])  # they move
    c = H.fit([y], cfg, seed=10)
    assert not np.array_equal(a.loglik, c.loglik)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="NaN"):
        H.fit([np.array([0.0, np.nan, 1.0])])
    with pytest.raises(ValueError, match="non-empty"):
        H.fit([np.array([])])
    with pytest.raises(ValueError, match="burn_in"):
        H.fit([np.zeros(10)], H.HMMConfig(sweeps=5, burn_in=5))
    with pytest.raises(ValueError, match="truncation"):
        H.fit([np.zeros(10)], H.HMMConfig(L=0))


def test_tiny_and_constant_sequences():
    res = H.fit([np.array([0.1]), np.array([0.2, 0.2])], H.HMMConfig(L=4, sweeps=10, burn_in=5))
    assert [len(z) for z in res.z] == [1, 2]
    res = H.fit([np.zeros(50)], H.HMMConfig(L=4, sweeps=10, burn_in=5))
    assert len(res.used_states()) == 1


# --- the hierarchical step against exact posteriors (a review's mutants pass the tests above) --
gammaln = np.vectorize(__import__("math").lgamma, otypes=[float])


def _exact_beta0_mean(n, n0, alpha, gamma, kappa):
    """E[beta_0 | z] for L = 2 by quadrature of p(beta | z), the rows and pi0 integrated out:
    prod_j Gamma(a b_k + k d_jk + n_jk) / Gamma(a b_k + k d_jk), times pi0's restaurant."""
    b = np.linspace(1e-6, 1 - 1e-6, 100001)
    beta = np.stack([b, 1 - b], 1)
    lp = (gamma / 2 - 1) * (np.log(b) + np.log(1 - b))
    for j in range(2):
        for k in range(2):
            c = alpha * beta[:, k] + kappa * (j == k)
            lp += gammaln(c + n[j, k]) - gammaln(c)
    for k in range(2):
        lp += gammaln(alpha * beta[:, k] + n0[k]) - gammaln(alpha * beta[:, k])
    w = np.exp(lp - lp.max())
    return float((w * b).sum() / w.sum())


@pytest.mark.parametrize("n0", [(40, 0), (0, 0)])
def test_beta_given_the_states_is_the_exact_posterior(n0):
    """The table counts, the sticky override and beta's draw, iterated with z fixed, must have
    p(beta | z) as their law. With many sequences (n0 = 40 first states) the first states'
    tables count too (without them: 0.58 against the exact 0.79); without first states the
    override decides (flipped: 0.76, left out: 0.78, against 0.58)."""
    n, n0 = np.array([[30, 4], [3, 2]]), np.array(n0)
    alpha, gamma, kappa = 1.0, 1.0, 5.0
    rng = np.random.default_rng(0)
    beta, draws = np.full(2, 0.5), []
    for _ in range(30000):
        beta = H.sample_beta(n, n0, alpha, kappa, gamma, beta, rng)[0]
        draws.append(beta[0])
    assert np.mean(draws[1000:]) == pytest.approx(_exact_beta0_mean(n, n0, alpha, gamma, kappa), abs=0.01)


def test_gamma_given_the_tables_is_the_exact_posterior():
    """The weak-limit gamma | tables (beta ~ Dir(gamma/L)), not the infinite-L formula, which
    targets 1.08 where the exact mean is 1.55."""
    L = 10
    col = np.array([20, 5, 2, 0, 0, 0, 0, 0, 0, 0])
    mbar = np.diag(col)            # only its column sums matter to gamma
    n = np.zeros((L, L), dtype=int)
    cfg = H.HMMConfig(L=L)
    g0, h0 = cfg.gamma_prior
    grid = np.linspace(1e-4, 40, 100001)
    lp = ((g0 - 1) * np.log(grid) - h0 * grid + gammaln(grid) - gammaln(grid + col.sum())
          + (gammaln(grid[:, None] / L + col) - gammaln(grid[:, None] / L)).sum(axis=1))
    w = np.exp(lp - lp.max())
    exact = float((w * grid).sum() / w.sum())
    rng = np.random.default_rng(1)
    gamma, draws = 1.0, []
    for _ in range(20000):
        gamma = H._resample_concentrations(n, n, mbar, np.zeros(L, int), 1.0, 1.0, gamma, cfg, rng)[2]
        draws.append(gamma)
    assert np.mean(draws[500:]) == pytest.approx(exact, rel=0.04), exact


def _prior_used_states(n_seq, length, L, alpha, gamma, kappa, draws, rng):
    """Mean number of distinct states in n_seq sequences drawn from the weak-limit prior."""
    used = []
    for _ in range(draws):
        beta = rng.dirichlet(np.full(L, gamma / L))
        cA = np.cumsum([rng.dirichlet(alpha * beta + kappa * np.eye(L)[j] + 1e-12) for j in range(L)], axis=1)
        c0 = np.cumsum(rng.dirichlet(alpha * beta + 1e-12))
        k = np.minimum((c0[None, :] < rng.random((n_seq, 1)) * c0[-1]).sum(axis=1), L - 1)   # (n_seq,) first states
        seen = [k]
        for _ in range(length - 1):   # every sequence one step on at once
            row = cA[k]
            k = np.minimum((row < rng.random((n_seq, 1)) * row[:, -1:]).sum(axis=1), L - 1)
            seen.append(k)
        used.append(len(np.unique(np.concatenate(seen))))
    return float(np.mean(used))


def test_the_sampler_without_data_draws_the_prior(monkeypatch):
    """Geweke's check: with every observation uninformative (log-likelihood 0) the chain's law is
    the prior, so its mean number of used states must be the prior's. 30 short sequences make
    the first states matter (3.5 used states when their tables were left out of beta, 2.6 in
    the prior)."""
    monkeypatch.setattr(H, "gaussian_loglik", lambda y, mu, var: np.zeros((len(y), len(mu))))
    L, alpha, gamma, kappa = 10, 1.0, 1.0, 2.0
    rng = np.random.default_rng(5)
    seqs = [rng.normal(size=5) for _ in range(30)]
    used = []
    H.fit(seqs, H.HMMConfig(L=L, alpha=alpha, gamma=gamma, kappa=kappa, sweeps=4000, burn_in=1, merge=False),
          seed=0, progress=lambda sweep, total, ll, n_used: used.append(n_used))
    prior = _prior_used_states(30, 5, L, alpha, gamma, kappa, 3000, np.random.default_rng(6))
    assert np.mean(used[200:]) == pytest.approx(prior, abs=0.3), prior


def test_the_concentrations_without_data_draw_their_priors(monkeypatch):
    """Geweke again, with the concentrations resampled under lopsided priors: each chain mean
    must be its prior's mean (a review's mutants: the rho update's Beta parameters swapped, the
    (alpha+kappa) update without its -sum(s) term, tables that ignore kappa)."""
    monkeypatch.setattr(H, "gaussian_loglik", lambda y, mu, var: np.zeros((len(y), len(mu))))
    rng = np.random.default_rng(7)
    seqs = [rng.normal(size=20) for _ in range(10)]
    cfg = H.HMMConfig(L=10, sweeps=6000, burn_in=1, merge=False, resample_concentrations=True,
                      alpha_kappa_prior=(6.0, 2.0), rho_prior=(2.0, 6.0), gamma_prior=(4.0, 4.0))
    res = H.fit(seqs, cfg, seed=1)
    alpha, kappa, gamma = np.array(res.concentrations[300:]).T
    assert np.mean(alpha + kappa) == pytest.approx(3.0, abs=0.35)
    assert np.mean(kappa / (alpha + kappa)) == pytest.approx(0.25, abs=0.06)
    assert np.mean(gamma) == pytest.approx(1.0, abs=0.15)
