//! The recent scans for the evidence check: a few keyframes (subsampled scan points in the
//! robot frame, each with the odometry pose it was taken at), placed relative to the current
//! pose by odometry. Several scans from the last metres and turns see more of the map than
//! one, which is what tells self-similar places apart.

use crate::config::LidarMount;
use crate::geometry::Pose2;

/// A ring of at most `capacity` keyframes; the point buffers are reused.
#[derive(Clone, Debug, Default)]
pub struct ScanKeyframes {
    odometry: Vec<Pose2>,
    points: Vec<Vec<[f32; 2]>>,
    /// Per keyframe, where its beams started: the lidar, robot frame.
    origins: Vec<[f32; 2]>,
    /// Per keyframe, the beams that returned nothing within `max_range_m` (no return, or a
    /// return further): robot-frame points at that range along them.
    clear: Vec<Vec<[f32; 2]>>,
    /// Slot the next keyframe goes to.
    next: usize,
    /// Keyframes held.
    len: usize,
}

/// Per keyframe (newest first): how many points it holds, and its clear beams (no return
/// within the range): their ends at that range, their origins, and how many.
#[derive(Clone, Debug, Default)]
pub struct KeyframeViews {
    /// Points per keyframe.
    pub sizes: Vec<usize>,
    /// The clear beams' ends (robot frame, m).
    pub clear_ends: Vec<[f32; 2]>,
    /// Where each of `clear_ends`' beams started (robot frame, m).
    pub clear_origins: Vec<[f32; 2]>,
    /// Clear beams per keyframe.
    pub clear_sizes: Vec<usize>,
}

/// When a scan becomes a keyframe and how it is thinned.
#[derive(Clone, Copy, Debug)]
pub struct KeyframePolicy {
    /// Keyframes kept.
    pub capacity: usize,
    /// A new keyframe after the robot moved this far since the last, m ...
    pub min_distance_m: f64,
    /// ... or turned this much, rad.
    pub min_rotation_rad: f64,
    /// Every this-many-th beam is kept.
    pub beam_stride: usize,
    /// Beams outside (min, max] are dropped, m.
    pub min_range_m: f64,
    /// See `min_range_m`.
    pub max_range_m: f64,
}

impl ScanKeyframes {
    /// Keyframes held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// None held.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Forgets every keyframe (a re-initialised filter), keeping the buffers.
    pub fn clear(&mut self) {
        self.len = 0;
        self.next = 0;
    }

    /// Keeps the scan (ranges and robot-frame angles referred to `odometry`) as a keyframe if
    /// the robot moved or turned enough since the newest one; returns whether it did.
    pub fn offer(
        &mut self,
        odometry: &Pose2,
        ranges_m: &[f32],
        angles_rad: &[f32],
        mount: &LidarMount,
        policy: &KeyframePolicy,
    ) -> bool {
        let capacity = policy.capacity.max(1);
        if self.odometry.len() != capacity {
            self.odometry.resize(capacity, Pose2::default());
            self.points.resize_with(capacity, Vec::new);
            self.clear.resize_with(capacity, Vec::new);
            self.origins.resize(capacity, [0.0; 2]);
            self.clear();
        }
        if self.len > 0 {
            let newest = (self.next + capacity - 1) % capacity;
            let d = self.odometry[newest].between(odometry);
            if d.x_m.hypot(d.y_m) < policy.min_distance_m
                && d.theta_rad.abs() < policy.min_rotation_rad
            {
                return false;
            }
        }
        let slot = self.next;
        let buffer = &mut self.points[slot];
        buffer.clear();
        let clear = &mut self.clear[slot];
        clear.clear();
        let stride = policy.beam_stride.max(1);
        for (&r, &a) in ranges_m.iter().zip(angles_rad).step_by(stride) {
            let r = f64::from(r);
            let a = f64::from(a);
            // 0 is the lidar's "no return"; NaN and negative ranges tell nothing.
            let no_return = r == 0.0 || (r.is_finite() && r > policy.max_range_m);
            if no_return && a.is_finite() && policy.max_range_m.is_finite() {
                let (s, c) = a.sin_cos();
                let (x, y) = (
                    mount.x_m + policy.max_range_m * c,
                    mount.y_m + policy.max_range_m * s,
                );
                if x.is_finite() && y.is_finite() {
                    clear.push([x as f32, y as f32]);
                }
                continue;
            }
            if !(r.is_finite()
                && a.is_finite()
                && r > policy.min_range_m
                && r <= policy.max_range_m)
            {
                continue;
            }
            let (s, c) = a.sin_cos();
            let (x, y) = (mount.x_m + r * c, mount.y_m + r * s);
            if x.is_finite() && y.is_finite() {
                buffer.push([x as f32, y as f32]);
            }
        }
        self.odometry[slot] = *odometry;
        self.origins[slot] = [mount.x_m as f32, mount.y_m as f32];
        self.next = (slot + 1) % capacity;
        self.len = (self.len + 1).min(capacity);
        true
    }

    /// Every keyframe's points in the robot frame of odometry pose `current`, into `out`.
    pub fn points_relative_to(&self, current: &Pose2, out: &mut Vec<[f32; 2]>) {
        out.clear();
        self.for_each_beam(current, |p, _| out.push(p));
    }

    /// [`Self::points_relative_to`], with each point's beam origin (the lidar at its
    /// keyframe, in the same frame) into `origins`, parallel to `points`.
    pub fn beams_relative_to(
        &self,
        current: &Pose2,
        points: &mut Vec<[f32; 2]>,
        origins: &mut Vec<[f32; 2]>,
    ) {
        points.clear();
        origins.clear();
        self.for_each_beam(current, |p, o| {
            points.push(p);
            origins.push(o);
        });
    }

    /// Per keyframe, in the order [`Self::beams_relative_to`] lists them (newest first):
    /// how many points it holds, and its clear beams (no return within the range) relative to
    /// odometry pose `current`, into `out`.
    pub fn views_relative_to(&self, current: &Pose2, out: &mut KeyframeViews) {
        out.sizes.clear();
        out.clear_ends.clear();
        out.clear_origins.clear();
        out.clear_sizes.clear();
        let capacity = self.odometry.len();
        for k in 0..self.len {
            let slot = (self.next + capacity - 1 - k) % capacity;
            out.sizes.push(self.points[slot].len());
            out.clear_sizes.push(self.clear[slot].len());
            let relative = current.between(&self.odometry[slot]);
            let o = self.origins[slot];
            let (ox, oy) = relative.transform_point(f64::from(o[0]), f64::from(o[1]));
            for p in &self.clear[slot] {
                let (x, y) = relative.transform_point(f64::from(p[0]), f64::from(p[1]));
                out.clear_ends.push([x as f32, y as f32]);
                out.clear_origins.push([ox as f32, oy as f32]);
            }
        }
    }

    /// Each keyframe's points, newest first, with their origin, relative to `current`.
    fn for_each_beam(&self, current: &Pose2, mut each: impl FnMut([f32; 2], [f32; 2])) {
        let capacity = self.odometry.len();
        for k in 0..self.len {
            let slot = (self.next + capacity - 1 - k) % capacity;
            let relative = current.between(&self.odometry[slot]);
            let o = self.origins[slot];
            let (ox, oy) = relative.transform_point(f64::from(o[0]), f64::from(o[1]));
            let origin = [ox as f32, oy as f32];
            for p in &self.points[slot] {
                let (x, y) = relative.transform_point(f64::from(p[0]), f64::from(p[1]));
                each([x as f32, y as f32], origin);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MOUNT: LidarMount = LidarMount {
        x_m: 0.0,
        y_m: 0.0,
        yaw_rad: 0.0,
    };

    fn policy() -> KeyframePolicy {
        KeyframePolicy {
            capacity: 2,
            min_distance_m: 0.3,
            min_rotation_rad: 0.5,
            beam_stride: 1,
            min_range_m: 0.15,
            max_range_m: 8.0,
        }
    }

    #[test]
    fn beams_without_a_return_within_the_range_are_kept_as_clear_beams() {
        let mut k = ScanKeyframes::default();
        let p = KeyframePolicy {
            max_range_m: 5.0,
            ..policy()
        };
        // No return (0), a return beyond the range, one within it, and bad beams.
        let ranges = [0.0, 6.5, 2.0, f32::NAN, -1.0, 0.1];
        let angles = [0.0, std::f32::consts::FRAC_PI_2, 0.0, 1.0, 1.0, 1.0];
        assert!(k.offer(&Pose2::new(1.0, 0.0, 0.0), &ranges, &angles, &MOUNT, &p));
        assert!(k.offer(&Pose2::new(2.0, 0.0, 0.0), &[0.0], &[0.0], &MOUNT, &p));
        let mut views = KeyframeViews::default();
        k.views_relative_to(&Pose2::new(2.0, 0.0, 0.0), &mut views);
        let KeyframeViews {
            sizes,
            clear_ends: ends,
            clear_origins: origins,
            clear_sizes,
        } = views;
        // Newest first: the second keyframe's one clear beam, then the first's two.
        assert_eq!(sizes, [0, 1]);
        assert_eq!(clear_sizes, [1, 2]);
        let expected = [
            ([5.0, 0.0], [0.0, 0.0]),
            ([4.0, 0.0], [-1.0, 0.0]),
            ([-1.0, 5.0], [-1.0, 0.0]),
        ];
        for ((e, o), (want_e, want_o)) in ends.iter().zip(&origins).zip(expected) {
            for i in 0..2 {
                assert!((e[i] - want_e[i]).abs() < 1e-5, "{ends:?}");
                assert!((o[i] - want_o[i]).abs() < 1e-5, "{origins:?}");
            }
        }
    }

    #[test]
    fn keyframes_are_kept_on_motion_and_placed_by_odometry() {
        let mut k = ScanKeyframes::default();
        let p = policy();
        // A point 1 m ahead, seen from the origin.
        assert!(k.offer(&Pose2::new(0.0, 0.0, 0.0), &[1.0], &[0.0], &MOUNT, &p));
        assert!(!k.offer(&Pose2::new(0.1, 0.0, 0.1), &[1.0], &[0.0], &MOUNT, &p));
        // Too short or bad beams are dropped.
        assert!(k.offer(
            &Pose2::new(0.5, 0.0, 0.0),
            &[0.1, f32::NAN],
            &[0.0, 0.0],
            &MOUNT,
            &p
        ));
        let mut out = Vec::new();
        k.points_relative_to(&Pose2::new(0.5, 0.0, 0.0), &mut out);
        // The first keyframe's point (1, 0) world is 0.5 m ahead of the current pose.
        assert_eq!(out.len(), 1);
        assert!(
            (out[0][0] - 0.5).abs() < 1e-6 && out[0][1].abs() < 1e-6,
            "{out:?}"
        );
        // Its beam started at the first keyframe's lidar, 0.5 m behind.
        let (mut points, mut origins) = (Vec::new(), Vec::new());
        k.beams_relative_to(&Pose2::new(0.5, 0.0, 0.0), &mut points, &mut origins);
        assert_eq!(points, out);
        assert_eq!(origins.len(), 1);
        assert!(
            (origins[0][0] + 0.5).abs() < 1e-6 && origins[0][1].abs() < 1e-6,
            "{origins:?}"
        );
        // A ring: the third keyframe replaces the first.
        assert!(k.offer(&Pose2::new(0.5, 0.0, 1.0), &[2.0], &[0.0], &MOUNT, &p));
        assert_eq!(k.len(), 2);
        k.points_relative_to(&Pose2::new(0.5, 0.0, 1.0), &mut out);
        assert_eq!(out.len(), 1);
        assert!((out[0][0] - 2.0).abs() < 1e-6);
    }
}
