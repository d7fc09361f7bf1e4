//! `slam.ron`: the particle filter, its start and the mapper.

use crate::config::{Checker, ConfigFile};
use bevy_ecs::prelude::Resource;
use serde::{Deserialize, Serialize};

/// How the particle filter starts under `--estimator mcl`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LocalizationParams {
    /// Particles of a filter started at a known pose (SLAM, `--init pose`).
    pub tracking_particles: usize,
    /// Spread of a filter started at a known pose: position, m.
    pub start_std_xy_m: f64,
    /// ... and heading, rad.
    pub start_std_theta_rad: f64,
    /// Particles spread over the free cells by `--init global`.
    pub global_particles: usize,
    /// Converged: the best cluster's position standard deviation below this, m.
    pub converged_std_xy_m: f64,
    /// ... its heading standard deviation below this, rad.
    pub converged_std_theta_rad: f64,
    /// ... and at least this share of the weight in the best cluster.
    pub converged_cluster_weight: f64,
    /// On a known map the filter counts as lost (not converged), however tight its cluster,
    /// while augmented MCL's injection probability (1 - w_fast / w_slow: the scans fit worse
    /// than they used to) is above this: a kidnapped robot stops and turns instead of
    /// driving on a confident wrong pose.
    pub lost_injection_probability: f64,
    /// A filter that has not converged this long after the start ends the run, s.
    pub convergence_timeout_s: f64,
    /// Turn rate while waiting for convergence (the robot turns in place to gather scans), rad/s.
    pub localize_turn_rate_rad_s: f64,
    /// Map cells with log-odds above this are obstacles for the likelihood field.
    pub obstacle_log_odds: i8,
    /// `sigma_hit_m` of the likelihood field of a known map (`--estimator mcl --map`), m;
    /// SLAM's own map uses `filter.sensor.sigma_hit_m`.
    pub known_map_sigma_hit_m: f64,
    /// Use the rayon-parallel sensor model (identical results whatever the thread count).
    pub parallel_sensor_model: bool,
    /// The likelihood field splits each map cell this many times per side (1: the map's
    /// cells), so that a particle's score varies within a cell.
    pub likelihood_upsample: u32,
}

/// The map SLAM builds when there is no world to copy the geometry from (on the robot).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlamMapGeometry {
    /// Width, m (centred on the start pose).
    pub width_m: f64,
    /// Height, m (centred on the start pose).
    pub height_m: f64,
    /// Cell side, m.
    pub resolution_m: f64,
}

/// `slam.ron`: occupancy mapping, the particle filter, SLAM and MCL.
#[derive(Resource, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlamConfig {
    /// Log-odds mapping.
    pub mapping: crate::algorithms::mapping::MappingParams,
    /// The particle filter.
    pub filter: crate::algorithms::particle_filter::ParticleFilterParams,
    /// Starting, convergence and the likelihood field's obstacles.
    pub localization: LocalizationParams,
    /// The map SLAM builds on the robot (in simulation: the world's geometry).
    pub map: SlamMapGeometry,
}

impl ConfigFile for SlamConfig {
    const FILE_NAME: &'static str = "slam.ron";
    const DEFAULT_TEXT: &'static str = include_str!("../../../assets/config/slam.ron");
    /// Read once, when the run starts: the map SLAM builds on the robot (its size fixed when
    /// the map is made), a known map's likelihood field (built once, its map never changes),
    /// and the filter's start (spread and particles, used by the scan that starts the filter).
    const RESTART_ONLY: &'static [&'static str] = &[
        "map",
        "localization.known_map_sigma_hit_m",
        "localization.tracking_particles",
        "localization.start_std_xy_m",
        "localization.start_std_theta_rad",
        "localization.global_particles",
    ];
    fn check(&self, c: &mut Checker) {
        self.mapping.check(c, "mapping");
        self.filter.check(c, "filter");
        let l = &self.localization;
        c.range(
            "localization.tracking_particles",
            l.tracking_particles as f64,
            1.0,
            1e6,
        );
        c.range(
            "localization.global_particles",
            l.global_particles as f64,
            1.0,
            1e6,
        );
        c.range("localization.start_std_xy_m", l.start_std_xy_m, 0.0, 10.0);
        c.range(
            "localization.start_std_theta_rad",
            l.start_std_theta_rad,
            0.0,
            std::f64::consts::PI,
        );
        c.range(
            "localization.converged_std_xy_m",
            l.converged_std_xy_m,
            1e-4,
            10.0,
        );
        c.range(
            "localization.converged_std_theta_rad",
            l.converged_std_theta_rad,
            1e-4,
            std::f64::consts::PI,
        );
        c.range(
            "localization.converged_cluster_weight",
            l.converged_cluster_weight,
            0.0,
            1.0,
        );
        c.range(
            "localization.known_map_sigma_hit_m",
            l.known_map_sigma_hit_m,
            1e-4,
            10.0,
        );
        c.range(
            "localization.lost_injection_probability",
            l.lost_injection_probability,
            0.0,
            1.0,
        );
        c.range(
            "localization.convergence_timeout_s",
            l.convergence_timeout_s,
            0.1,
            1e5,
        );
        c.range(
            "localization.localize_turn_rate_rad_s",
            l.localize_turn_rate_rad_s,
            0.05,
            10.0,
        );
        c.range(
            "localization.likelihood_upsample",
            f64::from(l.likelihood_upsample),
            1.0,
            8.0,
        );
        c.range("map.width_m", self.map.width_m, 0.5, 1000.0);
        c.range("map.height_m", self.map.height_m, 0.5, 1000.0);
        c.range("map.resolution_m", self.map.resolution_m, 0.005, 1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ConfigError;

    /// The mapper's fields are checked with their dotted paths and the line they are on.
    #[test]
    fn a_bad_mapping_field_is_named_by_its_dotted_path_and_line() {
        let text = SlamConfig::DEFAULT_TEXT.replacen("hit_depth_m: 0.02", "hit_depth_m: -0.01", 1);
        assert_ne!(text, SlamConfig::DEFAULT_TEXT, "default slam.ron layout");
        let line = text
            .lines()
            .position(|l| l.contains("hit_depth_m: -0.01"))
            .expect("line")
            + 1;
        let err = SlamConfig::parse(&text, "slam.ron").expect_err("a negative depth");
        let ConfigError::Range {
            field, line: at, ..
        } = &err
        else {
            panic!("expected a range error, got {err}");
        };
        assert_eq!(
            (field.as_str(), *at),
            ("mapping.hit_depth_m", line),
            "{err}"
        );

        let text = SlamConfig::DEFAULT_TEXT.replacen(
            "        max_range_m: 8.0,",
            "        max_range_m: 0.1,",
            1,
        );
        let err = SlamConfig::parse(&text, "slam.ron").expect_err("max below min");
        assert!(
            matches!(&err, ConfigError::Range { field, message, .. }
                if field == "mapping.max_range_m" && message.contains("min_range_m (0.15)")),
            "{err}"
        );
    }
}
