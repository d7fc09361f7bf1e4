//! The raw sensor channels: what Sense produced each tick, exactly, so that `botlab replay`
//! can feed the core the same inputs.
//!
//! Format 3 (written now): `/raw/tick` (the clock, and the encoder and gyro readings that
//! arrived that tick, the encoders as the core gets them: forward-positive counts and their
//! resolution) and `/raw/scan` (each revolution's four per-beam vectors) in protobuf,
//! with a schema the Foxglove app decodes and plots. Protobuf keeps floats bit for bit and
//! packs a scan's vectors as raw little-endian arrays: encoding one costs a copy, where JSON
//! spent about 30 % of the recording's time formatting 1,440 floats a revolution. Format 2 (the
//! same messages with the control board's own counts, no resolution) and format 1 (JSON
//! `/raw/clock`, `/raw/encoders`, `/raw/imu`, `/raw/scan`, board counts too) are still read:
//! replay turns their counts with the recorded board's encoder section. `/raw/link` is JSON
//! in all: it is written only when the link health changes.

use super::schema::schema_message;
use serde::{Deserialize, Serialize};
use std::borrow::Cow;

/// Topic of [`RawTickMessage`] (format 2).
pub const TICK_TOPIC: &str = "/raw/tick";
/// Schema (protobuf message) name of [`TICK_TOPIC`] (in [`super::schema`]).
pub const TICK_SCHEMA: &str = "botlab.RawTick";
/// Schema (protobuf message) name of [`SCAN_TOPIC`] in format 2.
pub const SCAN_SCHEMA: &str = "botlab.RawScan";

schema_message! {
    #[schema_name = "RawTick"]
    /// One tick of formats 2 and 3: the schedule clock after Sense, and the readings that
    /// arrived.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct RawTickMessage {
        /// Tick number (`Clock::tick`).
        #[prost(uint64, tag = "1")]
        pub tick: u64,
        /// Time since start, s.
        #[prost(double, tag = "2")]
        pub now_s: f64,
        /// A new encoder reading, if one arrived this tick.
        #[prost(message, optional, tag = "3")]
        pub encoders: Option<EncoderReading>,
        /// A new gyro reading, if one arrived this tick.
        #[prost(message, optional, tag = "4")]
        pub imu: Option<GyroReading>,
    }
}

schema_message! {
    /// An encoder reading inside a [`RawTickMessage`]: format 3's is the
    /// [`WheelEncoders`](crate::components::WheelEncoders) the core got; format 2's has the
    /// board's own counts (its polarity) and no resolution (0).
    #[derive(Clone, Copy, PartialEq, prost::Message)]
    pub struct EncoderReading {
        /// Left wheel, counts (format 3: forward positive; 2: board polarity).
        #[prost(sint64, tag = "1")]
        pub left_counts: i64,
        /// Right wheel, counts.
        #[prost(sint64, tag = "2")]
        pub right_counts: i64,
        /// Reading time, s.
        #[prost(double, tag = "3")]
        pub time_s: f64,
        /// The reading's sequence number.
        #[prost(uint64, tag = "4")]
        pub sequence: u64,
        /// Counts per wheel revolution (format 3).
        #[prost(double, tag = "5")]
        pub counts_per_revolution: f64,
    }
}

schema_message! {
    /// A gyro reading inside a [`RawTickMessage`].
    #[derive(Clone, Copy, PartialEq, prost::Message)]
    pub struct GyroReading {
        /// Turn rate about z, rad/s.
        #[prost(double, tag = "1")]
        pub gyro_z_rad_s: f64,
        /// Reading time, s.
        #[prost(double, tag = "2")]
        pub time_s: f64,
        /// The reading's sequence number.
        #[prost(uint64, tag = "3")]
        pub sequence: u64,
    }
}

schema_message! {
    #[schema_name = "RawScan"]
    /// A lidar revolution of format 2, with every beam's angle, range, quality and time (the
    /// [`LidarScan`](crate::components::LidarScan) contract's four vectors). The recorder keeps
    /// one and refills its vectors in place.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct RawScanMessage {
        /// Tick it arrived on.
        #[prost(uint64, tag = "1")]
        pub tick: u64,
        /// The revolution's sequence number.
        #[prost(uint64, tag = "2")]
        pub sequence: u64,
        /// Range per beam, m (0: no return).
        #[prost(float, repeated, tag = "3")]
        pub ranges_m: Vec<f32>,
        /// Angle per beam in the robot frame, rad.
        #[prost(float, repeated, tag = "4")]
        pub angles_rad: Vec<f32>,
        /// Quality per beam, one byte each.
        #[prost(bytes = "vec", tag = "5")]
        pub quality: Vec<u8>,
        /// Acquisition time per beam, s.
        #[prost(double, repeated, tag = "6")]
        pub times_s: Vec<f64>,
    }
}

impl RawTickMessage {
    /// The clock of this tick.
    pub fn clock(&self) -> RawClock {
        RawClock {
            tick: self.tick,
            now_s: self.now_s,
        }
    }

    /// The gyro reading, as format 1 held it.
    pub fn raw_imu(&self) -> Option<RawImu> {
        self.imu.map(|g| RawImu {
            tick: self.tick,
            gyro_z_rad_s: g.gyro_z_rad_s,
            time_s: g.time_s,
            sequence: g.sequence,
        })
    }
}

/// Topic of [`RawClock`] (format 1).
pub const CLOCK_TOPIC: &str = "/raw/clock";
/// Topic of [`RawEncoders`] (format 1).
pub const ENCODERS_TOPIC: &str = "/raw/encoders";
/// Topic of [`RawImu`] (format 1).
pub const IMU_TOPIC: &str = "/raw/imu";
/// Topic of [`RawScanMessage`] (format 2) and [`RawScan`] (format 1).
pub const SCAN_TOPIC: &str = "/raw/scan";
/// Topic of [`RawLink`].
pub const LINK_TOPIC: &str = "/raw/link";

/// The schedule clock after Sense, every tick (format 1's `/raw/clock`; replay's in-memory
/// form of both formats).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RawClock {
    /// Tick number (`Clock::tick`).
    pub tick: u64,
    /// Time since start, s.
    pub now_s: f64,
}

/// Format 1's `/raw/encoders`: a new encoder reading, the board's own counts (written on the
/// tick it arrived).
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

/// Format 1's `/raw/scan` (JSON): a new lidar revolution with every beam's angle, range,
/// quality and time.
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
