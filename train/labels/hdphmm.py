"""Weak-limit sticky HDP-HMM with 1-D Gaussian emissions (Fox et al. 2008), blocked Gibbs.

Model (truncation L):
    beta      ~ Dir(gamma/L, ..., gamma/L)
    pi_j      ~ Dir(alpha*beta + kappa*e_j)            (the sticky transition rows)
    pi_0      ~ Dir(alpha*beta)                        (first state of every sequence)
    mu_k, s2_k ~ Normal-inverse-chi^2(mu0, kappa0, nu0, sigmasq0)
    z_t | z_t-1 ~ pi_{z_t-1},   y_t ~ N(mu_{z_t}, s2_{z_t})

One sweep: forward-filtering backward-sampling of every sequence's states given the
parameters; table counts m_jk of the Chinese restaurant franchise with the sticky override
correction (Fox et al. 2008, app. A), and those of pi_0's restaurant (the first states); beta |
m-bar, m0; pi | beta, n; emissions | z; optionally the concentrations (alpha + kappa, rho =
kappa / (alpha + kappa), gamma) by auxiliary variables.
The result is the Viterbi sequence under the kept sample (after burn-in) with the highest
likelihood, which avoids the label-switching trouble of averaging assignments over sweeps.

Several sequences share the parameters: they are concatenated and `starts` marks where each
begins (there the state is drawn from pi_0 instead of a transition).  Everything is seeded
through one numpy Generator.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

TINY = 1e-300  # floor for probabilities, so a row of zeros never reaches a division


# --- emission prior -----------------------------------------------------------------------
@dataclass(frozen=True)
class NIX2Prior:
    """Normal-inverse-chi^2 prior: s2 ~ Scaled-Inv-chi2(nu0, sigmasq0), mu | s2 ~ N(mu0, s2/kappa0)."""

    mu0: float = 0.0
    kappa0: float = 0.01
    nu0: float = 3.0
    sigmasq0: float = 1.0

    @classmethod
    def from_data(cls, y, noise_fraction: float = 0.1, kappa0: float = 0.01, nu0: float = 3.0):
        """A weak prior in the data's own units: prior noise variance a fraction of var(y)."""
        y = np.asarray(y, dtype=float)
        var = float(np.var(y)) if len(y) > 1 else 1.0
        return cls(float(np.mean(y)), kappa0, nu0, max(var, 1e-12) * noise_fraction)


def sample_emissions(y, z, L, prior: NIX2Prior, rng):
    """Posterior draw of (mu, s2) for every state (unused states draw from the prior)."""
    n = np.bincount(z, minlength=L).astype(float)
    s1 = np.bincount(z, weights=y, minlength=L)
    s2 = np.bincount(z, weights=y * y, minlength=L)
    ybar = np.where(n > 0, s1 / np.maximum(n, 1), 0.0)
    ss = np.maximum(s2 - n * ybar * ybar, 0.0)
    kn = prior.kappa0 + n
    mun = (prior.kappa0 * prior.mu0 + n * ybar) / kn
    nun = prior.nu0 + n
    scale = prior.nu0 * prior.sigmasq0 + ss + (n * prior.kappa0 / kn) * (ybar - prior.mu0) ** 2
    var = scale / rng.chisquare(nun)
    mu = rng.normal(mun, np.sqrt(var / kn))
    return mu, var


def gaussian_loglik(y, mu, var):
    """(T, L) log N(y_t | mu_k, var_k)."""
    y = np.asarray(y, dtype=float)[:, None]
    return -0.5 * (np.log(2 * np.pi * var)[None, :] + (y - mu[None, :]) ** 2 / var[None, :])


# --- messages -----------------------------------------------------------------------------
def forward(loglik, A, pi0, starts):
    """Normalised forward messages and the log marginal likelihood log p(y | A, pi0, theta).

    loglik (T, L); A (L, L) row-stochastic; pi0 (L,); starts (T,) bool, True where a sequence
    begins (starts[0] must be True).  Returns (alpha (T, L) with rows summing to 1, logZ).
    """
    T, L = loglik.shape
    rowmax = loglik.max(axis=1)
    lik = np.exp(loglik - rowmax[:, None])
    alpha = np.empty((T, L))
    norm = np.empty(T)
    prev = None
    first = np.asarray(starts).tolist()  # python bools: cheaper than numpy scalars in the loop
    for t in range(T):
        a = pi0 * lik[t] if first[t] else (prev @ A) * lik[t]
        c = a.sum()
        if c <= 0.0:  # every reachable state has vanishing likelihood: keep going, honestly
            a = np.full(L, TINY)
            c = a.sum()
        prev = a / c
        alpha[t] = prev
        norm[t] = c
    return alpha, float(np.log(norm).sum() + rowmax.sum())


def backward_sample(alpha, A, starts, rng, chunk: int = 4096):
    """Draw z ~ p(z | y) from forward messages (the backward half of FFBS).

    p(z_t | z_t+1 = k, y_1..t) is proportional to alpha_t * A[:, k].  With the uniforms drawn
    first, the draw for every t and every possible k is one vectorised comparison against the
    cumulative sums; the sequential part is then a chain of integer look-ups.
    """
    T, L = alpha.shape
    u = rng.random(T)
    ends = np.r_[starts[1:], True]  # the last element of each sequence: no successor
    pick = np.empty((T, L), dtype=np.int64)  # z_t given z_t+1 = k
    for a in range(0, T, chunk):  # bounded memory: chunk x L x L
        b = min(T, a + chunk)
        c = np.cumsum(alpha[a:b, :, None] * A[None, :, :], axis=1)
        pick[a:b] = (c < (u[a:b, None] * c[:, -1, :])[:, None, :]).sum(axis=1)
    ce = np.cumsum(alpha, axis=1)
    last = (ce < (u * ce[:, -1])[:, None]).sum(axis=1)
    pick = np.minimum(pick, L - 1).tolist()
    last = np.minimum(last, L - 1).tolist()
    ends = ends.tolist()
    z = [0] * T
    k = 0
    for t in range(T - 1, -1, -1):
        k = last[t] if ends[t] else pick[t][k]
        z[t] = k
    return np.array(z, dtype=np.int64)


def viterbi(loglik, A, pi0, starts):
    """Most probable state sequence (log space) for concatenated sequences."""
    T, L = loglik.shape
    logA = np.log(np.maximum(A, TINY))
    logpi = np.log(np.maximum(pi0, TINY))
    back = np.zeros((T, L), dtype=np.int64)
    delta = np.empty((T, L))
    for t in range(T):
        if starts[t]:
            delta[t] = logpi + loglik[t]
        else:
            s = delta[t - 1][:, None] + logA
            back[t] = s.argmax(axis=0)
            delta[t] = s[back[t], np.arange(L)] + loglik[t]
    z = np.empty(T, dtype=np.int64)
    for t in range(T - 1, -1, -1):
        z[t] = int(delta[t].argmax()) if (t == T - 1 or starts[t + 1]) else back[t + 1, z[t + 1]]
    return z


# --- the hierarchical part ----------------------------------------------------------------
def transition_counts(z, starts, L):
    """n (L, L) transitions within sequences, n0 (L,) first states."""
    cont = ~starts[1:]
    n = np.bincount(z[:-1][cont] * L + z[1:][cont], minlength=L * L).reshape(L, L)
    n0 = np.bincount(z[starts], minlength=L)
    return n, n0


def sample_tables(n, alpha, beta, kappa, rng):
    """Table counts m_jk of the sticky CRF: customer i (0-based) of dish k in restaurant j
    opens a table with probability c / (i + c), c = alpha*beta_k + kappa*[j == k]."""
    L = len(beta)
    conc = (alpha * beta[None, :] + kappa * np.eye(L)).ravel()
    flat = n.ravel().astype(np.int64)
    total = int(flat.sum())
    if total == 0:
        return np.zeros((L, L), dtype=np.int64)
    group = np.repeat(np.arange(L * L), flat)
    first = np.repeat(np.cumsum(flat) - flat, flat)
    i = np.arange(total) - first
    c = conc[group]
    opens = rng.random(total) < c / (i + c)
    return np.bincount(group, weights=opens, minlength=L * L).reshape(L, L).astype(np.int64)


def sticky_override(m, beta, rho, rng):
    """Remove the tables that the kappa override opened: w_j ~ Bin(m_jj, rho / (rho + beta_j(1-rho)))."""
    p = rho / (rho + beta * (1.0 - rho)) if rho > 0 else np.zeros_like(beta)
    w = rng.binomial(np.diag(m), np.clip(p, 0.0, 1.0))
    mbar = m.copy()
    mbar[np.diag_indices_from(mbar)] -= w
    return mbar, w


def sample_beta(n, n0, alpha, kappa, gamma, beta, rng):
    """beta | z through the auxiliary table counts -> (beta, m, mbar, w, m0).

    Every restaurant's tables are beta's customers: the transition rows' (m, less the tables
    the kappa override opened: mbar) and the initial distribution's, pi0 ~ Dir(alpha*beta), whose
    customers are the sequences' first states (m0, concentration alpha*beta_k, no kappa).
    Leaving m0 out samples beta as if pi0 did not depend on it: with many sequences the unused
    first states spread over too many states (a review measured 3.5 used states where the
    prior has 2.6; tests/test_hdphmm.py checks both against the exact posterior)."""
    L = len(beta)
    m = sample_tables(n, alpha, beta, kappa, rng)
    rho = kappa / (alpha + kappa)
    mbar, w = sticky_override(m, beta, rho, rng)
    m0 = np.diag(sample_tables(np.diag(n0), alpha, beta, 0.0, rng))
    beta = dirichlet(gamma / L + mbar.sum(axis=0) + m0, rng)
    return beta, m, mbar, w, m0


def dirichlet(conc, rng):
    """Dirichlet draw via gammas, floored so no probability is exactly 0 (rows stay usable)."""
    g = rng.standard_gamma(np.maximum(conc, 1e-12))
    s = g.sum(axis=-1, keepdims=True)
    out = np.where(s > 0, g / np.where(s > 0, s, 1.0), 1.0 / conc.shape[-1])
    out = np.maximum(out, TINY)
    return out / out.sum(axis=-1, keepdims=True)


# --- duplicates -------------------------------------------------------------------------
def _log_marginal(groups, prior: NIX2Prior):
    """log p(data) under one shared variance s2 ~ Scaled-Inv-chi2(nu0, sigmasq0) and a mean per
    group, mu_g ~ N(mu0, s2/kappa0); groups are sufficient statistics (n, sum, sum of squares).
    With one group this is the ordinary conjugate NIX2 marginal likelihood."""
    n_all, scale, half_log_k = 0.0, prior.nu0 * prior.sigmasq0, 0.0
    for n, s1, s2 in groups:
        ybar = s1 / n if n > 0 else 0.0
        kn = prior.kappa0 + n
        scale += max(s2 - n * ybar * ybar, 0.0) + (n * prior.kappa0 / kn) * (ybar - prior.mu0) ** 2
        half_log_k += 0.5 * math.log(prior.kappa0 / kn)
        n_all += n
    nun = prior.nu0 + n_all
    return (math.lgamma(nun / 2) - math.lgamma(prior.nu0 / 2) + half_log_k
            + (prior.nu0 / 2) * math.log(prior.nu0 * prior.sigmasq0) - (nun / 2) * math.log(scale)
            - (n_all / 2) * math.log(math.pi))


def _visits(z, starts):
    """Number of separate runs (segments) of each state."""
    new = np.ones(len(z), dtype=bool)
    new[1:] = (z[1:] != z[:-1]) | starts[1:]
    return np.bincount(z[new], minlength=int(z.max()) + 1)


def merge_indistinguishable(y, z, prior: NIX2Prior, starts=None, gamma: float = 1.0):
    """Greedily merge pairs of states while the data and the prior favour one state over two.

    Weak-limit Gibbs sampling mixes slowly between a state and its duplicate: whole segments
    can sit in a copy of a state with the same emission, which the likelihood cannot penalise;
    and such a copy tends to collect the segments (or parts of them) that happen to sit a
    little higher or lower, or to be quieter.  So the evidence compares one mean with two means
    under one shared variance (a split by noise level alone does not count; the action mapping
    uses means only), and adds the Dirichlet-process prior of the split of the states' visits
    (segments): two tables of m_a and m_b customers against one of m_a + m_b, i.e.
    log(gamma) + lgamma(m_a) + lgamma(m_b) - lgamma(m_a + m_b).  A merge happens when the sum
    favours one state.  Returns z relabelled (the larger state's label kept).
    """
    z = z.copy()
    starts = np.r_[True, np.zeros(len(z) - 1, dtype=bool)] if starts is None else starts
    while True:
        keys = [int(k) for k in np.unique(z)]
        if len(keys) < 2:
            break
        stats = {k: (float(np.sum(z == k)), float(y[z == k].sum()), float((y[z == k] ** 2).sum())) for k in keys}
        visits = _visits(z, starts)
        best, pair = 0.0, None
        for i, a in enumerate(keys):
            for b in keys[i + 1:]:
                sa, sb = stats[a], stats[b]
                pooled = tuple(x + w for x, w in zip(sa, sb))
                ma, mb = max(int(visits[a]), 1), max(int(visits[b]), 1)
                split_prior = math.log(gamma) + math.lgamma(ma) + math.lgamma(mb) - math.lgamma(ma + mb)
                gain = _log_marginal([pooled], prior) - _log_marginal([sa, sb], prior) - split_prior
                if gain > best:
                    best, pair = gain, (a, b)
        if pair is None:
            break
        keep, drop = pair if stats[pair[0]][0] >= stats[pair[1]][0] else pair[::-1]
        z[z == drop] = keep
    return z


# --- the sampler --------------------------------------------------------------------------
@dataclass
class HMMConfig:
    L: int = 10  # truncation level (the most states the model can use)
    alpha: float = 1.0
    gamma: float = 1.0
    kappa: float = 50.0  # stickiness: extra prior mass on self-transitions
    sweeps: int = 200
    burn_in: int = 100
    resample_concentrations: bool = False
    merge: bool = True  # merge states that the data cannot tell apart (see merge_indistinguishable)
    # Gamma(shape, rate) priors on alpha + kappa and gamma; Beta(c, d) on rho (resampling only)
    alpha_kappa_prior: tuple = (1.0, 0.01)
    gamma_prior: tuple = (1.0, 0.1)
    rho_prior: tuple = (10.0, 1.0)


@dataclass
class HMMResult:
    z: list  # one int array per input sequence (the final state sequence)
    mu: np.ndarray  # (L,) emission means of the kept sample
    var: np.ndarray  # (L,) emission variances
    A: np.ndarray  # (L, L) transitions
    pi0: np.ndarray
    beta: np.ndarray
    loglik: np.ndarray  # (sweeps,) log p(y | params) at every sweep
    alpha: float
    gamma: float
    kappa: float
    seconds: float
    sweeps: int
    best_sweep: int
    n_sampled_states: int  # states in the Viterbi sequence before merging duplicates
    concentrations: list = field(default_factory=list)  # (alpha, kappa, gamma) per sweep

    @property
    def sweeps_per_s(self) -> float:
        return self.sweeps / self.seconds if self.seconds > 0 else float("inf")

    def used_states(self):
        return np.unique(np.concatenate(self.z)) if self.z else np.zeros(0, dtype=int)


def _concat(sequences):
    seqs = [np.asarray(s, dtype=float).ravel() for s in sequences]
    if not seqs or any(len(s) == 0 for s in seqs):
        raise ValueError("the HDP-HMM needs at least one non-empty sequence")
    y = np.concatenate(seqs)
    if not np.all(np.isfinite(y)):
        raise ValueError(f"the HDP-HMM got {int(np.sum(~np.isfinite(y)))} NaN/infinite observations")
    starts = np.zeros(len(y), dtype=bool)
    starts[np.cumsum([0] + [len(s) for s in seqs[:-1]])] = True
    return y, starts, [len(s) for s in seqs]


def fit(sequences, config: HMMConfig = HMMConfig(), prior: NIX2Prior | None = None, seed: int = 0,
        progress=None) -> HMMResult:
    """Blocked Gibbs sampling of the weak-limit sticky HDP-HMM on 1-D sequences.

    progress(sweep, n_sweeps, loglik, n_used) is called after every sweep, if given.
    """
    if config.L < 1:
        raise ValueError(f"the truncation level L must be >= 1, got {config.L}")
    if not 0 <= config.burn_in < config.sweeps:
        raise ValueError(f"need 0 <= burn_in < sweeps, got burn_in={config.burn_in}, sweeps={config.sweeps}")
    for name in ("alpha", "gamma"):
        if not getattr(config, name) > 0:
            raise ValueError(f"the concentration {name} must be > 0")
    if config.kappa < 0:
        raise ValueError("kappa must be >= 0")
    y, starts, lengths = _concat(sequences)
    prior = prior or NIX2Prior.from_data(y)
    rng = np.random.default_rng(seed)
    L = config.L
    alpha, gamma, kappa = float(config.alpha), float(config.gamma), float(config.kappa)

    # Initial parameters: a flat beta, rows from the prior, state 0 fitted to all the data and
    # the others drawn from the prior (new states are born from there, rather than starting
    # with L states scattered over the data, which leaves duplicates that Gibbs merges slowly).
    beta = np.full(L, 1.0 / L)
    A = dirichlet(alpha * beta[None, :] + kappa * np.eye(L), rng)
    pi0 = dirichlet(alpha * beta, rng)
    mu, var = sample_emissions(y, np.zeros(len(y), dtype=np.int64), L, prior, rng)

    logliks = np.empty(config.sweeps)
    conc_trace = []
    best = (-math.inf, None, -1)
    t0 = time.perf_counter()
    for sweep in range(config.sweeps):
        ll = gaussian_loglik(y, mu, var)
        fwd, logz = forward(ll, A, pi0, starts)
        logliks[sweep] = logz
        if sweep >= config.burn_in and logz > best[0]:
            # the concentrations with the sample they belong to (they move with resampling)
            best = (logz, (mu.copy(), var.copy(), A.copy(), pi0.copy(), beta.copy(), alpha, gamma, kappa), sweep)
        z = backward_sample(fwd, A, starts, rng)

        n, n0 = transition_counts(z, starts, L)
        beta, m, mbar, w, m0 = sample_beta(n, n0, alpha, kappa, gamma, beta, rng)
        if config.resample_concentrations:
            alpha, kappa, gamma = _resample_concentrations(n, m, mbar + np.diag(m0), w, alpha, kappa, gamma,
                                                           config, rng)
        A = dirichlet(alpha * beta[None, :] + kappa * np.eye(L) + n, rng)
        pi0 = dirichlet(alpha * beta + n0, rng)
        mu, var = sample_emissions(y, z, L, prior, rng)
        conc_trace.append((alpha, kappa, gamma))
        if progress is not None:
            progress(sweep + 1, config.sweeps, logz, len(np.unique(z)))
    seconds = time.perf_counter() - t0

    mu_b, var_b, A_b, pi0_b, beta_b, alpha_b, gamma_b, kappa_b = best[1]
    zfinal = viterbi(gaussian_loglik(y, mu_b, var_b), A_b, pi0_b, starts)
    n_sampled = len(np.unique(zfinal))
    if config.merge:
        zfinal = merge_indistinguishable(y, zfinal, prior, starts, gamma_b)
    bounds = np.cumsum([0] + lengths)
    zs = [zfinal[a:b] for a, b in zip(bounds[:-1], bounds[1:])]
    return HMMResult(zs, mu_b, var_b, A_b, pi0_b, beta_b, logliks, alpha_b, gamma_b, kappa_b, seconds,
                     config.sweeps, best[2], n_sampled, conc_trace)


def _resample_concentrations(n, m, mbar, w, alpha, kappa, gamma, cfg, rng):
    """Auxiliary-variable updates (Teh et al. 2006; Fox et al. 2008 app. B)."""
    nj = n.sum(axis=1)
    rows = nj > 0
    ak = alpha + kappa
    if rows.any():
        r = rng.beta(ak + 1.0, nj[rows])
        s = rng.random(rows.sum()) < nj[rows] / (nj[rows] + ak)
        a0, b0 = cfg.alpha_kappa_prior
        ak = rng.gamma(a0 + m.sum() - s.sum(), 1.0 / (b0 - np.log(r).sum()))
    c0, d0 = cfg.rho_prior
    rho = rng.beta(c0 + w.sum(), d0 + m.sum() - w.sum())
    total = mbar.sum()
    if total > 0:
        # beta ~ Dir(gamma/L): its customers (the tables mbar_.k) sit at tables of a CRP of
        # concentration gamma/L per dish; their number K replaces the DP's "dishes used", which
        # is exact only as L -> infinity and biased gamma low at L = 10 (a review: 1.08
        # against the exact 1.55)
        L = mbar.shape[0]
        K = int(sample_tables(np.diag(mbar.sum(axis=0)), gamma, np.full(L, 1.0 / L), 0.0, rng).sum())
        r = rng.beta(gamma + 1.0, total)
        s = rng.random() < total / (total + gamma)
        g0, h0 = cfg.gamma_prior
        gamma = rng.gamma(g0 + K - s, 1.0 / (h0 - np.log(r)))
    ak = max(float(ak), 1e-6)
    return ak * (1.0 - rho), ak * rho, max(float(gamma), 1e-6)
