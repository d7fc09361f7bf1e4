use bevy_ecs::prelude::Component;

/// Cumulative wheel rotation: what every platform plugin hands the core. The plugin applies
/// its encoder's sign (both counts grow when the robot drives forward) and gives its
/// resolution, so nothing in the core knows which board, simulator or recording it came from.
///
/// Whole counts rather than radians: the difference of two readings is exact, so odometry
/// does the same arithmetic wherever the wheel started. [`WheelEncoders::left_rad`] and
/// [`WheelEncoders::right_rad`] give the angles.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct WheelEncoders {
    /// Left wheel, counts, forward positive.
    pub left_counts: i64,
    /// Right wheel, counts, forward positive.
    pub right_counts: i64,
    /// Counts per wheel revolution (the plugin's encoder resolution; 0 before the first
    /// reading).
    pub counts_per_revolution: f64,
    /// Time of the reading on the schedule clock, s.
    pub time_s: f64,
    /// Increments with every new reading (0: none yet).
    pub sequence: u64,
}

impl WheelEncoders {
    /// Wheel rotation per count, rad.
    pub fn rad_per_count(&self) -> f64 {
        std::f64::consts::TAU / self.counts_per_revolution
    }

    /// Left wheel angle since the counter's zero, rad, forward positive.
    pub fn left_rad(&self) -> f64 {
        self.left_counts as f64 * self.rad_per_count()
    }

    /// Right wheel angle since the counter's zero, rad, forward positive.
    pub fn right_rad(&self) -> f64 {
        self.right_counts as f64 * self.rad_per_count()
    }

    /// Mean wheel speeds (left, right), rad/s, from `before` (left, right counts) to this
    /// reading over `dt_s`.
    pub fn speeds_from(&self, before: (i64, i64), dt_s: f64) -> (f64, f64) {
        let per_count = self.rad_per_count() / dt_s;
        (
            self.left_counts.wrapping_sub(before.0) as f64 * per_count,
            self.right_counts.wrapping_sub(before.1) as f64 * per_count,
        )
    }

    /// Mean wheel speeds (left, right), rad/s, since the reading `before`; None when there
    /// was none (sequence 0) or no time passed.
    pub fn speeds_since(&self, before: &WheelEncoders) -> Option<(f64, f64)> {
        let dt_s = self.time_s - before.time_s;
        (before.sequence > 0 && dt_s > 0.0)
            .then(|| self.speeds_from((before.left_counts, before.right_counts), dt_s))
    }
}

/// The wheel speeds the encoders measured, written by the platform plugin with each new
/// reading (from the counts since the reading before).
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct MeasuredWheelSpeeds {
    /// Left wheel, rad/s, forward positive.
    pub left_rad_s: f64,
    /// Right wheel, rad/s, forward positive.
    pub right_rad_s: f64,
}

impl MeasuredWheelSpeeds {
    /// The speeds from `before` to `now`, if they can be measured; otherwise unchanged.
    pub fn update(&mut self, before: &WheelEncoders, now: &WheelEncoders) {
        if let Some((left_rad_s, right_rad_s)) = now.speeds_since(before) {
            *self = Self {
                left_rad_s,
                right_rad_s,
            };
        }
    }
}

/// Inertial measurement: the z-axis gyro is what odometry uses.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct Imu {
    /// Turn rate about z, rad/s, CCW positive.
    pub gyro_z_rad_s: f64,
    /// Time of the reading, s.
    pub time_s: f64,
    /// Increments with every new reading (0: none yet).
    pub sequence: u64,
}

/// Odometry poses from a platform without encoders (a ROS 2 bag's `/odom`). A robot that has
/// this component gets its odometry from it: the odometry system takes these poses in place of
/// integrating `WheelEncoders` and the gyro.
#[derive(Component, Clone, Debug, Default, PartialEq)]
pub struct OdometryInput {
    /// Poses in the odometry frame, each at its time on the schedule clock, s, oldest first.
    pub poses: Vec<(f64, crate::geometry::Pose2)>,
    /// Increments with every new batch of poses (0: none yet).
    pub sequence: u64,
}

/// One lidar revolution: the scan contract both plugins obey (the simulated lidar and the
/// RPLidar assembler), and that every consumer may rely on.
///
/// Producers write:
/// - the beams in **acquisition order**, the order the device measured them (clockwise seen
///   from above for the RPLidar and the simulated one; a ROS 2 bag's scans turn the way their
///   `angle_increment` says, usually counter-clockwise), one direction per scan, and **every**
///   beam, returns or not (a ROS 2 bag's NaN and -inf beams measured nothing: left out);
/// - `angles_rad[i]`: the beam's direction in the **robot** frame (the lidar mount's yaw
///   already applied), counter-clockwise from the robot's nose, wrapped to [-pi, pi);
/// - `ranges_m[i]`: distance from the lidar's origin, m, finite and >= 0; `0.0` means no
///   return;
/// - `quality[i]`: the device's quality (RPLidar 0..63; the simulator: 0 for no return);
/// - `times_s[i]`: the beam's acquisition time on the schedule clock, from the device's own
///   timing (not derived from the angle), non-decreasing;
/// - four vectors of the same length. [`LidarScan::check_contract`] checks all of this.
///
/// The lidar's origin in the robot frame is `RobotConfig::lidar_mount` (x, y, yaw): a beam's
/// end point is the mount position plus `ranges_m[i]` along `angles_rad[i]`. A moving robot's
/// scan is skewed; with `times_s` and the odometry history a consumer can undo it.
///
/// Consumers must never panic on arbitrary data: NaN, +-inf, negative or zero ranges, empty
/// scans, vectors of mismatched lengths (use [`LidarScan::common_len`]). A beam is a return
/// iff its range is finite and within the sensor's (min, max] ([`LidarScan::is_return`]);
/// 0.0 is "no return"; NaN and negative values are ignored.
#[derive(Component, Clone, Debug, Default, PartialEq)]
pub struct LidarScan {
    /// Range per beam, m; 0 means no return.
    pub ranges_m: Vec<f32>,
    /// Beam angle in the robot frame, rad, CCW from the nose, in [-pi, pi).
    pub angles_rad: Vec<f32>,
    /// The device's quality per beam (RPLidar 0..63; 0 for the simulator's no-returns).
    pub quality: Vec<u8>,
    /// Acquisition time per beam on the schedule clock, s, non-decreasing.
    pub times_s: Vec<f64>,
    /// Increments with every completed revolution (0: none yet).
    pub sequence: u64,
}

impl LidarScan {
    /// Largest counter-clockwise step between consecutive beams still taken as clockwise
    /// acquisition: the RPLidar's reported angles jitter by a fraction of a degree.
    pub const ANGLE_JITTER_RAD: f32 = 0.5 * std::f32::consts::PI / 180.0;

    /// Number of beams (of `ranges_m`).
    pub fn len(&self) -> usize {
        self.ranges_m.len()
    }

    /// No beams.
    pub fn is_empty(&self) -> bool {
        self.ranges_m.is_empty()
    }

    /// The number of beams a consumer may read: the shortest of the four vectors.
    pub fn common_len(&self) -> usize {
        self.ranges_m
            .len()
            .min(self.angles_rad.len())
            .min(self.quality.len())
            .min(self.times_s.len())
    }

    /// Whether a range is a return of a sensor measuring in (min, max]: finite and in range.
    /// 0.0 (no return), NaN, infinities and negative values are not.
    pub fn is_return(range_m: f32, min_range_m: f32, max_range_m: f32) -> bool {
        range_m.is_finite() && range_m > min_range_m && range_m <= max_range_m && range_m > 0.0
    }

    /// Check that this scan obeys the producers' side of the contract (see the type's doc):
    /// equal lengths, angles finite in [-pi, pi) and advancing in one direction, the first
    /// step's (at most one turn, up to [`LidarScan::ANGLE_JITTER_RAD`] of jitter against
    /// it), ranges finite and >= 0, quality
    /// <= 63, times finite and non-decreasing. The error names the first broken rule and
    /// the beam.
    pub fn check_contract(&self) -> Result<(), String> {
        let n = self.ranges_m.len();
        if self.angles_rad.len() != n || self.quality.len() != n || self.times_s.len() != n {
            return Err(format!(
                "lengths differ: {n} ranges, {} angles, {} qualities, {} times",
                self.angles_rad.len(),
                self.quality.len(),
                self.times_s.len()
            ));
        }
        let pi = std::f32::consts::PI;
        // +1: clockwise (angles decrease), -1: counter-clockwise; set by the first step
        // beyond the jitter.
        let mut direction = 0.0f64;
        let mut travel = 0.0f64;
        for i in 0..n {
            let (a, r, q, t) = (
                self.angles_rad[i],
                self.ranges_m[i],
                self.quality[i],
                self.times_s[i],
            );
            if !(a.is_finite() && (-pi..pi).contains(&a)) {
                return Err(format!("beam {i}: angle {a} rad is not in [-pi, pi)"));
            }
            if !(r.is_finite() && r >= 0.0) {
                return Err(format!("beam {i}: range {r} m is not finite and >= 0"));
            }
            if q > 63 {
                return Err(format!("beam {i}: quality {q} > 63"));
            }
            if !t.is_finite() {
                return Err(format!("beam {i}: time {t} s is not finite"));
            }
            if i == 0 {
                continue;
            }
            if t < self.times_s[i - 1] {
                return Err(format!(
                    "beam {i}: time {t} s is before beam {}'s {} s",
                    i - 1,
                    self.times_s[i - 1]
                ));
            }
            let step =
                crate::geometry::wrap_angle(f64::from(a) - f64::from(self.angles_rad[i - 1]));
            let jitter = f64::from(Self::ANGLE_JITTER_RAD);
            if direction == 0.0 && step.abs() > jitter {
                direction = -step.signum();
            }
            let against = step * direction;
            if against > jitter {
                let (way, other) = if direction > 0.0 {
                    ("counter-clockwise", "clockwise")
                } else {
                    ("clockwise", "counter-clockwise")
                };
                return Err(format!(
                    "beam {i}: angle {a} rad is {against:.4} rad {way} of beam {}: \
                     not in {other} acquisition order",
                    i - 1
                ));
            }
            travel -= against;
        }
        // One revolution turns less than a full circle between its first and last beam.
        if travel >= std::f64::consts::TAU {
            return Err(format!(
                "the beams turn {travel:.3} rad one way: more than one revolution"
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan(n: usize) -> LidarScan {
        LidarScan {
            ranges_m: vec![1.0; n],
            angles_rad: (0..n)
                .map(|i| crate::geometry::wrap_angle(-(i as f64) * 0.1) as f32)
                .collect(),
            quality: vec![47; n],
            times_s: (0..n).map(|i| i as f64 * 0.001).collect(),
            sequence: 1,
        }
    }

    #[test]
    fn the_contract_check_catches_each_broken_rule() {
        assert_eq!(scan(60).check_contract(), Ok(()));
        assert_eq!(LidarScan::default().check_contract(), Ok(()));
        let broken: [(&str, fn(&mut LidarScan)); 8] = [
            ("lengths", |s| {
                s.quality.pop();
            }),
            ("angle", |s| s.angles_rad[3] = std::f32::consts::PI),
            ("range", |s| s.ranges_m[3] = f32::NAN),
            ("range", |s| s.ranges_m[3] = -1.0),
            ("quality", |s| s.quality[3] = 64),
            ("before", |s| s.times_s[3] = 0.0),
            ("clockwise", |s| s.angles_rad.swap(3, 4)),
            ("revolution", |s| {
                *s = scan(70);
            }),
        ];
        for (what, break_it) in broken {
            let mut s = scan(60);
            break_it(&mut s);
            let err = s.check_contract().expect_err(what);
            assert!(err.contains(what), "{what}: {err}");
        }
    }

    #[test]
    fn counter_clockwise_scans_keep_one_direction() {
        let mut ccw = scan(60);
        for a in &mut ccw.angles_rad {
            *a = if *a == -std::f32::consts::PI { *a } else { -*a };
        }
        assert_eq!(ccw.check_contract(), Ok(()));
        ccw.angles_rad.swap(3, 4);
        let err = ccw.check_contract().expect_err("a clockwise step");
        assert!(err.contains("not in counter-clockwise"), "{err}");
    }

    #[test]
    fn encoder_angles_and_speeds_follow_the_counts() {
        let before = WheelEncoders {
            left_counts: 100,
            right_counts: -50,
            counts_per_revolution: 400.0,
            time_s: 1.0,
            sequence: 1,
        };
        let now = WheelEncoders {
            left_counts: 300,
            right_counts: 150,
            time_s: 1.5,
            sequence: 2,
            ..before
        };
        let quarter = std::f64::consts::FRAC_PI_2;
        assert!((before.left_rad() - quarter).abs() < 1e-12);
        assert!((before.right_rad() + 0.5 * quarter).abs() < 1e-12);
        // 200 counts of 400 a turn in 0.5 s: one turn per second on both wheels.
        let (left, right) = now.speeds_since(&before).expect("measurable");
        let turn = std::f64::consts::TAU;
        assert!((left - turn).abs() < 1e-12 && (right - turn).abs() < 1e-12);
        let mut measured = MeasuredWheelSpeeds::default();
        measured.update(&before, &now);
        assert_eq!((measured.left_rad_s, measured.right_rad_s), (left, right));
        // No reading before, or no time between: nothing measured, the last value stays.
        assert_eq!(now.speeds_since(&WheelEncoders::default()), None);
        assert_eq!(now.speeds_since(&now), None);
        measured.update(&now, &now);
        assert_eq!(measured.left_rad_s, left);
    }

    #[test]
    fn returns_are_finite_and_in_range() {
        assert!(LidarScan::is_return(1.0, 0.15, 8.0));
        assert!(LidarScan::is_return(8.0, 0.15, 8.0));
        for r in [
            0.0,
            0.1,
            8.01,
            f32::NAN,
            f32::INFINITY,
            -1.0,
            f32::NEG_INFINITY,
        ] {
            assert!(!LidarScan::is_return(r, 0.15, 8.0), "{r}");
        }
        let mut s = scan(5);
        s.times_s.truncate(3);
        assert_eq!(s.common_len(), 3);
    }
}
