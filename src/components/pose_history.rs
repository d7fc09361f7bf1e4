use crate::geometry::Pose2;
use bevy_ecs::prelude::Component;
use std::collections::VecDeque;

/// A bounded, timestamped record of the recent odometry poses, so that a consumer can ask
/// where the robot was at time t (moving-scan correction: each lidar beam from the pose at
/// its own time). The odometry system appends one sample per encoder reading; the oldest
/// samples fall out once [`OdometryHistory::capacity`] is reached.
///
/// The poses are in the odometry frame (`OdometryPose`): relative motion between two
/// instants is `pose_at(t0).between(&pose_at(t1))`, whatever frame an estimator uses.
#[derive(Component, Clone, Debug, PartialEq)]
pub struct OdometryHistory {
    samples: VecDeque<(f64, Pose2)>,
    capacity: usize,
}

impl Default for OdometryHistory {
    fn default() -> Self {
        Self::with_capacity(Self::DEFAULT_CAPACITY)
    }
}

impl OdometryHistory {
    /// 5 s at the 50 Hz control rate: more than a lidar revolution (0.18 s) plus any lag.
    pub const DEFAULT_CAPACITY: usize = 250;

    /// An empty history keeping at most `capacity` samples (at least 2).
    pub fn with_capacity(capacity: usize) -> Self {
        let capacity = capacity.max(2);
        Self {
            samples: VecDeque::with_capacity(capacity),
            capacity,
        }
    }

    /// Samples kept at most.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Samples held.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// No samples yet.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Time span covered, `(oldest, newest)` in s on the schedule clock.
    pub fn span_s(&self) -> Option<(f64, f64)> {
        Some((self.samples.front()?.0, self.samples.back()?.0))
    }

    /// The newest sample.
    pub fn latest(&self) -> Option<(f64, Pose2)> {
        self.samples.back().copied()
    }

    /// Append the pose at `time_s`. Times must increase: a sample at the newest time replaces
    /// it, an older or non-finite time is ignored (returns false), as is a non-finite pose.
    pub fn push(&mut self, time_s: f64, pose: Pose2) -> bool {
        let finite = pose.x_m.is_finite() && pose.y_m.is_finite() && pose.theta_rad.is_finite();
        if !time_s.is_finite() || !finite {
            return false;
        }
        match self.samples.back_mut() {
            Some(last) if time_s < last.0 => return false,
            Some(last) if time_s == last.0 => {
                last.1 = pose;
                return true;
            }
            _ => {}
        }
        if self.samples.len() == self.capacity {
            self.samples.pop_front();
        }
        self.samples.push_back((time_s, pose));
        true
    }

    /// Forget every sample (a new odometry reference).
    pub fn clear(&mut self) {
        self.samples.clear();
    }

    /// The pose at `time_s`, interpolated between the two samples around it (heading the short
    /// way round). `None` when `time_s` lies outside the recorded span (before the oldest or
    /// after the newest sample) or is not finite: the history never extrapolates; a caller that
    /// accepts the nearest end instead uses [`OdometryHistory::pose_at_clamped`].
    pub fn pose_at(&self, time_s: f64) -> Option<Pose2> {
        let (oldest, newest) = self.span_s()?;
        if !(oldest..=newest).contains(&time_s) {
            return None;
        }
        // First sample at or after time_s; it exists because time_s <= newest.
        let after = self.samples.partition_point(|&(t, _)| t < time_s);
        let (t1, p1) = *self.samples.get(after)?;
        if after == 0 || t1 == time_s {
            return Some(p1);
        }
        let (t0, p0) = *self.samples.get(after - 1)?;
        Some(p0.interpolate(&p1, (time_s - t0) / (t1 - t0)))
    }

    /// Like [`OdometryHistory::pose_at`], but a time outside the span gets the nearest end's
    /// pose; the flag is true when it was clamped. `None` only for an empty history or a
    /// non-finite time.
    pub fn pose_at_clamped(&self, time_s: f64) -> Option<(Pose2, bool)> {
        let (oldest, newest) = self.span_s()?;
        if time_s.is_nan() {
            return None;
        }
        let clamped = time_s.clamp(oldest, newest);
        Some((self.pose_at(clamped)?, clamped != time_s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn interpolates_between_samples_and_refuses_outside() {
        let mut h = OdometryHistory::with_capacity(10);
        assert_eq!(h.pose_at(0.0), None);
        assert!(h.push(1.0, Pose2::new(0.0, 0.0, PI - 0.1)));
        assert!(h.push(2.0, Pose2::new(1.0, 2.0, -PI + 0.1)));
        let mid = h.pose_at(1.5).expect("inside");
        assert!((mid.x_m - 0.5).abs() < 1e-12 && (mid.y_m - 1.0).abs() < 1e-12);
        assert!(
            mid.heading_error_to(&Pose2::new(0.0, 0.0, PI)) < 1e-12,
            "{mid:?}"
        );
        assert_eq!(h.pose_at(1.0), Some(Pose2::new(0.0, 0.0, PI - 0.1)));
        assert_eq!(h.pose_at(2.0), Some(Pose2::new(1.0, 2.0, -PI + 0.1)));
        assert_eq!(h.pose_at(0.999), None);
        assert_eq!(h.pose_at(2.001), None);
        assert_eq!(h.pose_at(f64::NAN), None);
        let (end, clamped) = h.pose_at_clamped(5.0).expect("clamped");
        assert!(clamped && end == Pose2::new(1.0, 2.0, -PI + 0.1));
        assert_eq!(h.pose_at_clamped(1.5).map(|(_, c)| c), Some(false));
    }

    #[test]
    fn bounded_and_monotonic() {
        let mut h = OdometryHistory::with_capacity(4);
        for k in 0..10 {
            assert!(h.push(f64::from(k), Pose2::new(f64::from(k), 0.0, 0.0)));
        }
        assert_eq!(h.len(), 4);
        assert_eq!(h.span_s(), Some((6.0, 9.0)));
        assert!(!h.push(8.5, Pose2::default()), "older time refused");
        assert!(!h.push(f64::INFINITY, Pose2::default()));
        assert!(!h.push(10.0, Pose2::new(f64::NAN, 0.0, 0.0)));
        assert!(
            h.push(9.0, Pose2::new(-1.0, 0.0, 0.0)),
            "same time replaces"
        );
        assert_eq!(h.latest(), Some((9.0, Pose2::new(-1.0, 0.0, 0.0))));
        let p = h.pose_at(8.25).expect("inside");
        assert!((p.x_m - (8.0 - 0.25 * 9.0)).abs() < 1e-12, "{p:?}");
        h.clear();
        assert!(h.is_empty() && h.pose_at(9.0).is_none());
    }
}
