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
    /// ... and at least this share of the weight in the best cluster (`min_best_weight`;
    /// the old name `converged_cluster_weight` still reads).
    #[serde(alias = "converged_cluster_weight")]
    pub min_best_weight: f64,
    /// ... and at most this share in the runner-up cluster: two heavy hypotheses are no lock.
    #[serde(default = "defaults::max_runner_up_weight")]
    pub max_runner_up_weight: f64,
    /// The cluster rule must hold over this many filter updates (or while the robot turns a
    /// full circle) before the evidence check may lock.
    #[serde(default = "defaults::confirm_scans")]
    pub confirm_scans: u32,
    /// Clusters (hypotheses) tracked and reported at most.
    #[serde(default = "defaults::max_candidates")]
    pub max_candidates: usize,
    /// Share of the particles re-seeded around the candidates when the check finds the
    /// filter lacks some.
    #[serde(default = "defaults::reseed_share")]
    pub reseed_share: f64,
    /// Spread of re-seeded particles: position, m ...
    #[serde(default = "defaults::reseed_std_xy_m")]
    pub reseed_std_xy_m: f64,
    /// ... and heading, rad.
    #[serde(default = "defaults::reseed_std_theta_rad")]
    pub reseed_std_theta_rad: f64,
    /// Keyframes (recent scans) the evidence check matches against the whole map.
    #[serde(default = "defaults::keyframes")]
    pub keyframes: usize,
    /// A scan becomes a keyframe after this much motion since the last one, m ...
    #[serde(default = "defaults::keyframe_distance_m")]
    pub keyframe_distance_m: f64,
    /// ... or this much rotation, rad.
    #[serde(default = "defaults::keyframe_rotation_rad")]
    pub keyframe_rotation_rad: f64,
    /// The evidence check (global self-similarity search).
    #[serde(default)]
    pub global_match: crate::algorithms::particle_filter::GlobalMatchParams,
    /// Forward speed of the moves that tell ambiguous candidates apart, m/s.
    #[serde(default = "defaults::disambiguate_speed_m_s")]
    pub disambiguate_speed_m_s: f64,
    /// Clearance those moves keep from every candidate's walls (centre to wall), m.
    #[serde(default = "defaults::disambiguate_clearance_m")]
    pub disambiguate_clearance_m: f64,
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

/// Defaults of the localization fields added after the first `slam.ron` (a config written
/// before them still reads).
mod defaults {
    pub fn max_runner_up_weight() -> f64 {
        0.05
    }
    pub fn confirm_scans() -> u32 {
        10
    }
    pub fn max_candidates() -> usize {
        6
    }
    pub fn reseed_share() -> f64 {
        0.5
    }
    pub fn reseed_std_xy_m() -> f64 {
        0.05
    }
    pub fn reseed_std_theta_rad() -> f64 {
        0.05
    }
    pub fn keyframes() -> usize {
        8
    }
    pub fn keyframe_distance_m() -> f64 {
        0.3
    }
    pub fn keyframe_rotation_rad() -> f64 {
        0.4
    }
    pub fn disambiguate_speed_m_s() -> f64 {
        0.12
    }
    pub fn disambiguate_clearance_m() -> f64 {
        0.2
    }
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
    /// The beams `--estimator submap-slam` takes (a file without the section: the defaults).
    #[serde(default)]
    pub submap: SubmapBeams,
}

/// `submap`: which beams `--estimator submap-slam` inserts and matches (its other settings
/// are `algorithms::submap_slam`'s stated constants).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SubmapBeams {
    /// Nearer points are dropped (the robot's own body), m.
    pub min_range_m: f64,
    /// A return up to this far is a hit; a farther one is treated as no return, m.
    pub max_range_m: f64,
    /// A no-return beam marks free space this far, m (0: it marks nothing).
    pub no_return_range_m: f64,
    /// What a CARMEN log's or a ROS 2 bag's replay takes for `no_return_range_m` (at most
    /// the sensor's maximum), m: there a no-return saw nothing within the maximum.
    pub log_no_return_range_m: f64,
}

impl Default for SubmapBeams {
    /// The embedded slam.ron's.
    fn default() -> Self {
        Self {
            min_range_m: 0.1,
            max_range_m: 20.0,
            no_return_range_m: 0.0,
            log_no_return_range_m: 5.0,
        }
    }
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
        c.range("localization.min_best_weight", l.min_best_weight, 0.0, 1.0);
        c.range(
            "localization.max_runner_up_weight",
            l.max_runner_up_weight,
            0.0,
            1.0,
        );
        c.range(
            "localization.confirm_scans",
            f64::from(l.confirm_scans),
            1.0,
            1e4,
        );
        c.range(
            "localization.max_candidates",
            l.max_candidates as f64,
            2.0,
            32.0,
        );
        c.range("localization.reseed_share", l.reseed_share, 0.0, 1.0);
        c.range("localization.reseed_std_xy_m", l.reseed_std_xy_m, 0.0, 1.0);
        c.range(
            "localization.reseed_std_theta_rad",
            l.reseed_std_theta_rad,
            0.0,
            1.0,
        );
        c.range("localization.keyframes", l.keyframes as f64, 1.0, 64.0);
        c.range(
            "localization.keyframe_distance_m",
            l.keyframe_distance_m,
            0.0,
            10.0,
        );
        c.range(
            "localization.keyframe_rotation_rad",
            l.keyframe_rotation_rad,
            0.0,
            std::f64::consts::PI,
        );
        l.global_match.check(c, "localization.global_match");
        c.range(
            "localization.disambiguate_speed_m_s",
            l.disambiguate_speed_m_s,
            0.01,
            1.0,
        );
        c.range(
            "localization.disambiguate_clearance_m",
            l.disambiguate_clearance_m,
            0.0,
            2.0,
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
        let b = &self.submap;
        c.range("submap.min_range_m", b.min_range_m, 0.0, 10.0);
        c.range("submap.max_range_m", b.max_range_m, 0.0, 100.0);
        c.require(
            "submap.max_range_m",
            b.max_range_m > b.min_range_m,
            &format!(
                "{} must be greater than min_range_m ({})",
                b.max_range_m, b.min_range_m
            ),
        );
        c.range("submap.no_return_range_m", b.no_return_range_m, 0.0, 100.0);
        c.range(
            "submap.log_no_return_range_m",
            b.log_no_return_range_m,
            0.0,
            100.0,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ConfigError;

    /// The mapper's fields are checked with their dotted paths and the line they are on.
    /// The embedded file's `submap` section is the defaults a file without it gets, and its
    /// fields are range-checked by name and line.
    #[test]
    fn the_submap_section_defaults_and_is_checked() {
        let embedded = SlamConfig::parse(SlamConfig::DEFAULT_TEXT, "slam.ron").expect("parses");
        assert_eq!(embedded.submap, SubmapBeams::default());
        let start = SlamConfig::DEFAULT_TEXT
            .find("    submap: (")
            .expect("a submap section");
        let end = start
            + SlamConfig::DEFAULT_TEXT[start..]
                .find("),")
                .expect("its end")
            + 3;
        let without = format!(
            "{}{}",
            &SlamConfig::DEFAULT_TEXT[..start],
            &SlamConfig::DEFAULT_TEXT[end..]
        );
        let parsed = SlamConfig::parse(&without, "slam.ron").expect("parses without it");
        assert_eq!(parsed.submap, SubmapBeams::default());
        let text = SlamConfig::DEFAULT_TEXT.replacen(
            "log_no_return_range_m: 5.0",
            "log_no_return_range_m: -1.0",
            1,
        );
        let line = text
            .lines()
            .position(|l| l.contains("log_no_return_range_m: -1.0"))
            .expect("line")
            + 1;
        let err = SlamConfig::parse(&text, "slam.ron").expect_err("negative");
        assert!(
            matches!(&err, ConfigError::Range { field, line: at, .. }
                if field == "submap.log_no_return_range_m" && *at == line),
            "{err}"
        );
        let text = SlamConfig::DEFAULT_TEXT.replacen(
            "    submap: (",
            "    submap: (\n        extra: 1,",
            1,
        );
        assert!(
            SlamConfig::parse(&text, "slam.ron").is_err(),
            "unknown field"
        );
    }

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
