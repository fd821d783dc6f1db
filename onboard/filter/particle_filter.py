"""The particle machinery, independent of any sensor model.

A particle set is `pose` (3, N) = x, y (m, field frame), theta (rad) and `p`
(N,), each particle's probability in [0, 1]. A sensor model (landmarks here,
laser scans later) only has to turn poses into likelihoods; this module does
the capped-step update, resampling, replacement (the reseeding hook) and
the estimate.
"""

import math

import numpy as np

from onboard.angles import wrap_angle
from onboard.filter.estimate import best_cluster_estimate
from onboard.filter.motion_model import sample_motion


def capped_step(p_old, p_sensor, up=0.1, down=0.05):
    """Eq. 6: move each probability towards the sensor's, by at most +up / -down."""
    return np.minimum(np.maximum(p_sensor, p_old - down), p_old + up)


def low_variance_resample(weights, rng, m=None):
    """Eq. 3: indices of a new set of m (default: as many as now); particle i gets
    m * p_i / sum p copies in expectation (within one), by one systematic pass
    with a single random draw. Non-finite or all-zero weights keep every
    particle in equal share."""
    n = len(weights)
    m = n if m is None else m
    c = np.cumsum(weights)
    total = c[-1]
    if not np.isfinite(total) or total <= 0:
        return np.arange(m) % n
    u = np.arange(m, dtype=float)  # (a float range: no integer-to-float cast per element)
    u += rng.random()
    u *= total / m
    return np.minimum(np.searchsorted(c, u, side="right"), n - 1)


def log_mean_exp(log_values):
    """log(mean(exp(a))) without overflow; -inf when no value is finite."""
    top = float(np.max(log_values))
    if not np.isfinite(top):
        return -np.inf
    return top + float(np.log(np.exp(log_values - top).mean()))


def normal_quantile(p):
    """The standard normal distribution's p-quantile (0 < p < 1), by bisection on
    math.erfc to the float's last bit (statistics.NormalDist().inv_cdf gives the same;
    importing statistics, and with it fractions and decimal, costs the robot 0.5 MB)."""
    lo, hi = -40.0, 40.0
    while True:
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            return mid
        below = (0.5 * math.erfc(-mid / math.sqrt(2.0)) < p if mid <= 0.0  # each tail where erfc is exact
                 else 0.5 * math.erfc(mid / math.sqrt(2.0)) > 1.0 - p)
        if below:
            lo = mid
        else:
            hi = mid


def chi2_quantile(dof, z):
    """The chi-square quantile with `dof` degrees of freedom at the standard normal quantile `z`
    (Wilson-Hilferty): dof (1 - 2 / (9 dof) + sqrt(2 / (9 dof)) z)^3; floats or arrays, dof > 0."""
    a = 2.0 / (9.0 * np.asarray(dof, float))
    return dof * (1.0 - a + np.sqrt(a) * z) ** 3


def kld_bound(k, err, z):
    """Fox (2003), KLD-sampling's bound: the sample size for which the KL divergence between the
    sample-based and the true distribution stays below `err` with the confidence
    of the normal quantile `z`, when the samples occupy k bins:
    n = chi2_quantile(k - 1, z) / (2 err)."""
    km1 = np.maximum(np.asarray(k, float) - 1.0, 1.0)
    return np.where(np.asarray(k) > 1, chi2_quantile(km1, z) / (2.0 * err), 1.0)


def histogram_bins(pose, bin_xy, bin_theta):
    """An integer key per pose (3, N): its (x, y, theta) histogram cell."""
    ix = np.floor(pose[0] / bin_xy).astype(np.int64)
    iy = np.floor(pose[1] / bin_xy).astype(np.int64)
    it = np.floor((wrap_angle(pose[2]) + np.pi) / bin_theta).astype(np.int64)
    ix -= ix.min(initial=0)
    iy -= iy.min(initial=0)
    return (it * (iy.max(initial=0) + 1) + iy) * (ix.max(initial=0) + 1) + ix


def kld_resample(pose, weights, rng, cfg, n_max):
    """Indices of a KLD-sampled set (Fox 2003, table 1), between cfg.min_particles
    and n_max: a low-variance resample of n_max in random order, cut at the first
    n whose k occupied bins need no more than n particles. The cut is the
    sequential algorithm's stopping rule evaluated for every prefix at once."""
    idx = rng.permutation(low_variance_resample(weights, rng, n_max))
    key = histogram_bins(pose[:, idx], cfg.bin_xy, cfg.bin_theta)
    first = np.zeros(n_max, bool)
    first[np.unique(key, return_index=True)[1]] = True
    n = np.arange(1, n_max + 1)
    enough = (n >= kld_bound(np.cumsum(first), cfg.err, cfg.z)) & (n >= cfg.min_particles)
    return idx[: int(np.argmax(enough)) + 1] if enough.any() else idx


class AugmentedMcl:
    """Augmented MCL's recovery trigger (Probabilistic Robotics, table 8.3), in log
    space: `injection_probability(log_w)` takes an update's per-measurement log
    likelihood and returns max(0, 1 - w_fast / w_slow)."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.w_slow = self.w_fast = None

    def injection_probability(self, log_w):
        if not math.isfinite(log_w):
            return 0.0
        if self.w_slow is None:
            self.w_slow = self.w_fast = log_w
        self.w_slow += self.cfg.alpha_slow * (log_w - self.w_slow)
        self.w_fast += self.cfg.alpha_fast * (log_w - self.w_fast)
        return max(0.0, 1.0 - math.exp(min(self.w_fast - self.w_slow, 0.0)))

    def state(self):
        """[w_slow, w_fast], or None before the first update (a localizer's snapshot)."""
        return None if self.w_slow is None else [self.w_slow, self.w_fast]

    @staticmethod
    def check(state):
        """ValueError unless `state` is one `state()` gives."""
        if state is not None and not (isinstance(state, list) and len(state) == 2 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in state)):
            raise ValueError("'w' must be null or two finite numbers")

    def restore(self, state):
        """Take a checked `state()` (AugmentedMcl.check)."""
        self.w_slow, self.w_fast = (None, None) if state is None else (float(v) for v in state)


class ParticleFilter:
    """A particle set and the operations of one MCL cycle."""

    def __init__(self, n, rng, carpet, initial_probability=0.5, kld=None):
        self.rng = rng
        self.max_particles = n  # the set's size, and KLD-sampling's maximum
        self.kld = kld if kld is not None and kld.enabled else None  # a KldConfig: adaptive size
        self.carpet = carpet  # (xmin, xmax, ymin, ymax): particles are kept on it
        self._lo = np.array([[carpet[0]], [carpet[2]]])
        self._hi = np.array([[carpet[1]], [carpet[3]]])
        self.initial_probability = initial_probability
        self.pose = np.zeros((3, n))
        self.p = np.full(n, initial_probability)

    @property
    def n(self):
        return self.p.shape[0]

    # -- snapshots (docs/log-format.md, `particles`) -------------------------------
    def state(self) -> dict:
        """The set and its random generator's state, as a log record can hold them:
        `pose` (3 x n) and `p` (n) as little-endian float64 bytes, `rng` the PCG64 state
        (its 128-bit words as hex strings)."""
        bits = self.rng.bit_generator.state
        return {"n": self.n, "pose": self.pose.astype("<f8").tobytes(), "p": self.p.astype("<f8").tobytes(),
                "rng": {"bit_generator": bits["bit_generator"], "state": format(bits["state"]["state"], "x"),
                        "inc": format(bits["state"]["inc"], "x"), "has_uint32": int(bits["has_uint32"]),
                        "uinteger": int(bits["uinteger"])}}

    def restore(self, state):
        """The set and generator `state` (from `state()`) says; ValueError naming the field
        when it is not one this set can take."""
        n = state.get("n")
        if not isinstance(n, int) or isinstance(n, bool) or not 0 < n <= self.max_particles:
            raise ValueError(f"'n' must be a particle count in 1..{self.max_particles}, got {n!r}")
        pose, p, rng = state.get("pose"), state.get("p"), state.get("rng")
        if not isinstance(pose, bytes) or len(pose) != 24 * n or not isinstance(p, bytes) or len(p) != 8 * n:
            raise ValueError(f"'pose' and 'p' must be {24 * n} and {8 * n} bytes of float64")
        pose, p = np.frombuffer(pose, "<f8").reshape(3, n), np.frombuffer(p, "<f8")
        if not (np.isfinite(pose).all() and np.isfinite(p).all() and (p >= 0).all()):
            raise ValueError("'pose' and 'p' must be finite, 'p' not negative")
        try:
            if rng.get("bit_generator") != type(self.rng.bit_generator).__name__:
                raise ValueError(f"'rng' is a {rng.get('bit_generator')!r} state, this set draws from "
                                 f"{type(self.rng.bit_generator).__name__}")
            bits = {"bit_generator": rng["bit_generator"],
                    "state": {"state": int(rng["state"], 16), "inc": int(rng["inc"], 16)},
                    "has_uint32": int(rng["has_uint32"]), "uinteger": int(rng["uinteger"])}
            self.rng.bit_generator.state = bits
        except (AttributeError, KeyError, TypeError, ValueError, OverflowError) as e:
            raise ValueError(f"'rng' is not a generator state ({e})") from None
        self.pose, self.p = pose.astype(float), p.astype(float)

    def _full_size(self):
        """A reset starts from the full set (KLD-sampling may have shrunk it)."""
        if self.n != self.max_particles:
            self.pose = np.zeros((3, self.max_particles))
            self.p = np.full(self.max_particles, self.initial_probability)

    def reset_uniform(self):
        """Uniform prior over the carpet, every heading."""
        self.reset_to(self.uniform_poses(self.max_particles))

    def reset_to(self, poses):
        """A fresh set: `poses` (3, n), each at the initial probability."""
        self.pose = np.array(poses, dtype=float)
        self.p = np.full(self.pose.shape[1], self.initial_probability)

    def uniform_poses(self, k):
        """k poses uniform over the carpet, every heading: (3, k)."""
        xmin, xmax, ymin, ymax = self.carpet
        u = self.rng.random((3, k))
        return np.vstack([xmin + (xmax - xmin) * u[0], ymin + (ymax - ymin) * u[1], np.pi * (2.0 * u[2] - 1.0)])

    def reset_gaussian(self, x, y, theta, sigma_xy, sigma_theta):
        """A Gaussian cloud around a known pose."""
        self._full_size()
        e = self.rng.standard_normal((3, self.n))
        self.pose[0] = x + sigma_xy * e[0]
        self.pose[1] = y + sigma_xy * e[1]
        self.pose[2] = wrap_angle(theta + sigma_theta * e[2])
        self.p[:] = self.initial_probability
        self.keep_on_carpet()

    def spread(self, sigma_xy, sigma_theta):
        """Widen the set: Gaussian noise on every particle (m, rad), kept on the carpet."""
        e = self.rng.standard_normal((3, self.n))
        self.pose[:2] += sigma_xy * e[:2]
        self.pose[2] = wrap_angle(self.pose[2] + sigma_theta * e[2])
        self.keep_on_carpet()

    def predict(self, dx, dy, dtheta, dt, noise):
        """Motion update (eq. 1) by a robot-frame increment."""
        sample_motion(self.pose, dx, dy, dtheta, dt, noise, self.rng)
        self.keep_on_carpet()

    def keep_on_carpet(self):
        """The robot cannot leave the carpet: clip particles back onto it."""
        xy = self.pose[:2]
        np.minimum(np.maximum(xy, self._lo, out=xy), self._hi, out=xy)

    def on_carpet(self, poses):
        """Mask of the poses (3, k) that lie on the carpet."""
        xy = poses[:2]
        return ((xy >= self._lo) & (xy <= self._hi)).all(axis=0)

    def update(self, likelihood, step):
        """Sensor update through the capped-step filter (eq. 6); `step` a CappedStep."""
        self.p = capped_step(self.p, likelihood, step.up, step.down)

    def replace_least_probable(self, poses, likelihood, step):
        """The reseeding hook: the k = poses.shape[1] least probable particles become
        `poses` (3, k). Each new particle starts from the probability of the one it
        replaces and moves towards its own `likelihood` through the capped step
        (eq. 6), so a single frame's triangulation cannot take over the set at once."""
        k = min(poses.shape[1], self.n)
        if k == 0:
            return
        idx = np.argpartition(self.p, k - 1)[:k] if k < self.n else np.arange(self.n)
        self.pose[:, idx] = poses[:, :k]
        self.p[idx] = capped_step(self.p[idx], likelihood[:k], step.up, step.down)

    def resample(self):
        """Resample in proportion to probability (eq. 3); copies keep their probability.
        With KLD-sampling the new set's size adapts (`kld_resample`)."""
        if self.kld is None:
            idx = low_variance_resample(self.p, self.rng)
        else:
            idx = kld_resample(self.pose, self.p, self.rng, self.kld, self.max_particles)
        self.pose = self.pose.take(idx, axis=1)  # (take: a third of fancy indexing's cost)
        self.p = self.p.take(idx)

    def weight(self, log_likelihood):
        """Importance weighting (AMCL style, beside the capped step): p *= likelihood,
        normalised to sum 1, computed in log space. Returns the log of the evidence,
        sum(p likelihood) / sum(p) before the update (-inf when no particle explains
        the measurement at all: the weights are kept)."""
        log_likelihood = np.where(np.isnan(log_likelihood), -np.inf, log_likelihood)
        top = float(np.max(log_likelihood))
        if not np.isfinite(top):  # no particle explains the scan at all: keep the weights
            return -math.inf
        scaled = np.exp(log_likelihood - top)  # in (0, 1], the best particle at 1
        w = self.p * scaled
        total, before = float(w.sum()), float(self.p.sum())
        self.p = w / total if total > 0 else np.full(self.n, 1.0 / self.n)
        return top + math.log(total / before) if total > 0 and before > 0 else -math.inf

    def effective_size(self):
        """The effective sample size of the weights, (sum p)^2 / sum p^2 (n when they are equal)."""
        total = float(self.p.sum())
        return total * total / float(np.dot(self.p, self.p)) if total > 0 else 0.0

    def replace_lightest(self, poses, weights):
        """Importance weighting's reseeding hook: the k = poses.shape[1] particles of least
        weight become `poses` (3, k) with `weights` (k,), and the set's weights are normalised."""
        k = min(poses.shape[1], self.n)
        if k == 0:
            return
        idx = np.argpartition(self.p, k - 1)[:k] if k < self.n else np.arange(self.n)
        self.pose[:, idx] = poses[:, :k]
        self.p[idx] = weights[:k]
        total = float(self.p.sum())
        if total > 0 and math.isfinite(total):
            self.p /= total
        else:
            self.p[:] = 1.0 / self.n

    def resample_uniform(self):
        """Resample in proportion to probability; copies start again at 1/n (AMCL)."""
        self.resample()
        self.p[:] = 1.0 / self.n

    def estimate(self, cfg, probabilities=True):
        """Best-cluster pose estimate (see `onboard.filter.estimate`); `probabilities` False
        for importance weights."""
        return best_cluster_estimate(self.pose, self.p, self.carpet, cfg, probabilities)


def reseed_fraction(fit, cfg, agreement=1.0):
    """The share of the set to replace: cfg.min_fraction while the smoothed fit is at
    or above cfg.fit_threshold (0: that rule off) and the smoothed agreement is 1,
    rising linearly to cfg.max_fraction as either falls to 0, whichever asks for more."""
    if not cfg.enabled:
        return 0.0
    deficit = max(0.0, 1.0 - fit / cfg.fit_threshold) if cfg.fit_threshold > 0 and np.isfinite(fit) else 0.0
    if np.isfinite(agreement):
        deficit = max(deficit, 1.0 - agreement)
    return max(cfg.min_fraction, cfg.max_fraction * deficit)


def reseed_count(fit, n_particles, cfg):
    """How many particles to replace: `reseed_fraction` of n_particles."""
    return int(round(reseed_fraction(fit, cfg) * n_particles))
