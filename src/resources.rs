//! Resources shared by every stage: the clock, the run's seed and its random streams.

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

/// The run's `--seed`. Every random stream of the run is derived from it (see
/// [`stream_rng`]); plugins read it to seed their own stream.
#[derive(Resource, Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct RunSeed(pub u64);

/// An independent ChaCha8 stream of the run seeded with `seed`, chosen by `stream_name`.
///
/// Each consumer (the simulator, each estimator) draws from its own stream, so the number of
/// draws one makes (say, a particle count) never shifts the numbers another sees: with one
/// seed, the simulated world is the same whatever the estimator does. The name picks the
/// ChaCha stream (its 64-bit nonce) through FNV-1a, which, unlike std's hasher, is fixed
/// across platforms and Rust versions. ChaCha8 is portable too, so a seed reproduces a run
/// bit for bit anywhere.
pub fn stream_rng(seed: u64, stream_name: &str) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(fnv1a_64(stream_name.as_bytes()));
    rng
}

/// FNV-1a, 64 bits.
fn fnv1a_64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |hash, &b| {
        (hash ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The estimator's own random stream (stream name `estimator/<kind>`), inserted by the core
/// plugin. Only estimators draw from it.
#[derive(Resource, Debug)]
pub struct EstimatorRng(pub ChaCha8Rng);

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn streams_differ_by_name_and_seed_and_repeat_exactly() {
        let draw = |seed, name| -> Vec<u64> {
            let mut rng = stream_rng(seed, name);
            (0..4).map(|_| rng.random::<u64>()).collect()
        };
        assert_eq!(draw(1, "sim"), draw(1, "sim"));
        assert_ne!(draw(1, "sim"), draw(1, "estimator/odometry"));
        assert_ne!(draw(1, "sim"), draw(2, "sim"));
        // Known FNV-1a vectors: the stream ids must not change between builds.
        assert_eq!(fnv1a_64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a_64(b"a"), 0xaf63_dc4c_8601_ec8c);
    }
}
