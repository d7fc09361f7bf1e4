//! The protobuf schema of botlab's own channels: the raw sensor inputs ([`super::raw`]) and
//! the plotted telemetry ([`super::telemetry`]), one `FileDescriptorSet` (package `botlab`)
//! built with `prost-types`, so that the Foxglove app decodes every channel with no set-up.

use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

/// Schema (message) name of `/cmd_vel`.
pub const VELOCITY_COMMAND_SCHEMA: &str = "botlab.VelocityCommand";
/// Schema name of `/wheel_speeds`.
pub const WHEEL_SPEEDS_SCHEMA: &str = "botlab.WheelSpeeds";
/// Schema name of `/particle_stats`.
pub const PARTICLE_STATS_SCHEMA: &str = "botlab.ParticleStats";

/// The protobuf schema of botlab's own messages (a serialized `FileDescriptorSet`, as MCAP and
/// the Foxglove app take it; each channel names its message in it). Field numbers and types
/// match the messages' `prost` attributes; the test `schema_describes_what_is_encoded` checks
/// them against encoded bytes.
pub fn protobuf_schema() -> Vec<u8> {
    use prost::Message;
    let field = |name: &str, number: i32, ty: Type, label: Label, type_name: Option<&str>| {
        FieldDescriptorProto {
            name: Some(name.to_string()),
            number: Some(number),
            label: Some(label as i32),
            r#type: Some(ty as i32),
            type_name: type_name.map(str::to_string),
            json_name: Some(name.to_string()),
            ..Default::default()
        }
    };
    let one = |name: &str, number: i32, ty: Type| field(name, number, ty, Label::Optional, None);
    let many = |name: &str, number: i32, ty: Type| field(name, number, ty, Label::Repeated, None);
    let message = |name: &str, fields: Vec<FieldDescriptorProto>| DescriptorProto {
        name: Some(name.to_string()),
        field: fields,
        ..Default::default()
    };
    let file = FileDescriptorProto {
        name: Some("botlab.proto".to_string()),
        package: Some("botlab".to_string()),
        syntax: Some("proto3".to_string()),
        message_type: vec![
            message(
                "RawTick",
                vec![
                    one("tick", 1, Type::Uint64),
                    one("now_s", 2, Type::Double),
                    field(
                        "encoders",
                        3,
                        Type::Message,
                        Label::Optional,
                        Some(".botlab.EncoderReading"),
                    ),
                    field(
                        "imu",
                        4,
                        Type::Message,
                        Label::Optional,
                        Some(".botlab.GyroReading"),
                    ),
                ],
            ),
            message(
                "EncoderReading",
                vec![
                    one("left_counts", 1, Type::Sint64),
                    one("right_counts", 2, Type::Sint64),
                    one("time_s", 3, Type::Double),
                    one("sequence", 4, Type::Uint64),
                    one("counts_per_revolution", 5, Type::Double),
                ],
            ),
            message(
                "GyroReading",
                vec![
                    one("gyro_z_rad_s", 1, Type::Double),
                    one("time_s", 2, Type::Double),
                    one("sequence", 3, Type::Uint64),
                ],
            ),
            message(
                "VelocityCommand",
                vec![
                    one("linear_m_s", 1, Type::Double),
                    one("angular_rad_s", 2, Type::Double),
                ],
            ),
            message(
                "WheelSpeeds",
                vec![
                    one("commanded_left_rad_s", 1, Type::Double),
                    one("commanded_right_rad_s", 2, Type::Double),
                    one("measured_left_rad_s", 3, Type::Double),
                    one("measured_right_rad_s", 4, Type::Double),
                ],
            ),
            message(
                "ParticleStats",
                vec![
                    one("particles", 1, Type::Uint64),
                    one("effective_sample_size", 2, Type::Double),
                ],
            ),
            message(
                "RawScan",
                vec![
                    one("tick", 1, Type::Uint64),
                    one("sequence", 2, Type::Uint64),
                    many("ranges_m", 3, Type::Float),
                    many("angles_rad", 4, Type::Float),
                    one("quality", 5, Type::Bytes),
                    many("times_s", 6, Type::Double),
                ],
            ),
        ],
        ..Default::default()
    };
    FileDescriptorSet { file: vec![file] }.encode_to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recording::raw::{
        EncoderReading, GyroReading, RawScanMessage, RawTickMessage, SCAN_SCHEMA, TICK_SCHEMA,
    };
    use crate::recording::telemetry::{ParticleStats, VelocityCommand, WheelSpeeds};

    /// Walk `bytes` (one message of `descriptor`) key by key: every field is declared with
    /// the wire type it was encoded with; nested messages are walked too. Returns the
    /// `Message.field` names seen and each varint's raw value.
    fn walk(
        bytes: &[u8],
        descriptor: &DescriptorProto,
        set: &FileDescriptorSet,
        seen: &mut std::collections::BTreeMap<String, u64>,
    ) {
        use prost::encoding::{WireType, decode_key, decode_varint};
        let mut buf = bytes;
        while !buf.is_empty() {
            let (number, wire) = decode_key(&mut buf).expect("a field key");
            let field = descriptor
                .field
                .iter()
                .find(|f| f.number() == number as i32)
                .unwrap_or_else(|| panic!("{} has no field {number}", descriptor.name()));
            let name = format!("{}.{}", descriptor.name(), field.name());
            let expected = match (field.r#type(), field.label()) {
                (_, Label::Repeated) | (Type::Message | Type::Bytes, _) => {
                    WireType::LengthDelimited
                }
                (Type::Double, _) => WireType::SixtyFourBit,
                (Type::Float, _) => WireType::ThirtyTwoBit,
                _ => WireType::Varint,
            };
            assert_eq!(wire, expected, "{name}");
            let mut value = 0;
            match wire {
                WireType::Varint => value = decode_varint(&mut buf).expect("a varint"),
                WireType::SixtyFourBit => buf = &buf[8..],
                WireType::ThirtyTwoBit => buf = &buf[4..],
                _ => {
                    let len = decode_varint(&mut buf).expect("a length") as usize;
                    let (inner, rest) = buf.split_at(len);
                    match field.r#type() {
                        Type::Message => {
                            let nested = set.file[0]
                                .message_type
                                .iter()
                                .find(|m| {
                                    Some(format!(".botlab.{}", m.name()).as_str())
                                        == field.type_name.as_deref()
                                })
                                .unwrap_or_else(|| panic!("{name}: type not in the schema"));
                            walk(inner, nested, set, seen);
                        }
                        Type::Float => assert_eq!(len % 4, 0, "{name} is packed"),
                        Type::Double => assert_eq!(len % 8, 0, "{name} is packed"),
                        _ => {}
                    }
                    buf = rest;
                }
            }
            seen.insert(name, value);
        }
    }

    #[test]
    fn schema_describes_what_is_encoded() {
        use prost::Message;
        let set = FileDescriptorSet::decode(&protobuf_schema()[..]).expect("the schema decodes");
        let descriptor = |name: &str| {
            set.file[0]
                .message_type
                .iter()
                .find(|m| m.name() == name)
                .unwrap_or_else(|| panic!("{name} is in the schema"))
        };
        for schema_name in [
            TICK_SCHEMA,
            SCAN_SCHEMA,
            VELOCITY_COMMAND_SCHEMA,
            WHEEL_SPEEDS_SCHEMA,
            PARTICLE_STATS_SCHEMA,
        ] {
            let name = schema_name.strip_prefix("botlab.").expect("package botlab");
            descriptor(name);
        }
        // Every field non-default, so that every one is encoded.
        let tick = RawTickMessage {
            tick: 7,
            now_s: 0.14,
            encoders: Some(EncoderReading {
                left_counts: -3,
                right_counts: 5,
                time_s: 0.13,
                sequence: 2,
                counts_per_revolution: 3744.0,
            }),
            imu: Some(GyroReading {
                gyro_z_rad_s: -0.5,
                time_s: 0.12,
                sequence: 4,
            }),
        };
        let scan = RawScanMessage {
            tick: 7,
            sequence: 1,
            ranges_m: vec![1.5, 0.0],
            angles_rad: vec![0.0, 3.1],
            quality: vec![47, 0],
            times_s: vec![0.1, 0.11],
        };
        let command = VelocityCommand {
            linear_m_s: 0.2,
            angular_rad_s: -0.1,
        };
        let speeds = WheelSpeeds {
            commanded_left_rad_s: 1.0,
            commanded_right_rad_s: 2.0,
            measured_left_rad_s: 3.0,
            measured_right_rad_s: 4.0,
        };
        let stats = ParticleStats {
            particles: 300,
            effective_sample_size: 12.5,
        };
        let mut seen = std::collections::BTreeMap::new();
        let encoded: [(&str, Vec<u8>); 5] = [
            ("RawTick", tick.encode_to_vec()),
            ("RawScan", scan.encode_to_vec()),
            ("VelocityCommand", command.encode_to_vec()),
            ("WheelSpeeds", speeds.encode_to_vec()),
            ("ParticleStats", stats.encode_to_vec()),
        ];
        for (name, bytes) in &encoded {
            walk(bytes, descriptor(name), &set, &mut seen);
        }
        let declared: Vec<String> = set.file[0]
            .message_type
            .iter()
            .flat_map(|m| {
                m.field
                    .iter()
                    .map(move |f| format!("{}.{}", m.name(), f.name()))
            })
            .collect();
        assert_eq!(
            seen.keys().cloned().collect::<Vec<_>>(),
            {
                let mut d = declared.clone();
                d.sort();
                d
            },
            "every declared field is encoded, and only those"
        );
        // sint64 is zigzag-encoded: -3 is 5 on the wire (int64 would be ten bytes of 0xFF...).
        assert_eq!(seen["EncoderReading.left_counts"], 5);
        assert_eq!(seen["RawTick.tick"], 7);
        // And back, bit for bit.
        assert_eq!(RawTickMessage::decode(&tick.encode_to_vec()[..]), Ok(tick));
        assert_eq!(RawScanMessage::decode(&scan.encode_to_vec()[..]), Ok(scan));
    }
}
