//! The `mcl` estimator: Monte Carlo localization on a known map (`--map`), started at the
//! start pose or spread over the map's free cells (`--init global`), with augmented MCL's
//! random injection when the fit drops.

use super::particle_filter::{ParticleFilterRole, add_particle_filter};
use super::{EstimatorCapabilities, EstimatorNeeds, EstimatorPlugin, EstimatorSetup};
use bevy_ecs::prelude::*;

/// Monte Carlo localization on a known map.
pub struct Mcl;

impl EstimatorPlugin for Mcl {
    fn name(&self) -> &'static str {
        "mcl"
    }

    fn about(&self) -> &'static str {
        "Monte Carlo localization on a known map (--map)"
    }

    fn needs(&self) -> EstimatorNeeds {
        EstimatorNeeds {
            known_map: true,
            global_init: true,
        }
    }

    fn capabilities(&self) -> EstimatorCapabilities {
        EstimatorCapabilities {
            builds_map: false,
            has_map: true,
            particle_filter: true,
        }
    }

    fn build(&self, world: &mut World, schedule: &mut Schedule, setup: &EstimatorSetup) {
        add_particle_filter(
            world,
            schedule,
            setup,
            ParticleFilterRole::KnownMap,
            setup.known_map.cloned(),
            setup.init,
        );
    }
}
