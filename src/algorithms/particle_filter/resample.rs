//! Resampling: low-variance (systematic) selection when the effective sample size drops, a
//! KLD-adaptive particle count (Fox 2003) and augmented-MCL random injection
//! (Probabilistic Robotics 8.3).

use super::bins::{bin_of, pack_bin};
use super::{FreeCells, ParticleSet, init_global};
use crate::config::Checker;
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

/// When and how to resample.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ResamplingParams {
    /// Resample when the effective sample size falls below this fraction of the count.
    pub ess_threshold_fraction: f64,
    /// Fewest particles KLD sampling may choose (also the count a refill starts with).
    pub min_particles: usize,
    /// Most particles KLD sampling may choose.
    pub max_particles: usize,
    /// KLD bound: the largest tolerated divergence between the sample and the belief.
    pub kld_epsilon: f64,
    /// KLD bound: upper standard-normal quantile z_(1-delta) (2.326: delta = 0.01).
    pub kld_z: f64,
    /// KLD bin side in x and y, m.
    pub kld_bin_xy_m: f64,
    /// KLD bin size in heading, rad.
    pub kld_bin_theta_rad: f64,
    /// Smoothing of the long-term mean likelihood (alpha_slow, per scan).
    pub recovery_alpha_slow: f64,
    /// Smoothing of the short-term mean likelihood (alpha_fast, per scan; > alpha_slow).
    pub recovery_alpha_fast: f64,
}

impl Default for ResamplingParams {
    fn default() -> Self {
        Self {
            ess_threshold_fraction: 0.5,
            min_particles: 200,
            max_particles: 5000,
            kld_epsilon: 0.05,
            kld_z: 2.326,
            kld_bin_xy_m: 0.1,
            kld_bin_theta_rad: 10f64.to_radians(),
            recovery_alpha_slow: 0.001,
            recovery_alpha_fast: 0.1,
        }
    }
}

impl ResamplingParams {
    /// Range checks, reported as `prefix.field`.
    pub fn check(&self, checker: &mut Checker, prefix: &str) {
        let field = |name: &str| format!("{prefix}.{name}");
        checker.range(
            &field("ess_threshold_fraction"),
            self.ess_threshold_fraction,
            0.0,
            1.0,
        );
        checker.require(
            &field("min_particles"),
            self.min_particles >= 1,
            "must be >= 1",
        );
        checker.require(
            &field("max_particles"),
            self.max_particles >= self.min_particles && self.max_particles <= 10_000_000,
            "must be in min_particles..=10000000",
        );
        checker.range(&field("kld_epsilon"), self.kld_epsilon, 1e-6, 1.0);
        checker.range(&field("kld_z"), self.kld_z, 0.0, 10.0);
        checker.range(&field("kld_bin_xy_m"), self.kld_bin_xy_m, 1e-3, 10.0);
        checker.range(
            &field("kld_bin_theta_rad"),
            self.kld_bin_theta_rad,
            1e-3,
            7.0,
        );
        checker.range(
            &field("recovery_alpha_slow"),
            self.recovery_alpha_slow,
            0.0,
            1.0,
        );
        checker.range(
            &field("recovery_alpha_fast"),
            self.recovery_alpha_fast,
            0.0,
            1.0,
        );
        checker.require(
            &field("recovery_alpha_fast"),
            self.recovery_alpha_fast >= self.recovery_alpha_slow,
            "must be >= recovery_alpha_slow",
        );
    }
}

/// Augmented MCL's short- and long-term averages of the scan fit (the sensor update's
/// `mean_beam_likelihood`). When the short-term average falls below the long-term one the
/// filter is probably wrong, and resampling replaces a fraction `1 - w_fast / w_slow` of the
/// particles by random ones.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RecoveryAverages {
    /// Long-term average (0: nothing observed yet).
    pub w_slow: f64,
    /// Short-term average.
    pub w_fast: f64,
}

impl RecoveryAverages {
    /// Folds in one scan's mean likelihood; non-finite or negative values are ignored. The
    /// first observation sets both averages (starting them at 0, as the book does, would
    /// suppress injection for the first 1 / alpha_slow scans).
    pub fn observe(&mut self, mean_likelihood: f64, params: &ResamplingParams) {
        if !(mean_likelihood.is_finite() && mean_likelihood >= 0.0) {
            return;
        }
        if self.w_slow <= 0.0 || !self.w_slow.is_finite() || !self.w_fast.is_finite() {
            *self = Self {
                w_slow: mean_likelihood,
                w_fast: mean_likelihood,
            };
            return;
        }
        let a_slow = params.recovery_alpha_slow.clamp(0.0, 1.0);
        let a_fast = params.recovery_alpha_fast.clamp(0.0, 1.0);
        self.w_slow += a_slow * (mean_likelihood - self.w_slow);
        self.w_fast += a_fast * (mean_likelihood - self.w_fast);
    }

    /// Probability that a resampled particle is replaced by a random one:
    /// `max(0, 1 - w_fast / w_slow)`, in [0, 1].
    pub fn injection_probability(&self) -> f64 {
        if !(self.w_slow > 0.0 && self.w_fast.is_finite() && self.w_slow.is_finite()) {
            return 0.0;
        }
        (1.0 - self.w_fast / self.w_slow).clamp(0.0, 1.0)
    }
}

/// Effective sample size `1 / sum(w^2)` of the normalised weights (0 for an empty set).
pub fn effective_sample_size(set: &ParticleSet) -> f64 {
    let sum_sq: f64 = set.log_weights.iter().map(|lw| (2.0 * lw).exp()).sum();
    if sum_sq > 0.0 { 1.0 / sum_sq } else { 0.0 }
}

/// Fox's KLD bound: the number of samples such that, with probability 1 - delta, the
/// divergence between the sample-based and the true belief over `occupied_bins` bins is at
/// most `epsilon` (Wilson-Hilferty approximation of the chi-square quantile; `z` is the
/// upper 1 - delta standard normal quantile). 1 for a single bin.
pub fn kld_particle_count(occupied_bins: usize, epsilon: f64, z: f64) -> f64 {
    if occupied_bins < 2 || epsilon.is_nan() || epsilon <= 0.0 {
        return 1.0;
    }
    let k1 = (occupied_bins - 1) as f64;
    let b = 2.0 / (9.0 * k1);
    let c = 1.0 - b + b.sqrt() * z;
    k1 / (2.0 * epsilon) * c * c * c
}

/// What a resampling call did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ResampleReport {
    /// Whether the set was resampled (or refilled).
    pub resampled: bool,
    /// Effective sample size before resampling.
    pub effective_sample_size: f64,
    /// KLD bins occupied by the surviving particles (0 when not resampled).
    pub occupied_bins: usize,
    /// Particle count after the call.
    pub particles: usize,
    /// Particles replaced by random ones from the free cells.
    pub injected: usize,
}

/// Fills `set.weights` with the normalised weights; returns their sum.
fn fill_weights(set: &mut ParticleSet) -> f64 {
    set.weights.clear();
    set.weights
        .extend(set.log_weights.iter().map(|lw| lw.exp()));
    set.weights.iter().sum()
}

/// Systematic selection: `count` evenly spaced pointers, offset `u0` (in [0, 1)) of a
/// spacing, through the cumulative weights; calls `emit` with each selected index, in
/// increasing order. A particle of weight w is selected floor or ceil of `count * w / total`
/// times.
fn systematic(weights: &[f64], total: f64, count: usize, u0: f64, mut emit: impl FnMut(usize)) {
    let Some(&first) = weights.first() else {
        return;
    };
    let step = total / count as f64;
    let last = weights.len() - 1;
    let (mut i, mut cumulative) = (0, first);
    for j in 0..count {
        let pointer = (u0 + j as f64) * step;
        while cumulative < pointer && i < last {
            i += 1;
            cumulative += weights[i];
        }
        emit(i);
    }
}

/// Replaces the set by `count` particles selected systematically by weight, each with a
/// chance `inject_probability` of being replaced by a random pose from `free`; weights
/// become uniform. Returns the number injected.
fn resample_into(
    set: &mut ParticleSet,
    total: f64,
    count: usize,
    u0: f64,
    inject_probability: f64,
    free: Option<&FreeCells>,
    rng: &mut impl Rng,
) -> usize {
    let ParticleSet {
        xs,
        ys,
        thetas,
        next_xs,
        next_ys,
        next_thetas,
        weights,
        ..
    } = set;
    next_xs.clear();
    next_ys.clear();
    next_thetas.clear();
    systematic(weights, total, count, u0, |i| {
        next_xs.push(xs[i]);
        next_ys.push(ys[i]);
        next_thetas.push(thetas[i]);
    });
    let mut injected = 0;
    if let Some(free) = free.filter(|_| inject_probability > 0.0) {
        for j in 0..next_xs.len() {
            if rng.random::<f64>() < inject_probability
                && let Some((x, y, theta)) = free.sample(rng)
            {
                next_xs[j] = x;
                next_ys[j] = y;
                next_thetas[j] = theta;
                injected += 1;
            }
        }
    }
    std::mem::swap(xs, next_xs);
    std::mem::swap(ys, next_ys);
    std::mem::swap(thetas, next_thetas);
    let n = set.xs.len();
    set.log_weights.resize(n, 0.0);
    set.log_likelihoods.resize(n, 0.0);
    set.set_uniform_weights();
    injected
}

/// Replaces the set by `count` particles chosen by low-variance (systematic) resampling;
/// weights become uniform. Nothing happens to an empty set or for `count == 0`.
pub fn systematic_resample(set: &mut ParticleSet, count: usize, rng: &mut impl Rng) {
    if set.is_empty() || count == 0 {
        return;
    }
    let total = fill_weights(set);
    let u0 = rng.random::<f64>();
    resample_into(set, total, count, u0, 0.0, None, rng);
}

/// One resampling decision. The set is resampled when its effective sample size is below
/// `ess_threshold_fraction` of its count, or when augmented MCL wants to inject (the
/// injection probability of `recovery` is positive). The new count is Fox's KLD bound for
/// the number of bins occupied by the particles that survive a systematic selection at the
/// current count, clamped to `[min_particles, max_particles]`; then the set is resampled
/// systematically to that count, each new particle replaced by a random pose from `free`
/// with the injection probability. An empty set is refilled uniformly from `free` with
/// `min_particles` particles.
pub fn resample_if_needed(
    set: &mut ParticleSet,
    params: &ResamplingParams,
    recovery: &RecoveryAverages,
    free: Option<&FreeCells>,
    rng: &mut impl Rng,
) -> ResampleReport {
    let max_particles = params.max_particles.max(1);
    let min_particles = params.min_particles.clamp(1, max_particles);
    if set.is_empty() {
        let Some(free) = free else {
            return ResampleReport::default();
        };
        init_global(set, free, min_particles, rng);
        return ResampleReport {
            resampled: true,
            particles: set.len(),
            injected: set.len(),
            ..Default::default()
        };
    }
    let n = set.len();
    let ess = effective_sample_size(set);
    let inject_probability = recovery.injection_probability();
    let wants_injection = inject_probability > 0.0 && free.is_some();
    if ess >= params.ess_threshold_fraction * n as f64 && !wants_injection {
        return ResampleReport {
            effective_sample_size: ess,
            particles: n,
            ..Default::default()
        };
    }
    let total = fill_weights(set);
    let u0 = rng.random::<f64>();
    // Count the bins of the survivors (each selected particle once).
    let (bin_xy, bin_theta) = (params.kld_bin_xy_m, params.kld_bin_theta_rad);
    set.bins.reset(n);
    {
        let ParticleSet {
            xs,
            ys,
            thetas,
            weights,
            bins,
            ..
        } = set;
        let mut previous = usize::MAX;
        systematic(weights, total, n, u0, |i| {
            if i != previous {
                previous = i;
                bins.add(
                    pack_bin(
                        bin_of(f64::from(xs[i]), bin_xy),
                        bin_of(f64::from(ys[i]), bin_xy),
                        bin_of(f64::from(thetas[i]), bin_theta),
                    ),
                    0.0,
                );
            }
        });
    }
    let occupied_bins = set.bins.len();
    let bound = kld_particle_count(occupied_bins, params.kld_epsilon, params.kld_z).ceil();
    let count = if bound.is_finite() {
        (bound as usize).clamp(min_particles, max_particles)
    } else {
        max_particles
    };
    let injected = resample_into(set, total, count, u0, inject_probability, free, rng);
    ResampleReport {
        resampled: true,
        effective_sample_size: ess,
        occupied_bins,
        particles: set.len(),
        injected,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// A set of `weights.len()` particles at x = index, with the given (unnormalised) weights.
    fn weighted(weights: &[f64]) -> ParticleSet {
        let mut set = ParticleSet::from_poses((0..weights.len()).map(|i| (i as f32, 0.0, 0.0)));
        set.log_weights = weights.iter().map(|w| w.ln()).collect();
        set.normalise_log_weights();
        set
    }

    #[test]
    fn systematic_copies_are_within_one_of_the_expectation() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let raw: Vec<f64> = (0..97).map(|i| 1.0 + ((i * 37) % 11) as f64).collect();
        let total: f64 = raw.iter().sum();
        for count in [50, 97, 300] {
            for _ in 0..20 {
                let mut set = weighted(&raw);
                systematic_resample(&mut set, count, &mut rng);
                assert_eq!(set.len(), count);
                let mut copies = vec![0usize; raw.len()];
                for &x in set.xs() {
                    copies[x as usize] += 1;
                }
                for (i, &c) in copies.iter().enumerate() {
                    let expected = count as f64 * raw[i] / total;
                    assert!(
                        (c as f64 - expected).abs() < 1.0 + 1e-9,
                        "particle {i}: {c} copies, expected {expected}"
                    );
                }
                let sum: f64 = set.log_weights().iter().map(|w| w.exp()).sum();
                assert!((sum - 1.0).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn kld_bound_grows_with_the_spread() {
        let p = ResamplingParams::default();
        let counts: Vec<f64> = [1, 2, 10, 100, 1000]
            .iter()
            .map(|&k| kld_particle_count(k, p.kld_epsilon, p.kld_z))
            .collect();
        assert!(counts.windows(2).all(|w| w[1] > w[0]), "{counts:?}");
        // Fox 2003, k = 100, epsilon 0.05, z = 2.326: about 1350 samples.
        assert!((counts[3] - 1350.0).abs() < 20.0, "{}", counts[3]);

        // Through resampling: a tight cloud gets fewer particles than a wide one.
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut count_for = |spread: f32| {
            let poses = (0..3000).map(|i| {
                let f = i as f32 / 3000.0;
                (
                    spread * (f * 97.0).sin(),
                    spread * (f * 89.0).cos(),
                    spread * (f * 7.0).sin(),
                )
            });
            let mut set = ParticleSet::from_poses(poses);
            set.log_weights[0] += 5.0; // force ESS below the threshold
            set.log_weights[1] += 5.0;
            set.normalise_log_weights();
            let params = ResamplingParams {
                ess_threshold_fraction: 1.0,
                ..p
            };
            resample_if_needed(
                &mut set,
                &params,
                &RecoveryAverages::default(),
                None,
                &mut rng,
            )
        };
        let tight = count_for(0.05);
        let wide = count_for(2.0);
        assert!(tight.resampled && wide.resampled);
        assert!(
            wide.occupied_bins > 10 * tight.occupied_bins.max(1),
            "{tight:?} {wide:?}"
        );
        assert!(wide.particles > tight.particles, "{tight:?} {wide:?}");
        assert_eq!(tight.particles, p.min_particles);
    }

    #[test]
    fn high_ess_skips_resampling_and_low_ess_resamples() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let p = ResamplingParams::default();
        let mut set = weighted(&[1.0; 300]);
        let r = resample_if_needed(&mut set, &p, &RecoveryAverages::default(), None, &mut rng);
        assert!(!r.resampled && (r.effective_sample_size - 300.0).abs() < 1e-6);
        let mut raw = vec![1e-6; 300];
        raw[7] = 1.0;
        let mut set = weighted(&raw);
        let r = resample_if_needed(&mut set, &p, &RecoveryAverages::default(), None, &mut rng);
        assert!(r.resampled && r.effective_sample_size < 2.0);
        assert_eq!(r.occupied_bins, 1);
        assert!(set.xs().iter().all(|&x| x == 7.0));
    }

    #[test]
    fn augmented_mcl_injects_when_the_fast_average_drops() {
        let p = ResamplingParams::default();
        let mut recovery = RecoveryAverages::default();
        for _ in 0..200 {
            recovery.observe(2.0, &p);
        }
        assert_eq!(recovery.injection_probability(), 0.0);
        let centres = [[5.0f32, 5.0]];
        let free = FreeCells {
            centres_m: &centres,
            cell_size_m: 0.05,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut set = weighted(&[1.0; 1000]);
        let r = resample_if_needed(&mut set, &p, &recovery, Some(&free), &mut rng);
        assert_eq!(r.injected, 0);
        // Kidnapped: the fit collapses.
        for _ in 0..10 {
            recovery.observe(0.5, &p);
        }
        let prob = recovery.injection_probability();
        assert!(prob > 0.4, "{prob}");
        let r = resample_if_needed(&mut set, &p, &recovery, Some(&free), &mut rng);
        assert!(r.resampled);
        let fraction = r.injected as f64 / r.particles as f64;
        assert!((fraction - prob).abs() < 0.06, "{fraction} vs {prob}");
        // The resampled particles have y = 0, the injected ones y near 5.
        let near_free = set
            .ys()
            .iter()
            .filter(|&&y| (y - 5.0).abs() <= 0.025)
            .count();
        assert_eq!(near_free, r.injected);
        // It recovers: a good fit again stops injection.
        for _ in 0..30 {
            recovery.observe(3.0, &p);
        }
        assert_eq!(recovery.injection_probability(), 0.0);
    }

    #[test]
    fn empty_set_is_refilled_from_free_cells() {
        let mut set = ParticleSet::new();
        let p = ResamplingParams::default();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let r = resample_if_needed(&mut set, &p, &RecoveryAverages::default(), None, &mut rng);
        assert!(!r.resampled && set.is_empty());
        let centres = [[0.0f32, 0.0]];
        let free = FreeCells {
            centres_m: &centres,
            cell_size_m: 0.05,
        };
        let r = resample_if_needed(
            &mut set,
            &p,
            &RecoveryAverages::default(),
            Some(&free),
            &mut rng,
        );
        assert!(r.resampled && set.len() == p.min_particles);
        systematic_resample(&mut ParticleSet::new(), 10, &mut rng);
    }
}
