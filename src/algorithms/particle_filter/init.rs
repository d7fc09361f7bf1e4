//! Initial particle sets: around a known pose, or uniform over the map's free cells.

use super::ParticleSet;
use crate::geometry::Pose2;
use rand::{Rng, RngExt};
use rand_distr::StandardNormal;
use std::f32::consts::PI;

/// The free cells of a map, where a lost robot may be: cell centres (m) and the cell size.
#[derive(Clone, Copy, Debug)]
pub struct FreeCells<'a> {
    /// Centre of each free cell, (x, y) in m.
    pub centres_m: &'a [[f32; 2]],
    /// Cell side, m.
    pub cell_size_m: f32,
}

impl FreeCells<'_> {
    /// A pose uniform over the free cells (uniform within the drawn cell) with a uniform
    /// heading; `None` if there are no cells or the drawn cell or the cell size is not finite.
    pub fn sample(&self, rng: &mut impl Rng) -> Option<(f32, f32, f32)> {
        if self.centres_m.is_empty() || !self.cell_size_m.is_finite() {
            return None;
        }
        let [cx, cy] = self.centres_m[rng.random_range(0..self.centres_m.len())];
        let half = 0.5 * self.cell_size_m.abs();
        let x = cx + half * rng.random_range(-1.0f32..1.0);
        let y = cy + half * rng.random_range(-1.0f32..1.0);
        let theta = rng.random_range(-PI..PI);
        (x.is_finite() && y.is_finite()).then_some((x, y, theta))
    }
}

/// Replaces the set by `count` particles uniform over `free` with uniform headings (global
/// localisation). Draws that hit a non-finite cell are dropped, so the set may be smaller.
pub fn init_global(set: &mut ParticleSet, free: &FreeCells, count: usize, rng: &mut impl Rng) {
    set.clear();
    set.reserve(count);
    for _ in 0..count {
        if let Some((x, y, theta)) = free.sample(rng) {
            set.push_pose(x, y, theta);
        }
    }
    set.set_uniform_weights();
}

/// Replaces the set by `count` particles drawn around `pose` with independent normal noise
/// (standard deviations in m and rad; non-finite or negative ones count as 0). A non-finite
/// pose leaves the set empty.
pub fn init_around(
    set: &mut ParticleSet,
    pose: &Pose2,
    std_xy_m: f64,
    std_theta_rad: f64,
    count: usize,
    rng: &mut impl Rng,
) {
    set.clear();
    let sane = |s: f64| if s.is_finite() && s > 0.0 { s } else { 0.0 };
    let (sxy, sth) = (sane(std_xy_m), sane(std_theta_rad));
    set.reserve(count);
    for _ in 0..count {
        let nx: f64 = rng.sample(StandardNormal);
        let ny: f64 = rng.sample(StandardNormal);
        let nt: f64 = rng.sample(StandardNormal);
        if !set.push_pose(
            (pose.x_m + sxy * nx) as f32,
            (pose.y_m + sxy * ny) as f32,
            crate::geometry::wrap_angle(pose.theta_rad + sth * nt) as f32,
        ) {
            break;
        }
    }
    set.set_uniform_weights();
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn global_init_covers_the_free_cells_only() {
        let centres = [[0.025f32, 0.025], [1.025, 2.025]];
        let free = FreeCells {
            centres_m: &centres,
            cell_size_m: 0.05,
        };
        let mut set = ParticleSet::new();
        init_global(&mut set, &free, 2000, &mut ChaCha8Rng::seed_from_u64(1));
        assert_eq!(set.len(), 2000);
        let mut in_second = 0;
        for i in 0..set.len() {
            let (x, y) = (set.xs()[i], set.ys()[i]);
            let near = |c: [f32; 2]| (x - c[0]).abs() <= 0.025 && (y - c[1]).abs() <= 0.025;
            assert!(near(centres[0]) || near(centres[1]), "({x}, {y})");
            in_second += usize::from(near(centres[1]));
        }
        assert!((900..1100).contains(&in_second), "{in_second}");
        let (lo, hi) = set
            .thetas()
            .iter()
            .fold((0f32, 0f32), |(lo, hi), &t| (lo.min(t), hi.max(t)));
        assert!(lo < -3.0 && hi > 3.0, "headings span [-pi, pi): {lo} {hi}");
        init_global(
            &mut set,
            &FreeCells {
                centres_m: &[],
                cell_size_m: 0.05,
            },
            10,
            &mut ChaCha8Rng::seed_from_u64(1),
        );
        assert!(set.is_empty());
    }

    #[test]
    fn around_a_pose() {
        let mut set = ParticleSet::new();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        init_around(
            &mut set,
            &Pose2::new(1.0, 2.0, 3.1),
            0.1,
            0.2,
            5000,
            &mut rng,
        );
        assert_eq!(set.len(), 5000);
        let mean_x = set.xs().iter().map(|&v| f64::from(v)).sum::<f64>() / 5000.0;
        assert!((mean_x - 1.0).abs() < 0.01, "{mean_x}");
        assert!(set.thetas().iter().all(|t| (-PI..PI).contains(t)));
        let nan = Pose2 {
            x_m: f64::NAN,
            ..Pose2::default()
        };
        init_around(&mut set, &nan, 0.1, 0.2, 10, &mut rng);
        assert!(set.is_empty());
    }
}
