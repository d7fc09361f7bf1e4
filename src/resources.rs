//! Resources shared by every stage: the clock and the random number generator.

use bevy_ecs::prelude::Resource;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The schedule's only source of time. The simulator advances it by a fixed step; the
/// hardware plugin from the wall clock.
#[derive(Resource, Clone, Copy, Debug, PartialEq)]
pub struct Clock {
    /// Time since start, s.
    pub now_s: f64,
    /// Nominal control period, s.
    pub period_s: f64,
    /// Ticks run so far.
    pub tick: u64,
}

impl Clock {
    /// A clock at 0 with the given period.
    pub fn new(period_s: f64) -> Self {
        Self {
            now_s: 0.0,
            period_s,
            tick: 0,
        }
    }
}

/// The one seeded random number generator: every random draw in a run comes from it, in
/// schedule order, so the same seed reproduces a run bit for bit. ChaCha8 is portable across
/// platforms.
#[derive(Resource, Debug)]
pub struct RobotRng(pub ChaCha8Rng);

impl RobotRng {
    /// A generator from a seed.
    pub fn seeded(seed: u64) -> Self {
        Self(ChaCha8Rng::seed_from_u64(seed))
    }
}
