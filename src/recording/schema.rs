//! The protobuf schema of botlab's own channels: the raw sensor inputs ([`super::raw`]) and
//! the plotted telemetry ([`super::telemetry`]), one `FileDescriptorSet` (package `botlab`)
//! built with `prost-types`, so that the Foxglove app decodes every channel with no set-up.
//!
//! Each message is declared once, as a `prost` struct inside [`schema_message!`]: the struct
//! and its attributes pass through unchanged (the encoding is prost's own), and the same field
//! attributes give its descriptor. A `.proto` compiled at build time would be the other single
//! source, but building its compiler (`protox`), its code generator (`prost-build`) and their
//! dependencies (40 more build units: regex, logos, prost-reflect, miette, petgraph...) costs
//! about 175 CPU-seconds, about 1.5 minutes on CI's 2 cores, in every clean build; this
//! costs none.

use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

/// Schema (message) name of `/cmd_vel`.
pub const VELOCITY_COMMAND_SCHEMA: &str = "botlab.VelocityCommand";
/// Schema name of `/wheel_speeds`.
pub const WHEEL_SPEEDS_SCHEMA: &str = "botlab.WheelSpeeds";
/// Schema name of `/particle_stats`.
pub const PARTICLE_STATS_SCHEMA: &str = "botlab.ParticleStats";

/// The protobuf package of every botlab message.
const PACKAGE: &str = "botlab";

/// A message of the schema, as [`schema_message!`] declares it.
pub trait SchemaMessage {
    /// Its name in package `botlab` (`RawTick` for `botlab.RawTick`).
    const NAME: &'static str;
    /// Its fields, in declaration order.
    fn fields() -> Vec<FieldDescriptorProto>;

    /// Its descriptor.
    fn descriptor() -> DescriptorProto {
        DescriptorProto {
            name: Some(Self::NAME.to_string()),
            field: Self::fields(),
            ..Default::default()
        }
    }
}

/// A field that holds a nested message (prost declares them `Option<T>`): its type's full name.
pub trait NestedMessage {
    fn type_name() -> String;
}

impl<T: SchemaMessage> NestedMessage for Option<T> {
    fn type_name() -> String {
        format!(".{PACKAGE}.{}", T::NAME)
    }
}

/// The protobuf schema of botlab's own messages (a serialized `FileDescriptorSet`, as MCAP and
/// the Foxglove app take it; each channel names its message in it).
pub fn protobuf_schema() -> Vec<u8> {
    use super::raw::{EncoderReading, GyroReading, RawScanMessage, RawTickMessage};
    use super::telemetry::{ParticleStats, VelocityCommand, WheelSpeeds};
    use prost::Message;
    let file = FileDescriptorProto {
        name: Some(format!("{PACKAGE}.proto")),
        package: Some(PACKAGE.to_string()),
        syntax: Some("proto3".to_string()),
        message_type: vec![
            RawTickMessage::descriptor(),
            EncoderReading::descriptor(),
            GyroReading::descriptor(),
            VelocityCommand::descriptor(),
            WheelSpeeds::descriptor(),
            ParticleStats::descriptor(),
            RawScanMessage::descriptor(),
        ],
        ..Default::default()
    };
    FileDescriptorSet { file: vec![file] }.encode_to_vec()
}

/// One field's descriptor (proto3: a scalar or message is `optional`, a vector `repeated`).
pub fn field_descriptor(
    name: &str,
    number: i32,
    ty: Type,
    label: Label,
    type_name: Option<String>,
) -> FieldDescriptorProto {
    FieldDescriptorProto {
        name: Some(name.to_string()),
        number: Some(number),
        label: Some(label as i32),
        r#type: Some(ty as i32),
        type_name,
        json_name: Some(name.to_string()),
        ..Default::default()
    }
}

/// A `prost` tag (`tag = "3"`) as a field number; evaluated at compile time, so that a tag
/// that is not a decimal number fails the build.
pub const fn tag_number(tag: &str) -> i32 {
    let digits = tag.as_bytes();
    assert!(!digits.is_empty(), "a prost tag is a decimal number");
    let mut number = 0i32;
    let mut i = 0;
    while i < digits.len() {
        let digit = digits[i];
        assert!(digit.is_ascii_digit(), "a prost tag is a decimal number");
        number = number * 10 + (digit - b'0') as i32;
        i += 1;
    }
    number
}

/// Declare a message of the schema: a `prost` struct, written as usual, whose fields carry
/// `#[prost(...)]` attributes and doc comments only. It is emitted as written, and
/// implements [`SchemaMessage`] from the same attributes. Its schema name is the struct's,
/// or the one given first as `#[schema_name = "..."]`.
macro_rules! schema_message {
    (
        #[schema_name = $schema_name:expr]
        $(#[$meta:meta])*
        $vis:vis struct $name:ident {
            $(
                $(#[doc = $doc:literal])*
                #[prost($($attr:tt)*)]
                $field_vis:vis $field:ident: $ty:ty,
            )*
        }
    ) => {
        $(#[$meta])*
        $vis struct $name {
            $(
                $(#[doc = $doc])*
                #[prost($($attr)*)]
                $field_vis $field: $ty,
            )*
        }

        impl $crate::recording::schema::SchemaMessage for $name {
            const NAME: &'static str = $schema_name;
            fn fields() -> Vec<::prost_types::FieldDescriptorProto> {
                vec![$(
                    $crate::recording::schema::schema_field!(stringify!($field), $ty, $($attr)*)
                ),*]
            }
        }
    };
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident { $($fields:tt)* }
    ) => {
        $crate::recording::schema::schema_message! {
            #[schema_name = stringify!($name)]
            $(#[$meta])*
            $vis struct $name { $($fields)* }
        }
    };
}

/// The descriptor of one field from its `prost` attribute (the kinds botlab's messages use;
/// any other fails to compile).
macro_rules! schema_field {
    ($name:expr, $ty:ty, message, optional, tag = $tag:literal) => {
        $crate::recording::schema::field_descriptor(
            $name,
            const { $crate::recording::schema::tag_number($tag) },
            ::prost_types::field_descriptor_proto::Type::Message,
            ::prost_types::field_descriptor_proto::Label::Optional,
            Some(<$ty as $crate::recording::schema::NestedMessage>::type_name()),
        )
    };
    ($name:expr, $ty:ty, bytes = "vec", tag = $tag:literal) => {
        $crate::recording::schema::field_descriptor(
            $name,
            const { $crate::recording::schema::tag_number($tag) },
            ::prost_types::field_descriptor_proto::Type::Bytes,
            ::prost_types::field_descriptor_proto::Label::Optional,
            None,
        )
    };
    ($name:expr, $ty:ty, $scalar:ident, repeated, tag = $tag:literal) => {
        $crate::recording::schema::field_descriptor(
            $name,
            const { $crate::recording::schema::tag_number($tag) },
            $crate::recording::schema::scalar_type!($scalar),
            ::prost_types::field_descriptor_proto::Label::Repeated,
            None,
        )
    };
    ($name:expr, $ty:ty, $scalar:ident, tag = $tag:literal) => {
        $crate::recording::schema::field_descriptor(
            $name,
            const { $crate::recording::schema::tag_number($tag) },
            $crate::recording::schema::scalar_type!($scalar),
            ::prost_types::field_descriptor_proto::Label::Optional,
            None,
        )
    };
}

/// A `prost` scalar kind as its descriptor type (those the messages use, and their kin).
macro_rules! scalar_type {
    (double) => {
        ::prost_types::field_descriptor_proto::Type::Double
    };
    (float) => {
        ::prost_types::field_descriptor_proto::Type::Float
    };
    (int32) => {
        ::prost_types::field_descriptor_proto::Type::Int32
    };
    (int64) => {
        ::prost_types::field_descriptor_proto::Type::Int64
    };
    (uint32) => {
        ::prost_types::field_descriptor_proto::Type::Uint32
    };
    (uint64) => {
        ::prost_types::field_descriptor_proto::Type::Uint64
    };
    (sint32) => {
        ::prost_types::field_descriptor_proto::Type::Sint32
    };
    (sint64) => {
        ::prost_types::field_descriptor_proto::Type::Sint64
    };
    (bool) => {
        ::prost_types::field_descriptor_proto::Type::Bool
    };
}

pub(crate) use {scalar_type, schema_field, schema_message};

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
    fn each_prost_kind_is_the_protobuf_type_of_its_name() {
        // The wire walk below cannot tell sint64 from int64 (both varints): check the table.
        let kinds = [
            ("double", scalar_type!(double)),
            ("float", scalar_type!(float)),
            ("int32", scalar_type!(int32)),
            ("int64", scalar_type!(int64)),
            ("uint32", scalar_type!(uint32)),
            ("uint64", scalar_type!(uint64)),
            ("sint32", scalar_type!(sint32)),
            ("sint64", scalar_type!(sint64)),
            ("bool", scalar_type!(bool)),
        ];
        for (kind, ty) in kinds {
            assert_eq!(ty.as_str_name(), format!("TYPE_{}", kind.to_uppercase()));
        }
        assert_eq!(tag_number("1"), 1);
        assert_eq!(tag_number("536870911"), 536_870_911);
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
