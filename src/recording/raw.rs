//! The raw sensor channels: what Sense produced each tick, exactly, so that `botlab replay`
//! can feed the core the same inputs. JSON (with a JSON schema, so the Foxglove app plots
//! them); floats are written in their shortest round-trip form and parsed back exactly.

use serde::{Deserialize, Serialize};
use std::borrow::Cow;

/// Topic of [`RawClock`].
pub const CLOCK_TOPIC: &str = "/raw/clock";
/// Topic of [`RawEncoders`].
pub const ENCODERS_TOPIC: &str = "/raw/encoders";
/// Topic of [`RawImu`].
pub const IMU_TOPIC: &str = "/raw/imu";
/// Topic of [`RawScan`].
pub const SCAN_TOPIC: &str = "/raw/scan";
/// Topic of [`RawLink`].
pub const LINK_TOPIC: &str = "/raw/link";

/// The schedule clock after Sense, every tick.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RawClock {
    /// Tick number (`Clock::tick`).
    pub tick: u64,
    /// Time since start, s.
    pub now_s: f64,
}

/// A new encoder reading (written on the tick it arrived).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RawEncoders {
    /// Tick it arrived on.
    pub tick: u64,
    /// Left wheel, counts (board polarity).
    pub left_ticks: i64,
    /// Right wheel, counts.
    pub right_ticks: i64,
    /// Reading time, s.
    pub time_s: f64,
    /// The reading's sequence number.
    pub sequence: u64,
}

/// A new gyro reading.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RawImu {
    /// Tick it arrived on.
    pub tick: u64,
    /// Turn rate about z, rad/s.
    pub gyro_z_rad_s: f64,
    /// Reading time, s.
    pub time_s: f64,
    /// The reading's sequence number.
    pub sequence: u64,
}

/// A new lidar revolution with every beam's angle, range, quality and time (the
/// [`LidarScan`](crate::components::LidarScan) contract's four vectors).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RawScan<'a> {
    /// Tick it arrived on.
    pub tick: u64,
    /// The revolution's sequence number.
    pub sequence: u64,
    /// Range per beam, m (0: no return).
    pub ranges_m: Cow<'a, [f32]>,
    /// Angle per beam in the robot frame, rad.
    pub angles_rad: Cow<'a, [f32]>,
    /// Quality per beam.
    pub quality: Cow<'a, [u8]>,
    /// Acquisition time per beam, s.
    pub times_s: Cow<'a, [f64]>,
}

/// The platform's `LinkHealth` report, written on the tick it changed (the simulator's
/// never does: it has no links).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RawLink {
    /// Tick it changed on.
    pub tick: u64,
    /// The report from then on.
    pub health: crate::components::LinkHealth,
}

/// JSON schema of a message with integer `tick`/`sequence` and the given number fields.
pub(crate) fn json_schema(title: &str, numbers: &[&str], arrays: &[&str]) -> String {
    let mut properties: Vec<String> = numbers
        .iter()
        .map(|name| format!("\"{name}\":{{\"type\":\"number\"}}"))
        .collect();
    properties.extend(arrays.iter().map(|name| {
        format!("\"{name}\":{{\"type\":\"array\",\"items\":{{\"type\":\"number\"}}}}")
    }));
    format!(
        "{{\"title\":\"{title}\",\"type\":\"object\",\"properties\":{{{}}}}}",
        properties.join(",")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_survive_json_bit_for_bit() {
        let awkward_f64 = [0.1, 1.0 / 3.0, f64::MIN_POSITIVE, 123_456.789e-300, 2.0e-7];
        let awkward_f32 = [0.1f32, 1.0 / 3.0, f32::MIN_POSITIVE, 7.654_321, 1.0e-30];
        let scan = RawScan {
            tick: 3,
            sequence: 9,
            ranges_m: Cow::Borrowed(&awkward_f32),
            angles_rad: Cow::Borrowed(&awkward_f32),
            quality: Cow::Borrowed(&[0, 47, 63, 1, 2]),
            times_s: Cow::Borrowed(&awkward_f64),
        };
        let json = serde_json::to_vec(&scan).expect("serialises");
        let back: RawScan = serde_json::from_slice(&json).expect("parses");
        for (a, b) in back.times_s.iter().zip(&awkward_f64) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
        for (a, b) in back.ranges_m.iter().zip(&awkward_f32) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
        assert_eq!(back, scan);
        let schema: serde_json::Value =
            serde_json::from_str(&json_schema("RawScan", &["tick"], &["ranges_m"]))
                .expect("the schema is JSON");
        assert_eq!(schema["properties"]["ranges_m"]["type"], "array");
    }
}
