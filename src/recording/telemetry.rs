//! The botlab-specific channels a person plots: `/cmd_vel`, `/wheel_speeds`,
//! `/particle_stats`. Protobuf with their schema ([`super::schema`]), as the raw channels are:
//! JSON cost a float formatting per number, every tick. Format 1 recordings had them in JSON
//! with the same field names, which these types also read.

use super::schema::schema_message;
use serde::Deserialize;

schema_message! {
    /// `/cmd_vel`: the body velocity command.
    #[derive(Clone, Copy, PartialEq, prost::Message, Deserialize)]
    pub struct VelocityCommand {
        /// Forward speed, m/s.
        #[prost(double, tag = "1")]
        pub linear_m_s: f64,
        /// Turn rate, rad/s.
        #[prost(double, tag = "2")]
        pub angular_rad_s: f64,
    }
}

schema_message! {
    /// `/wheel_speeds`: the board's targets and the speeds the encoders measured.
    #[derive(Clone, Copy, PartialEq, prost::Message, Deserialize)]
    pub struct WheelSpeeds {
        /// Left target, rad/s.
        #[prost(double, tag = "1")]
        pub commanded_left_rad_s: f64,
        /// Right target, rad/s.
        #[prost(double, tag = "2")]
        pub commanded_right_rad_s: f64,
        /// Left, measured by the encoders, rad/s.
        #[prost(double, tag = "3")]
        pub measured_left_rad_s: f64,
        /// Right, measured, rad/s.
        #[prost(double, tag = "4")]
        pub measured_right_rad_s: f64,
    }
}

schema_message! {
    /// `/particle_stats`: the particle filter's size and effective sample size.
    #[derive(Clone, Copy, PartialEq, prost::Message, Deserialize)]
    pub struct ParticleStats {
        /// Particles in the set.
        #[prost(uint64, tag = "1")]
        pub particles: u64,
        /// Effective sample size of their weights.
        #[prost(double, tag = "2")]
        pub effective_sample_size: f64,
    }
}

/// Decode a message of these channels: protobuf (format 2) or JSON (format 1), as the
/// channel's `message_encoding` says.
pub fn decode<T: prost::Message + Default + for<'de> Deserialize<'de>>(
    message_encoding: &str,
    data: &[u8],
) -> Result<T, String> {
    if message_encoding == "protobuf" {
        T::decode(data).map_err(|e| e.to_string())
    } else {
        serde_json::from_slice(data).map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    #[test]
    fn both_encodings_decode() {
        let speeds = WheelSpeeds {
            commanded_left_rad_s: 1.5,
            commanded_right_rad_s: -0.25,
            measured_left_rad_s: 1.4,
            measured_right_rad_s: 0.1 + 0.2,
        };
        assert_eq!(decode("protobuf", &speeds.encode_to_vec()), Ok(speeds));
        let json = br#"{"commanded_left_rad_s":1.5,"commanded_right_rad_s":-0.25,"measured_left_rad_s":1.4,"measured_right_rad_s":0.30000000000000004}"#;
        assert_eq!(decode::<WheelSpeeds>("json", json), Ok(speeds));
        let stats: ParticleStats =
            decode("json", br#"{"particles":300,"effective_sample_size":12.5}"#).expect("JSON");
        assert_eq!(stats.particles, 300);
        assert!(decode::<ParticleStats>("json", b"{").is_err());
        assert!(decode::<ParticleStats>("protobuf", &[0x0A, 0xFF]).is_err());
    }
}
