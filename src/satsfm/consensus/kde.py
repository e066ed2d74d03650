"""KDE consensus of one levelled SfM submodel with its images' cross-view hypotheses.

The submodel is levelled (``satsfm.sfm.submodel``): image i has a 2-D centre ``q_i`` (model units) and a
yaw ``alpha_i`` (clockwise from the levelled +y). Hypothesis k of image i is an ENU position ``p_ik`` and
a true heading ``h_ik``. The submodel lands in ENU by a 4-DoF similarity ``p = s R(phi) q + t``, ``R(phi)``
turning clockwise by ``phi`` (so headings are ``alpha + phi``). Steps (PIPELINE section 5):

1. rotation: every hypothesis votes ``phi_ik = h_ik - alpha_i``; the ``rotation_candidates`` highest
   modes of a wrapped-Gaussian KDE on a 0.5 deg grid are the candidates, each taken through 2 and 3;
2. scale: hypotheses agreeing with the rotation (within 3 bandwidths) pair up across images, each pair
   voting ``s = |p_ik - p_jl| / |q_i - q_j|`` with a weight growing as the squared baseline ``|q_i - q_j|``
   (a seeded sample of at most ``max_scale_pairs``; centres closer than 5% of the model's spread
   skipped); the ``scale_candidates`` highest modes of the KDE over ``log s`` are the candidates;
3. origin (the paper's ``H_i``): per candidate rotation ``phi`` and scale ``s``, ``t_ik = p_ik - s R(phi)
   q_i`` and the densest cell of a binned 2-D KDE with bandwidth-sized cells; ``(phi*, s*)`` is the
   candidate whose cell gathers the most images (``sum_i max_k w_ik exp(-|t_ik - cell|^2 / 2 sigma^2)``),
   and ``O`` the mode of a finer KDE there (half-bandwidth cells, then mean shift on the votes); each
   image's hypothesis nearest ``O`` within ``delta`` is its inlier;
4. refine: weighted least-squares 2-D similarity on the inliers (each by its weight over its variance,
   below), inliers re-chosen by their residual to it, a few times;
5. confidence: ``sum_i max_k w_ik exp(-|t_ik - O|^2 / 2 sigma^2) / N`` after the refinement, about the
   fraction of images with a hypothesis at the consensus; below ``min_confidence`` (or fewer than
   ``min_inliers`` inliers) the submodel is unreliable.

Hypothesis k of image i votes with weight ``w_ik = rank_weight_decay ** rank_ik``, its rank among its
source's, or, where its score is calibrated (the ``ensemble``), its probability over that of its image's
most probable hypothesis (``Hypotheses.prior_weight``), scaled by its kernel as below.

Position-only hypotheses (a phone's GPS: no heading, NaN in ``heading_deg``) cast no rotation vote of
their own: pairs of them across images vote ``phi = b(p_jl - p_ik) - b(q_j - q_i)`` (``b`` the bearing,
clockwise from north), each pair weighted by how well its baseline fixes the direction, their total
weight the number of images they come from; they agree with every rotation, and a scale vote of a pair
with one of them counts only when the pair's direction agrees with the rotation too. A hypothesis with a
stated 1-sigma uncertainty ``u`` (``sigma_m``; 0: none stated, a cross-view hypothesis) has a kernel of
``r = sqrt(sigma^2 + u^2)`` in steps 3 and 5 (its weight in the KDE's density scaled by ``sigma^2 / r^2``),
its weight in step 4's least squares is scaled by ``sigma^2 / u^2`` (by its inverse variance, a hypothesis
stating none counted at ``u = sigma``: the ensemble's more precise backend counts more), and it is within
reach of a threshold ``d`` at ``max(d, sigma_reach * u)``.

numpy and scipy.ndimage; every random choice takes the config's seed; a result that cannot be estimated
says why.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter

from satsfm.geo.angles import mean_angle_deg, wrap_deg
from satsfm.geo.similarity import Similarity, fit_similarity


@dataclass(frozen=True)
class ConsensusConfig:
    """The KDE consensus's bandwidths, thresholds and candidates (module docstring)."""

    rotation_bandwidth_deg: float = 5.0
    """Bandwidth of the rotation KDE, deg."""
    log_scale_bandwidth: float = 0.03
    """Bandwidth of the scale KDE over log scale."""
    origin_bandwidth_m: float = 3.0
    """Bandwidth of the origin KDE, m."""
    inlier_delta_m: float = 10.0
    """A hypothesis within this of the consensus (or of the refined fit) is an inlier."""
    min_confidence: float = 0.25
    """Below this confidence a submodel is unreliable ..."""
    min_inliers: int = 3
    """... and with fewer inliers than this."""
    max_scale_pairs: int = 20000
    """At most this many image pairs vote for the scale (a seeded sample)."""
    rotation_candidates: int = 3
    """The highest modes of the rotation KDE each tried (with their scale candidates): on streets that
    cross at right angles, hypotheses turned by 90 deg can outweigh the right ones."""
    rotation_min_fraction: float = 0.5
    """... if their density is at least this fraction of the highest."""
    scale_candidates: int = 16
    """The highest modes of the scale KDE each tried for the origin, the one gathering the most images
    winning: with few right hypotheses among many wrong ones, pairs of wrong ones outvote the scale."""
    refine_iterations: int = 3
    """Rounds of the least-squares refinement with the inliers chosen anew."""
    rank_weight_decay: float = 0.8
    """Hypothesis k (0 = top-1) of a source votes with weight ``decay ** k`` (a calibrated one by its
    probability: ``Hypotheses.prior_weight``)."""
    sigma_reach: float = 3.0
    """A hypothesis with a stated uncertainty ``u`` is within reach of any threshold ``d`` at
    ``max(d, sigma_reach * u)``."""
    seed: int = 0
    """Seed of the scale votes' sample (and of the position-only pairs' rotation votes)."""


@dataclass(frozen=True)
class Hypotheses:
    """Per image (rows) up to K hypotheses (columns); missing ones are NaN in ``east_north_m``."""

    east_north_m: np.ndarray  # (N, K, 2)
    heading_deg: np.ndarray  # (N, K), NaN for a position-only hypothesis
    sigma_m: np.ndarray | None = None
    """(N, K) stated 1-sigma horizontal uncertainty, metres; 0 (or None for all): none stated."""
    rank: np.ndarray | None = None
    """(N, K) rank of each hypothesis among those of its source (weight ``rank_weight_decay ** rank``);
    None: the column index."""
    probability: np.ndarray | None = None
    """(N, K) calibrated chance of each hypothesis to lie within 5 m (the ``ensemble``), NaN (or None for
    all) where its backend's scores are not calibrated."""

    @property
    def sigma(self) -> np.ndarray:
        return np.zeros(self.heading_deg.shape) if self.sigma_m is None else np.asarray(self.sigma_m, float)

    @property
    def ranks(self) -> np.ndarray:
        n, k = self.heading_deg.shape
        return np.broadcast_to(np.arange(k), (n, k)) if self.rank is None else np.asarray(self.rank)

    @property
    def probabilities(self) -> np.ndarray:
        n, k = self.heading_deg.shape
        return np.full((n, k), np.nan) if self.probability is None else np.asarray(self.probability, float)

    def prior_weight(self, rank_weight_decay: float) -> np.ndarray:
        """(N, K) each hypothesis' weight before any geometry: its calibrated probability over that of its
        image's most probable one where it has one (so the weights of an image's pooled sources are on one
        scale), else ``rank_weight_decay ** rank``."""
        probability = self.probabilities
        calibrated = np.isfinite(probability)
        best = np.max(np.where(calibrated, probability, 0.0), axis=1, keepdims=True)
        relative = np.divide(probability, best, out=np.zeros_like(probability), where=calibrated & (best > 0))
        return np.where(calibrated, relative, rank_weight_decay ** self.ranks.astype(float))

    def rows(self, index: np.ndarray) -> Hypotheses:
        """The hypotheses of the images ``index`` selects."""
        return Hypotheses(self.east_north_m[index], self.heading_deg[index], self.sigma[index], self.ranks[index],
                          self.probabilities[index])  # fmt: skip

    def without(self, missing: np.ndarray) -> Hypotheses:
        """These hypotheses with those ``missing`` ((N, K) bool) taken out (NaN)."""
        east_north = np.where(missing[..., None], np.nan, self.east_north_m)
        return Hypotheses(east_north, np.where(missing, np.nan, self.heading_deg), self.sigma, self.ranks,
                          self.probabilities)  # fmt: skip

    def reach_m(self, threshold_m: float, conf: ConsensusConfig) -> np.ndarray:
        """(N, K) the distance within which each hypothesis is within reach of ``threshold_m``."""
        return np.maximum(threshold_m, conf.sigma_reach * self.sigma)


@dataclass(frozen=True)
class ConsensusResult:
    similarity: Similarity | None
    """None when it could not be estimated (``reason`` says why)."""
    inlier_hypothesis: np.ndarray  # (N,) index of each image's inlier hypothesis, -1 for outliers
    confidence: float
    reliable: bool
    reason: str
    diagnostics: dict = field(default_factory=dict)

    @property
    def inliers(self) -> np.ndarray:
        return self.inlier_hypothesis >= 0


def residuals_at_m(east_north_m: np.ndarray, heading_deg: np.ndarray, hyps: Hypotheses,
                   max_turn_deg: float) -> np.ndarray:  # fmt: skip
    """``(N, K)``: how far hypothesis k of image i lies from the image placed at ``east_north_m[i]``
    (``(N, 2)``, ENU m) with heading ``heading_deg[i]``; inf where the hypothesis is missing or its
    heading is more than ``max_turn_deg`` off (a position-only hypothesis agrees with any heading)."""
    dist = np.linalg.norm(hyps.east_north_m - np.asarray(east_north_m, float)[:, None, :], axis=-1)
    turn = np.abs(wrap_deg(hyps.heading_deg - np.asarray(heading_deg, float)[:, None]))
    agrees = np.isnan(hyps.heading_deg) | (turn <= max_turn_deg)
    return np.where(np.isfinite(dist) & agrees, dist, np.inf)


def hypothesis_residuals_m(sim: Similarity, q: np.ndarray, yaw_deg: np.ndarray, hyps: Hypotheses,
                           max_turn_deg: float) -> np.ndarray:  # fmt: skip
    """``residuals_at_m`` where ``sim`` puts the images (levelled centres ``q``, yaws ``yaw_deg``)."""
    return residuals_at_m(sim.apply(q), sim.heading_deg(yaw_deg), hyps, max_turn_deg)


def agreeing_hypotheses(sim: Similarity, q: np.ndarray, yaw_deg: np.ndarray, hyps: Hypotheses, threshold_m: float,
                        conf: ConsensusConfig) -> np.ndarray:  # fmt: skip
    """``(N, K)`` bool: the hypotheses within reach (``Hypotheses.reach_m`` of ``threshold_m``) of where ``sim``
    puts the images (levelled centres ``q``, yaws ``yaw_deg``), their heading within 3 rotation bandwidths."""
    residual = hypothesis_residuals_m(sim, q, yaw_deg, hyps, 3 * conf.rotation_bandwidth_deg)
    return np.asarray(residual / hyps.reach_m(threshold_m, conf) <= 1.0)


def _failed(n: int, reason: str, **diagnostics) -> ConsensusResult:
    return ConsensusResult(None, np.full(n, -1), 0.0, False, reason, diagnostics)


def _highest_peaks(density: np.ndarray, most: int, circular: bool) -> np.ndarray:
    """Indices of the ``most`` highest local maxima of a sampled density, highest first (its maximum when
    it has no strict peak); ``circular``: the ends are neighbours."""
    if circular:
        before, after = np.roll(density, 1), np.roll(density, -1)
    else:
        padded = np.concatenate([[-np.inf], density, [-np.inf]])
        before, after = padded[:-2], padded[2:]
    peaks = np.nonzero((density > before) & (density >= after))[0]
    if len(peaks) == 0:
        return np.array([int(np.argmax(density))])
    return peaks[np.argsort(-density[peaks], kind="stable")][:most]


def _circular_modes_deg(angles_deg: np.ndarray, weights: np.ndarray, bandwidth_deg: float, most: int,
                        min_fraction: float) -> list[tuple[float, float]]:  # fmt: skip
    """The ``most`` highest local maxima of a wrapped-Gaussian KDE on a 0.5 deg grid at least
    ``min_fraction`` as high as the highest, highest first, each with its density relative to the total
    weight."""
    grid = np.arange(-180.0, 180.0, 0.5)
    bins = np.round((wrap_deg(angles_deg) + 180.0) / 0.5).astype(int) % len(grid)
    hist = np.bincount(bins, weights=weights, minlength=len(grid))
    offsets = np.arange(-len(grid) // 2, len(grid) // 2) * 0.5
    kernel = np.exp(-0.5 * (offsets / bandwidth_deg) ** 2)
    density = np.real(np.fft.ifft(np.fft.fft(hist) * np.fft.fft(np.fft.ifftshift(kernel))))
    peaks = _highest_peaks(density, most, circular=True)
    peaks = peaks[density[peaks] >= min_fraction * density[peaks[0]]]
    total = max(float(weights.sum()), 1e-12)
    return [(float(grid[k]), float(density[k] / total)) for k in peaks]


def _linear_modes(values: np.ndarray, weights: np.ndarray, bandwidth: float, most: int) -> list[float]:
    """The ``most`` highest local maxima of a 1-D Gaussian KDE (grid of bandwidth / 4), highest first."""
    lo, hi = values.min() - 3 * bandwidth, values.max() + 3 * bandwidth
    step = bandwidth / 4
    edges = np.arange(lo, hi + step, step)
    hist, _ = np.histogram(values, bins=edges, weights=weights)
    x = np.arange(-12, 13) * step
    density = np.convolve(hist, np.exp(-0.5 * (x / bandwidth) ** 2), mode="same")
    centres = 0.5 * (edges[:-1] + edges[1:])
    return [float(centres[k]) for k in _highest_peaks(density, most, circular=False)]


def _bearing_deg(v: np.ndarray) -> np.ndarray:
    """Bearings of 2-D vectors ``(..., 2)``, clockwise from +y (north), degrees."""
    return np.degrees(np.arctan2(v[..., 0], v[..., 1]))


def _pairs(rows: np.ndarray, most: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (a, b) of hypotheses (indices into ``rows``, their images) of different images, a seeded
    sample of at most ``most``."""
    a, b = np.triu_indices(len(rows), 1)
    if len(a) > most:
        pick = np.random.default_rng(seed).choice(len(a), most, replace=False)
        a, b = a[pick], b[pick]
    keep = rows[a] != rows[b]
    return a[keep], b[keep]


def _scale_votes(q: np.ndarray, p: np.ndarray, weights: np.ndarray, agree: np.ndarray, spread: float,
                 conf: ConsensusConfig, phi_deg: float, positional: np.ndarray,
                 sigma: np.ndarray) -> list[float] | str:  # fmt: skip
    """Step 2 for one rotation ``phi_deg``: the candidate scales, or why there are none."""
    rows, cols = np.nonzero(agree)
    if len(rows) < 2 or spread <= 0:
        return "no two images agree on the rotation, or all camera centres coincide"
    a, b = _pairs(rows, conf.max_scale_pairs, conf.seed)
    dq_vec = q[rows[b]] - q[rows[a]]
    dp_vec = p[rows[b], cols[b]] - p[rows[a], cols[a]]
    dq, dp = np.linalg.norm(dq_vec, axis=1), np.linalg.norm(dp_vec, axis=1)
    ok = (dq > 0.05 * spread) & (dp > 0)
    mixed = positional[rows[a], cols[a]] | positional[rows[b], cols[b]]
    if mixed.any():  # a pair with a position-only hypothesis: its direction must agree with the rotation
        slack = 3 * conf.rotation_bandwidth_deg + np.degrees(np.arctan2(
            conf.sigma_reach * np.hypot(sigma[rows[a], cols[a]], sigma[rows[b], cols[b]]), dp))  # fmt: skip
        turn = np.abs(wrap_deg(_bearing_deg(dp_vec) - _bearing_deg(dq_vec) - phi_deg))
        ok &= ~mixed | (turn <= slack)
    if ok.sum() < 1:
        return "no image pair fixes the scale (centres coincide or hypotheses are identical)"
    log_s = np.log(dp[ok] / dq[ok])
    # long baselines fix the scale best: a pair's vote counts with its squared baseline
    pair_w = (weights[rows[a], cols[a]] * weights[rows[b], cols[b]])[ok] * (dq[ok] / spread) ** 2
    return [float(np.exp(v)) for v in _linear_modes(log_s, pair_w, conf.log_scale_bandwidth, conf.scale_candidates)]


def _pair_rotation_votes(q: np.ndarray, p: np.ndarray, positional: np.ndarray, rank_w: np.ndarray,
                         kernel_m: np.ndarray, spread: float,
                         conf: ConsensusConfig) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The rotation votes of pairs of position-only hypotheses (module docstring): (votes deg, weights)."""
    rows, cols = np.nonzero(positional)
    a, b = _pairs(rows, conf.max_scale_pairs, conf.seed + 1)
    dq_vec = q[rows[b]] - q[rows[a]]
    dp_vec = p[rows[b], cols[b]] - p[rows[a], cols[a]]
    dq, dp = np.linalg.norm(dq_vec, axis=1), np.linalg.norm(dp_vec, axis=1)
    ok = (dq > 0.05 * spread) & (dp > 0)
    a, b, dq_vec, dp_vec, dp = a[ok], b[ok], dq_vec[ok], dp_vec[ok], dp[ok]
    if len(a) == 0:
        return np.zeros(0), np.zeros(0)
    votes = wrap_deg(_bearing_deg(dp_vec) - _bearing_deg(dq_vec))
    direction_sigma_deg = np.degrees(np.hypot(kernel_m[rows[a], cols[a]], kernel_m[rows[b], cols[b]]) / dp)
    bw = conf.rotation_bandwidth_deg
    w = rank_w[rows[a], cols[a]] * rank_w[rows[b], cols[b]] * bw**2 / (bw**2 + direction_sigma_deg**2)
    return votes, w * len(np.unique(rows[np.concatenate([a, b])])) / w.sum()


def _origin_mode(votes: np.ndarray, weights: np.ndarray, bandwidth: float, fine: bool = True) -> np.ndarray:
    """2-D KDE mode: the densest cell of a binned KDE (cells of bandwidth / 2), then mean shift; not
    ``fine``: the densest cell of bandwidth-sized cells alone (to compare candidate scales quickly)."""
    step = bandwidth / 2 if fine else bandwidth
    lo = votes.min(axis=0) - 3 * bandwidth
    cells = np.floor((votes - lo) / step).astype(int)
    shape = cells.max(axis=0) + int(np.ceil(6 * bandwidth / step)) + 1
    if np.prod(shape) > 4_000_000:  # a huge spread: coarser cells keep the grid small
        step = float(np.sqrt(np.prod(shape) / 4_000_000)) * step
        cells = np.floor((votes - lo) / step).astype(int)
        shape = cells.max(axis=0) + 7
    grid = np.zeros(tuple(shape))
    np.add.at(grid, (cells[:, 0], cells[:, 1]), weights)
    density = gaussian_filter(grid, bandwidth / step, mode="constant", truncate=3.0)
    i, j = np.unravel_index(int(np.argmax(density)), density.shape)
    mode = lo + (np.array([i, j]) + 0.5) * step
    for _ in range(20 if fine else 0):  # mean shift from the densest cell
        k = weights * np.exp(-0.5 * ((votes - mode) ** 2).sum(axis=1) / bandwidth**2)
        if k.sum() <= 0:
            break
        new = (k[:, None] * votes).sum(axis=0) / k.sum()
        if np.hypot(*(new - mode)) < 1e-3 * bandwidth:
            mode = new
            break
        mode = new
    return mode


def _refit(q: np.ndarray, p: np.ndarray, phi_deg: np.ndarray, weights: np.ndarray, kernel_m: np.ndarray,
           conf: ConsensusConfig) -> Similarity:  # fmt: skip
    """Weighted least-squares 4-DoF similarity from inlier positions, with the yaw combined (by inverse
    variance) with the inliers' heading votes (NaN for position-only ones): on a nearly straight walk
    positions pin the yaw poorly, headings do."""
    fit = fit_similarity(q, p, weights=weights)
    yaw_positions = float(np.degrees(np.arctan2(fit.rotation[0, 1], fit.rotation[0, 0])))
    headed = np.isfinite(phi_deg)
    if not headed.any():
        return fit
    yaw_headings = mean_angle_deg(phi_deg[headed])
    spread_m = fit.scale * float(np.sqrt(((q - q.mean(axis=0)) ** 2).sum(axis=1).mean()))
    position_m = float(np.sqrt(np.mean(kernel_m**2)))
    var_positions = np.degrees(position_m / max(spread_m, 1e-9)) ** 2 / len(q)
    var_headings = conf.rotation_bandwidth_deg**2 / int(headed.sum())
    w = var_headings / (var_positions + var_headings)
    yaw = yaw_headings + w * float(wrap_deg(yaw_positions - yaw_headings))
    rotated = Similarity.from_yaw(fit.scale, yaw, np.zeros(2))
    mean_q, mean_p = (weights @ q) / weights.sum(), (weights @ p) / weights.sum()
    return Similarity.from_yaw(fit.scale, yaw, mean_p - rotated.apply(mean_q))


def nearest_within(dist: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """(N,) per image the hypothesis nearest relative to its reach, if within it, else -1."""
    relative = dist / reach
    return np.where(relative.min(axis=1) <= 1.0, relative.argmin(axis=1), -1)


def consensus(xy_level: np.ndarray, yaw_level_deg: np.ndarray, hyps: Hypotheses,
              conf: ConsensusConfig | None = None) -> ConsensusResult:  # fmt: skip
    """The submodel's similarity to ENU by KDE consensus of its hypotheses (see the module docstring)."""
    conf = conf or ConsensusConfig()
    q = np.asarray(xy_level, float)
    alpha = np.asarray(yaw_level_deg, float)
    p, h = np.asarray(hyps.east_north_m, float), np.asarray(hyps.heading_deg, float)
    n, k = h.shape
    valid = np.isfinite(p).all(axis=-1) & np.isfinite(q).all(axis=-1)[:, None] & np.isfinite(alpha)[:, None]
    positional = valid & ~np.isfinite(h)
    headed = valid & ~positional
    bw = conf.origin_bandwidth_m
    kernel_m = np.sqrt(bw**2 + hyps.sigma**2)  # (N, K) each hypothesis' kernel
    rank_w = np.where(valid, hyps.prior_weight(conf.rank_weight_decay), 0.0)
    weights = rank_w * (bw / kernel_m) ** 2  # in the densities
    fit_weights = rank_w * (bw / np.where(hyps.sigma > 0, hyps.sigma, bw)) ** 2  # in the least squares
    reach = hyps.reach_m(conf.inlier_delta_m, conf)
    images_with_votes = int(valid.any(axis=1).sum())
    if images_with_votes < conf.min_inliers:
        return _failed(n, f"only {images_with_votes} image(s) with finite hypotheses and poses")

    # 1.-3. rotation, scale and origin: every candidate rotation with its candidate scales; the pair whose
    # origin gathers the most images wins
    phi = wrap_deg(np.where(headed, h - alpha[:, None], 0.0))
    spread = float(np.sqrt(((q[np.isfinite(q).all(axis=1)] - np.nanmean(q, axis=0)) ** 2).sum(axis=1).mean()))
    rotation_votes, rotation_weights = phi[headed], weights[headed]
    if positional.any():
        pair_votes, pair_weights = _pair_rotation_votes(q, p, positional, rank_w, kernel_m, spread, conf)
        rotation_votes = np.concatenate([rotation_votes, pair_votes])
        rotation_weights = np.concatenate([rotation_weights, pair_weights])
    if len(rotation_votes) == 0:
        return _failed(n, "no hypothesis or pair of them votes for the rotation")
    best: tuple | None = None
    failure = ""
    for phi_c, density_c in _circular_modes_deg(rotation_votes, rotation_weights, conf.rotation_bandwidth_deg,
                                                conf.rotation_candidates, conf.rotation_min_fraction):  # fmt: skip
        agree_c = positional | (headed & (np.abs(wrap_deg(phi - phi_c)) <= 3 * conf.rotation_bandwidth_deg))
        scales = _scale_votes(q, p, weights, agree_c, spread, conf, phi_c, positional, hyps.sigma)
        if isinstance(scales, str):
            failure = failure or scales
            continue
        rot = Similarity.from_yaw(1.0, phi_c, np.zeros(2)).rotation
        for s_vote in scales:
            t_c = p - s_vote * (q @ rot.T)[:, None, :]
            o = _origin_mode(t_c[agree_c], weights[agree_c], bw, fine=False)
            d = np.where(agree_c, np.linalg.norm(t_c - o, axis=-1), np.inf)
            support = float((rank_w * np.exp(-0.5 * (d / kernel_m) ** 2)).max(axis=1).sum())
            if best is None or support > best[0]:
                best = (support, phi_c, density_c, agree_c, s_vote, t_c)
    if best is None:
        return _failed(n, failure)
    _, phi_star, rotation_density, agree, s_star, t = best
    assert isinstance(t, np.ndarray)
    origin = _origin_mode(t[agree], weights[agree], bw)
    chosen = nearest_within(np.where(agree, np.linalg.norm(t - origin, axis=-1), np.inf), reach)

    # 4. refine on the inliers
    sim = Similarity.from_yaw(s_star, phi_star, origin)
    for _ in range(conf.refine_iterations):
        idx = np.nonzero(chosen >= 0)[0]
        if len(idx) < conf.min_inliers:
            break
        pick = (idx, chosen[idx])
        sim = _refit(q[idx], p[pick], h[pick] - alpha[idx], fit_weights[pick], kernel_m[pick], conf)
        chosen = nearest_within(hypothesis_residuals_m(sim, q, alpha, hyps, 3 * conf.rotation_bandwidth_deg), reach)

    # 5. confidence at the refined consensus
    distance = np.where(valid, np.linalg.norm(p - sim.apply(q)[:, None, :], axis=-1), np.inf)
    backing = np.where(valid, rank_w * np.exp(-0.5 * (distance / kernel_m) ** 2), 0.0)
    confidence = float(backing.max(axis=1).sum() / n)
    n_inliers = int((chosen >= 0).sum())
    reliable = confidence >= conf.min_confidence and n_inliers >= conf.min_inliers
    reason = "ok" if reliable else (
        f"unreliable: confidence {confidence:.2f} < {conf.min_confidence}" if confidence < conf.min_confidence
        else f"unreliable: {n_inliers} inliers < {conf.min_inliers}")  # fmt: skip
    diagnostics = {"rotation_vote_deg": phi_star, "rotation_density": rotation_density, "scale_vote": s_star,
                   "origin_vote": origin.tolist(), "n_inliers": n_inliers,
                   "inlier_fraction": n_inliers / n}  # fmt: skip
    return ConsensusResult(sim, chosen, confidence, reliable, reason, diagnostics)
