//! MBot Pi <-> Pico serial protocol (ROB550 W23 firmware generation,
//! `shared/specs/mbot-serial.md`): the topics, the packed message payloads and their
//! decoder's [`Protocol`]. The framing, shared with the current generation, is
//! [`super::mbot_frame`].
//!
//! All multi-byte values are little-endian, floats are IEEE-754 binary32.

use super::mbot_frame::{DecodeError, FrameDecoderOf, Protocol, build_frame};
use super::mbot_reading::{BoardReading, EncoderReading, ImuReading, OdometryReading};

/// Pi -> Pico: wall-clock timestamp ([`Timesync`]).
pub const TOPIC_TIMESYNC: u16 = 201;
/// Pico -> Pi: pose estimate ([`OdometryMsg`]).
pub const TOPIC_ODOMETRY: u16 = 210;
/// Pi -> Pico: overwrite the Pico's pose ([`OdometryMsg`]).
pub const TOPIC_RESET_ODOMETRY: u16 = 211;
/// Pico -> Pi: IMU sample ([`ImuMsg`]).
pub const TOPIC_IMU: u16 = 220;
/// Pi -> Pico: body velocity command ([`MotorCommandMsg`]). The omni build
/// reuses this id with a 20-byte payload, which this module rejects.
pub const TOPIC_MOTOR_COMMAND: u16 = 230;
/// Pico -> Pi: wheel encoders ([`EncodersMsg`]).
pub const TOPIC_ENCODERS: u16 = 240;
/// Pi -> Pico: overwrite the encoder counters ([`EncodersMsg`]).
pub const TOPIC_RESET_ENCODERS: u16 = 242;

/// Payload length in bytes for a topic this module understands, `None` otherwise.
pub fn expected_payload_len(topic: u16) -> Option<usize> {
    match topic {
        TOPIC_TIMESYNC => Some(Timesync::PAYLOAD_LEN),
        TOPIC_ODOMETRY | TOPIC_RESET_ODOMETRY => Some(OdometryMsg::PAYLOAD_LEN),
        TOPIC_IMU => Some(ImuMsg::PAYLOAD_LEN),
        TOPIC_MOTOR_COMMAND => Some(MotorCommandMsg::PAYLOAD_LEN),
        TOPIC_ENCODERS | TOPIC_RESET_ENCODERS => Some(EncodersMsg::PAYLOAD_LEN),
        _ => None,
    }
}

/// Time synchronisation (topic 201). The Pico uses only the first one it
/// receives, and sends no sensor data until it has one.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timesync {
    /// Pi wall clock, microseconds since the Unix epoch.
    pub utime_us: u64,
}

/// Pose (topics 210 ODOMETRY and 211 RESET_ODOMETRY).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct OdometryMsg {
    /// Pico clock plus sync offset, microseconds.
    pub utime_us: u64,
    /// Position x, metres.
    pub x_m: f32,
    /// Position y, metres.
    pub y_m: f32,
    /// Heading, radians (the reference firmware wraps it to `[0, 2*pi)`).
    pub theta_rad: f32,
}

/// IMU sample (topic 220).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ImuMsg {
    /// Timestamp, microseconds.
    pub utime_us: u64,
    /// Angular rate x, y, z, degrees per second (raw rc_mpu driver value).
    pub gyro_deg_s: [f32; 3],
    /// Linear acceleration x, y, z, metres per second squared.
    pub accel_m_s2: [f32; 3],
    /// Magnetic field x, y, z, microtesla (zeros on the W23 firmware).
    pub mag_ut: [f32; 3],
    /// DMP Tait-Bryan angles, radians: `[pitch (X), roll (Y), yaw (Z)]`.
    pub tait_bryan_rad: [f32; 3],
    /// IMU temperature, degrees Celsius.
    pub temperature_c: f32,
}

/// Differential-drive velocity command (topic 230). The Pico holds the last
/// command indefinitely (no command timeout in the W23 firmware).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MotorCommandMsg {
    /// Timestamp, microseconds.
    pub utime_us: u64,
    /// Forward speed, metres per second.
    pub trans_v_m_s: f32,
    /// Yaw rate, radians per second, counter-clockwise positive.
    pub angular_v_rad_s: f32,
}

/// Wheel encoders (topics 240 ENCODERS and 242 RESET_ENCODERS; a reset
/// writes the tick counts into the Pico's counters and ignores the deltas).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EncodersMsg {
    /// Timestamp, microseconds.
    pub utime_us: u64,
    /// Cumulative left encoder counts.
    pub left_ticks: i64,
    /// Cumulative right encoder counts.
    pub right_ticks: i64,
    /// Left counts since the previous control tick.
    pub left_delta: i16,
    /// Right counts since the previous control tick.
    pub right_delta: i16,
}

impl Timesync {
    /// Packed payload size in bytes.
    pub const PAYLOAD_LEN: usize = 8;

    fn write(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.utime_us.to_le_bytes());
    }

    fn read(r: &mut Reader<'_>) -> Option<Self> {
        Some(Self { utime_us: r.u64()? })
    }
}

impl OdometryMsg {
    /// Packed payload size in bytes.
    pub const PAYLOAD_LEN: usize = 20;

    fn write(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.utime_us.to_le_bytes());
        for v in [self.x_m, self.y_m, self.theta_rad] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }

    fn read(r: &mut Reader<'_>) -> Option<Self> {
        Some(Self {
            utime_us: r.u64()?,
            x_m: r.f32()?,
            y_m: r.f32()?,
            theta_rad: r.f32()?,
        })
    }
}

impl ImuMsg {
    /// Packed payload size in bytes.
    pub const PAYLOAD_LEN: usize = 60;

    fn write(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.utime_us.to_le_bytes());
        for triple in [
            &self.gyro_deg_s,
            &self.accel_m_s2,
            &self.mag_ut,
            &self.tait_bryan_rad,
        ] {
            for v in triple {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        out.extend_from_slice(&self.temperature_c.to_le_bytes());
    }

    fn read(r: &mut Reader<'_>) -> Option<Self> {
        Some(Self {
            utime_us: r.u64()?,
            gyro_deg_s: r.f32x3()?,
            accel_m_s2: r.f32x3()?,
            mag_ut: r.f32x3()?,
            tait_bryan_rad: r.f32x3()?,
            temperature_c: r.f32()?,
        })
    }
}

impl MotorCommandMsg {
    /// Packed payload size in bytes.
    pub const PAYLOAD_LEN: usize = 16;

    fn write(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.utime_us.to_le_bytes());
        out.extend_from_slice(&self.trans_v_m_s.to_le_bytes());
        out.extend_from_slice(&self.angular_v_rad_s.to_le_bytes());
    }

    fn read(r: &mut Reader<'_>) -> Option<Self> {
        Some(Self {
            utime_us: r.u64()?,
            trans_v_m_s: r.f32()?,
            angular_v_rad_s: r.f32()?,
        })
    }
}

impl EncodersMsg {
    /// Packed payload size in bytes.
    pub const PAYLOAD_LEN: usize = 28;

    fn write(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.utime_us.to_le_bytes());
        out.extend_from_slice(&self.left_ticks.to_le_bytes());
        out.extend_from_slice(&self.right_ticks.to_le_bytes());
        out.extend_from_slice(&self.left_delta.to_le_bytes());
        out.extend_from_slice(&self.right_delta.to_le_bytes());
    }

    fn read(r: &mut Reader<'_>) -> Option<Self> {
        Some(Self {
            utime_us: r.u64()?,
            left_ticks: r.i64()?,
            right_ticks: r.i64()?,
            left_delta: r.i16()?,
            right_delta: r.i16()?,
        })
    }
}

/// Little-endian cursor over a payload; every read is bounds-checked.
struct Reader<'a> {
    rest: &'a [u8],
}

impl<'a> Reader<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Self { rest: bytes }
    }

    fn take<const N: usize>(&mut self) -> Option<[u8; N]> {
        let (head, rest) = self.rest.split_first_chunk::<N>()?;
        self.rest = rest;
        Some(*head)
    }

    fn u64(&mut self) -> Option<u64> {
        self.take().map(u64::from_le_bytes)
    }

    fn i64(&mut self) -> Option<i64> {
        self.take().map(i64::from_le_bytes)
    }

    fn i16(&mut self) -> Option<i16> {
        self.take().map(i16::from_le_bytes)
    }

    fn f32(&mut self) -> Option<f32> {
        self.take().map(f32::from_le_bytes)
    }

    fn f32x3(&mut self) -> Option<[f32; 3]> {
        Some([self.f32()?, self.f32()?, self.f32()?])
    }
}

/// Any message this module can send or receive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MbotMessage {
    Timesync(Timesync),
    Odometry(OdometryMsg),
    ResetOdometry(OdometryMsg),
    Imu(ImuMsg),
    MotorCommand(MotorCommandMsg),
    Encoders(EncodersMsg),
    ResetEncoders(EncodersMsg),
}

impl MbotMessage {
    /// Topic id this message is sent on.
    pub fn topic(&self) -> u16 {
        match self {
            Self::Timesync(_) => TOPIC_TIMESYNC,
            Self::Odometry(_) => TOPIC_ODOMETRY,
            Self::ResetOdometry(_) => TOPIC_RESET_ODOMETRY,
            Self::Imu(_) => TOPIC_IMU,
            Self::MotorCommand(_) => TOPIC_MOTOR_COMMAND,
            Self::Encoders(_) => TOPIC_ENCODERS,
            Self::ResetEncoders(_) => TOPIC_RESET_ENCODERS,
        }
    }

    /// The packed payload alone (no framing).
    pub fn encode_payload(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(ImuMsg::PAYLOAD_LEN);
        match self {
            Self::Timesync(m) => m.write(&mut out),
            Self::Odometry(m) | Self::ResetOdometry(m) => m.write(&mut out),
            Self::Imu(m) => m.write(&mut out),
            Self::MotorCommand(m) => m.write(&mut out),
            Self::Encoders(m) | Self::ResetEncoders(m) => m.write(&mut out),
        }
        out
    }

    /// A complete frame, ready to be written with a single `write`.
    pub fn encode(&self) -> Vec<u8> {
        // Payloads are at most 60 bytes, so the length limit cannot be hit.
        build_frame(self.topic(), &self.encode_payload())
    }

    /// Decode a payload (the bytes between the header and `msg_chk`).
    /// The length must match the topic's packed layout exactly.
    pub fn decode_payload(topic: u16, payload: &[u8]) -> Result<Self, DecodeError> {
        let expected = expected_payload_len(topic).ok_or(DecodeError::UnknownTopic { topic })?;
        let wrong_length = DecodeError::WrongLength {
            topic,
            expected,
            actual: payload.len(),
        };
        if payload.len() != expected {
            return Err(wrong_length);
        }
        let r = &mut Reader::new(payload);
        let msg = match topic {
            TOPIC_TIMESYNC => Timesync::read(r).map(Self::Timesync),
            TOPIC_ODOMETRY => OdometryMsg::read(r).map(Self::Odometry),
            TOPIC_RESET_ODOMETRY => OdometryMsg::read(r).map(Self::ResetOdometry),
            TOPIC_IMU => ImuMsg::read(r).map(Self::Imu),
            TOPIC_MOTOR_COMMAND => MotorCommandMsg::read(r).map(Self::MotorCommand),
            TOPIC_ENCODERS => EncodersMsg::read(r).map(Self::Encoders),
            TOPIC_RESET_ENCODERS => EncodersMsg::read(r).map(Self::ResetEncoders),
            _ => return Err(DecodeError::UnknownTopic { topic }),
        };
        // Only reachable if a layout and its PAYLOAD_LEN disagreed.
        msg.ok_or(wrong_length)
    }

    /// What botlab takes from this message, in botlab's units (the gyro in rad/s).
    pub fn reading(&self) -> Option<BoardReading> {
        match *self {
            Self::Encoders(e) => Some(BoardReading::Encoders(EncoderReading {
                utime_us: e.utime_us,
                left_ticks: e.left_ticks,
                right_ticks: e.right_ticks,
                left_delta: i32::from(e.left_delta),
                right_delta: i32::from(e.right_delta),
            })),
            Self::Imu(i) => Some(BoardReading::Imu(ImuReading {
                utime_us: i.utime_us,
                gyro_z_rad_s: i.gyro_deg_s[2].to_radians(),
            })),
            Self::Odometry(o) => Some(BoardReading::Odometry(OdometryReading {
                x_m: o.x_m,
                y_m: o.y_m,
                theta_rad: o.theta_rad,
            })),
            Self::Timesync(_)
            | Self::ResetOdometry(_)
            | Self::MotorCommand(_)
            | Self::ResetEncoders(_) => None,
        }
    }
}

/// The W23 generation's topics and payloads ([`MbotMessage`]).
#[derive(Debug, Clone, Copy, Default)]
pub struct W23;

impl Protocol for W23 {
    type Message = MbotMessage;
    fn expected_payload_len(topic: u16) -> Option<usize> {
        expected_payload_len(topic)
    }
    fn decode_payload(topic: u16, payload: &[u8]) -> Result<MbotMessage, DecodeError> {
        MbotMessage::decode_payload(topic, payload)
    }
}

/// The W23 decoder.
pub type FrameDecoder = FrameDecoderOf<W23>;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hardware::mbot_frame::{
        DecoderStats, EncodeError, FOOTER_LEN, HEADER_LEN, MAX_FRAME_LEN, SYNC, VERSION,
        encode_frame,
    };
    use proptest::prelude::*;
    use proptest::sample::Index;

    /// Topic plus every field as raw bits, for exact (NaN-safe) comparison
    /// that does not depend on the encoder under test.
    fn bits(m: &MbotMessage) -> Vec<u64> {
        let f = |v: f32| u64::from(v.to_bits());
        let mut out = vec![u64::from(m.topic())];
        match m {
            MbotMessage::Timesync(t) => out.push(t.utime_us),
            MbotMessage::Odometry(o) | MbotMessage::ResetOdometry(o) => {
                out.extend([o.utime_us, f(o.x_m), f(o.y_m), f(o.theta_rad)]);
            }
            MbotMessage::Imu(i) => {
                out.push(i.utime_us);
                for triple in [i.gyro_deg_s, i.accel_m_s2, i.mag_ut, i.tait_bryan_rad] {
                    out.extend(triple.map(f));
                }
                out.push(f(i.temperature_c));
            }
            MbotMessage::MotorCommand(c) => {
                out.extend([c.utime_us, f(c.trans_v_m_s), f(c.angular_v_rad_s)]);
            }
            MbotMessage::Encoders(e) | MbotMessage::ResetEncoders(e) => out.extend([
                e.utime_us,
                e.left_ticks as u64,
                e.right_ticks as u64,
                i64::from(e.left_delta) as u64,
                i64::from(e.right_delta) as u64,
            ]),
        }
        out
    }

    fn assert_same(got: &[MbotMessage], want: &[MbotMessage]) {
        let got: Vec<_> = got.iter().map(bits).collect();
        let want: Vec<_> = want.iter().map(bits).collect();
        assert_eq!(got, want);
    }

    fn frame_len(m: &MbotMessage) -> usize {
        HEADER_LEN + expected_payload_len(m.topic()).unwrap_or(0) + FOOTER_LEN
    }

    fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace()
            .map(|b| u8::from_str_radix(b, 16).unwrap())
            .collect()
    }

    fn decode_all(bytes: &[u8]) -> (Vec<MbotMessage>, DecoderStats) {
        let mut d = FrameDecoder::new();
        let msgs = d.push(bytes);
        (msgs, *d.stats())
    }

    fn motor_example() -> MbotMessage {
        MbotMessage::MotorCommand(MotorCommandMsg {
            utime_us: 1_000_000,
            trans_v_m_s: 0.25,
            angular_v_rad_s: 0.5,
        })
    }

    fn timesync_example() -> MbotMessage {
        MbotMessage::Timesync(Timesync {
            utime_us: 1_700_000_000_000_000,
        })
    }

    /// One non-trivial instance of every message type.
    fn samples() -> Vec<MbotMessage> {
        vec![
            timesync_example(),
            MbotMessage::Odometry(OdometryMsg {
                utime_us: 123_456_789,
                x_m: 1.5,
                y_m: -2.25,
                theta_rad: 6.0,
            }),
            MbotMessage::ResetOdometry(OdometryMsg {
                utime_us: u64::MAX,
                x_m: -0.0,
                y_m: f32::from_bits(0x7FC0_1234), // NaN with payload
                theta_rad: f32::MIN_POSITIVE,
            }),
            MbotMessage::Imu(ImuMsg {
                utime_us: 42,
                gyro_deg_s: [1.0, -2.0, 3.5],
                accel_m_s2: [0.1, 0.2, 9.81],
                mag_ut: [0.0, 0.0, 0.0],
                tait_bryan_rad: [-0.1, 0.2, 3.1],
                temperature_c: 36.6,
            }),
            motor_example(),
            MbotMessage::Encoders(EncodersMsg {
                utime_us: 99,
                left_ticks: -1,
                right_ticks: i64::MAX,
                left_delta: i16::MIN,
                right_delta: 7,
            }),
            MbotMessage::ResetEncoders(EncodersMsg::default()),
        ]
    }

    // ---- worked examples (spec section 5) ----

    #[test]
    fn example_motor_command() {
        let want = hex("FF FE 10 00 EF E6 00 40 42 0F 00 00 00 00 00 00 00 80 3E 00 00 00 3F 8B");
        assert_eq!(motor_example().encode(), want);
        let (msgs, stats) = decode_all(&want);
        let [MbotMessage::MotorCommand(c)] = msgs.as_slice() else {
            panic!("expected one motor command, got {msgs:?}");
        };
        assert_eq!(c.utime_us, 1_000_000);
        assert_eq!(c.trans_v_m_s.to_bits(), 0.25f32.to_bits());
        assert_eq!(c.angular_v_rad_s.to_bits(), 0.5f32.to_bits());
        assert_eq!(stats.frames_ok, 1);
        assert_eq!(stats.bytes_discarded, 0);
    }

    #[test]
    fn example_timesync() {
        let want = hex("FF FE 08 00 F7 C9 00 00 40 1E 18 24 0A 06 00 8C");
        assert_eq!(timesync_example().encode(), want);
        let (msgs, _) = decode_all(&want);
        let [MbotMessage::Timesync(t)] = msgs.as_slice() else {
            panic!("expected one timesync, got {msgs:?}");
        };
        assert_eq!(t.utime_us, 1_700_000_000_000_000);
    }

    #[test]
    fn example_reset_encoders() {
        let mut want = hex("FF FE 1C 00 E3 F2 00");
        want.extend([0u8; 28]);
        want.push(0x0D);
        let msg = MbotMessage::ResetEncoders(EncodersMsg::default());
        assert_eq!(msg.encode(), want);
        let (msgs, _) = decode_all(&want);
        assert_eq!(msgs, [msg]);
    }

    #[test]
    fn example_reset_odometry() {
        let mut want = hex("FF FE 14 00 EB D3 00");
        want.extend([0u8; 20]);
        want.push(0x2C);
        let msg = MbotMessage::ResetOdometry(OdometryMsg::default());
        assert_eq!(msg.encode(), want);
        let (msgs, _) = decode_all(&want);
        let [MbotMessage::ResetOdometry(o)] = msgs.as_slice() else {
            panic!("expected one reset odometry, got {msgs:?}");
        };
        assert_eq!(o.utime_us, 0);
        for v in [o.x_m, o.y_m, o.theta_rad] {
            assert_eq!(v.to_bits(), 0);
        }
    }

    // ---- encoding ----

    #[test]
    fn round_trip_every_message_type() {
        for msg in samples() {
            let frame = msg.encode();
            assert_eq!(frame.len(), frame_len(&msg));
            let payload = msg.encode_payload();
            assert_eq!(
                frame.get(HEADER_LEN..frame.len() - 1),
                Some(payload.as_slice())
            );
            let direct = MbotMessage::decode_payload(msg.topic(), &payload).unwrap();
            assert_same(&[direct], &[msg]);
            let (streamed, _) = decode_all(&frame);
            assert_same(&streamed, &[msg]);
        }
    }

    #[test]
    fn decode_payload_errors() {
        assert_eq!(
            MbotMessage::decode_payload(241, &[0; 38]),
            Err(DecodeError::UnknownTopic { topic: 241 })
        );
        assert_eq!(
            MbotMessage::decode_payload(TOPIC_MOTOR_COMMAND, &[0; 20]),
            Err(DecodeError::WrongLength {
                topic: TOPIC_MOTOR_COMMAND,
                expected: 16,
                actual: 20
            })
        );
        let msg = DecodeError::WrongLength {
            topic: 230,
            expected: 16,
            actual: 20,
        }
        .to_string();
        assert_eq!(msg, "topic 230 expects a 16-byte payload, got 20 bytes");
    }

    #[test]
    fn encode_frame_uses_masks_and_limits_length() {
        // 0x1234 % 255 would give 0x46; a mask gives 0x34.
        let frame = encode_frame(0x1234, &[1, 2, 3]).unwrap();
        assert_eq!(frame, [0xFF, 0xFE, 3, 0, 0xFC, 0x34, 0x12, 1, 2, 3, 0xB3]);

        let frame = encode_frame(7, &[0; 254]).unwrap();
        assert_eq!(frame.get(2..5), Some(&[0xFE, 0x00, 0x01][..]));
        assert_eq!(frame.len(), 254 + 8);

        let err = encode_frame(7, &[0; 255]).unwrap_err();
        assert_eq!(err, EncodeError::PayloadTooLong { len: 255 });
        assert!(err.to_string().contains("255 bytes is too long"));
    }

    #[test]
    fn readings_are_in_botlab_units() {
        let imu = MbotMessage::Imu(ImuMsg {
            utime_us: 5,
            gyro_deg_s: [1.0, 2.0, 90.0],
            ..ImuMsg::default()
        });
        let Some(BoardReading::Imu(reading)) = imu.reading() else {
            panic!("an IMU reading");
        };
        assert_eq!(reading.utime_us, 5);
        // The board sends deg/s; botlab's gyro is in rad/s.
        assert!((reading.gyro_z_rad_s - std::f32::consts::FRAC_PI_2).abs() < 1e-6);
        let encoders = MbotMessage::Encoders(EncodersMsg {
            utime_us: 7,
            left_ticks: -1,
            right_ticks: i64::MAX,
            left_delta: i16::MIN,
            right_delta: 3,
        });
        assert_eq!(
            encoders.reading(),
            Some(BoardReading::Encoders(EncoderReading {
                utime_us: 7,
                left_ticks: -1,
                right_ticks: i64::MAX,
                left_delta: -32_768,
                right_delta: 3,
            }))
        );
        // What the Pi sends, or a reset, is nothing botlab reads.
        assert_eq!(motor_example().reading(), None);
        assert_eq!(
            MbotMessage::ResetEncoders(EncodersMsg::default()).reading(),
            None
        );
    }

    // ---- decoder ----

    #[test]
    fn garbage_before_and_between_frames() {
        let msgs = samples();
        let garbage: [&[u8]; 4] = [
            &[0x00, 0xFF, 0x12, 0xFE, 0xFF, 0xFF],
            &[0xFF, 0xFE, 0x00, 0x00, 0x00], // header with bad len_chk
            &[],
            &[0xFE, 0xFE, 0xFF, 0x01],
        ];
        let mut stream = Vec::new();
        for (i, m) in msgs.iter().enumerate() {
            stream.extend_from_slice(garbage[i % garbage.len()]);
            stream.extend(m.encode());
        }
        stream.extend_from_slice(&[0x55, 0xAA]);
        let (got, stats) = decode_all(&stream);
        assert_same(&got, &msgs);
        assert_eq!(stats.frames_ok, msgs.len() as u64);
        let frames: usize = msgs.iter().map(frame_len).sum();
        assert_eq!(stats.bytes_discarded as usize, stream.len() - frames);
    }

    #[test]
    fn frame_split_at_every_boundary() {
        for msg in samples() {
            let frame = msg.encode();
            for cut in 0..=frame.len() {
                let (a, b) = frame.split_at(cut);
                let mut d = FrameDecoder::new();
                let mut got = d.push(a);
                assert!(got.is_empty() || cut == frame.len(), "early at {cut}");
                got.extend(d.push(b));
                assert_same(&got, &[msg]);
                assert!(!d.has_partial());
                assert_eq!(d.stats().bytes_discarded, 0);
            }
        }
    }

    #[test]
    fn sync_hunt_restarts_at_offending_byte() {
        let mut stream = vec![0xFF]; // FF FF FE...: the second FF starts the frame
        stream.extend(motor_example().encode());
        let (got, stats) = decode_all(&stream);
        assert_same(&got, &[motor_example()]);
        assert_eq!(stats.bytes_discarded, 1);
    }

    #[test]
    fn bad_len_chk_drops_only_the_sync_byte() {
        // FF FE [FF FE 10] fails len_chk; the real frame starts at byte 2.
        let mut stream = vec![0xFF, 0xFE];
        stream.extend(motor_example().encode());
        let (got, stats) = decode_all(&stream);
        assert_same(&got, &[motor_example()]);
        assert_eq!(stats.length_checksum_errors, 1);
        assert_eq!(stats.bytes_discarded, 2);
    }

    #[test]
    fn truncated_frame_then_good_frame_resyncs_by_checksum() {
        // The truncated motor frame claims 24 bytes; the good frame completes
        // that count, the checksum fails, and the hunt finds the good frame.
        let mut stream = motor_example().encode();
        stream.truncate(10);
        stream.extend(timesync_example().encode());
        let (got, stats) = decode_all(&stream);
        assert_same(&got, &[timesync_example()]);
        assert_eq!(stats.message_checksum_errors, 1);
        assert_eq!(stats.bytes_discarded, 10);
    }

    #[test]
    fn truncated_frame_then_good_frame_needs_timeout() {
        // A truncated IMU frame (68 bytes claimed) swallows the short good
        // frame until the caller signals the timeout.
        let imu = samples()[3];
        let mut stream = imu.encode();
        stream.truncate(20);
        stream.extend(timesync_example().encode());
        let mut d = FrameDecoder::new();
        assert!(d.push(&stream).is_empty());
        assert!(d.has_partial());
        assert_same(&d.expire_partial(), &[timesync_example()]);
        assert!(!d.has_partial());
        assert_eq!(d.stats().partial_timeouts, 1);
        assert_eq!(d.stats().bytes_discarded, 20);
        assert!(d.expire_partial().is_empty());
        assert_eq!(d.stats().partial_timeouts, 1);
    }

    #[test]
    fn expire_keeps_bytes_that_may_start_a_frame() {
        let imu = samples()[3];
        let good = timesync_example().encode();
        let (head, tail) = good.split_at(10);
        let mut stream = imu.encode();
        stream.truncate(20);
        stream.extend_from_slice(head);
        let mut d = FrameDecoder::new();
        assert!(d.push(&stream).is_empty());
        assert!(d.expire_partial().is_empty());
        assert_eq!(d.buffered_len(), head.len());
        assert_same(&d.push(tail), &[timesync_example()]);
    }

    #[test]
    fn corrupted_msg_chk_then_good_frame() {
        let mut bad = motor_example().encode();
        if let Some(last) = bad.last_mut() {
            *last ^= 0x01;
        }
        let mut stream = bad;
        stream.extend(timesync_example().encode());
        let (got, stats) = decode_all(&stream);
        assert_same(&got, &[timesync_example()]);
        assert_eq!(stats.message_checksum_errors, 1);
        assert_eq!(stats.frames_ok, 1);
    }

    #[test]
    fn real_frame_inside_corrupt_frame_is_found() {
        // IMU header claiming 60 bytes, whose "payload" holds a real frame.
        let mut stream = hex("FF FE 3C 00 C3 DC 00");
        stream.extend(timesync_example().encode());
        stream.extend([0u8; 60 - 16]);
        stream.push(0x00); // wrong msg_chk
        let (got, stats) = decode_all(&stream);
        assert_same(&got, &[timesync_example()]);
        assert_eq!(stats.message_checksum_errors, 1);
    }

    #[test]
    fn known_topic_with_wrong_length_is_dropped() {
        // Omni motor command (20 bytes on topic 230) and omni reset encoders.
        let mut stream = encode_frame(TOPIC_MOTOR_COMMAND, &[0; 20]).unwrap();
        stream.extend(encode_frame(TOPIC_RESET_ENCODERS, &[0; 38]).unwrap());
        stream.extend(motor_example().encode());
        let (got, stats) = decode_all(&stream);
        assert_same(&got, &[motor_example()]);
        assert_eq!(stats.wrong_length, 2);
        assert_eq!(stats.message_checksum_errors, 0);
    }

    #[test]
    fn unknown_topic_is_counted_and_dropped() {
        let mut stream = encode_frame(241, &[0x11; 38]).unwrap(); // omni encoders
        stream.extend(timesync_example().encode());
        let (got, stats) = decode_all(&stream);
        assert_same(&got, &[timesync_example()]);
        assert_eq!(stats.unknown_topic, 1);
        assert_eq!(stats.bytes_discarded, 38 + 8);
    }

    #[test]
    fn length_over_255_is_rejected_without_waiting() {
        // len = 0x0100 with a valid len_chk.
        let mut d = FrameDecoder::new();
        assert!(d.push(&[0xFF, 0xFE, 0x00, 0x01, 0xFE]).is_empty());
        assert_eq!(d.stats().wrong_length, 1);
        assert!(!d.has_partial());
        assert_same(&d.push(&motor_example().encode()), &[motor_example()]);
    }

    #[test]
    fn max_length_unknown_frame_is_bounded_and_decoded() {
        let mut frame = hex("FF FE FF 00 00 01 00");
        frame.extend([0u8; 255]);
        frame.push(0xFE); // 0x01 + 0xFE == 0xFF
        let mut d = FrameDecoder::new();
        for b in &frame {
            assert!(d.push(&[*b]).is_empty());
            assert!(d.buffered_len() < MAX_FRAME_LEN);
        }
        assert_eq!(d.stats().unknown_topic, 1);
        assert_eq!(d.buffered_len(), 0);

        // Same header with a bad checksum followed by lots of filler.
        frame.pop();
        frame.extend([0u8; 1000]);
        assert!(d.push(&frame).is_empty());
        assert_eq!(d.stats().message_checksum_errors, 1);
        assert_eq!(d.buffered_len(), 0);
    }

    // ---- properties ----

    fn arb_f32() -> impl Strategy<Value = f32> {
        any::<u32>().prop_map(f32::from_bits)
    }

    fn arb_f32x3() -> impl Strategy<Value = [f32; 3]> {
        prop::array::uniform3(arb_f32())
    }

    fn arb_odometry() -> impl Strategy<Value = OdometryMsg> {
        (any::<u64>(), arb_f32(), arb_f32(), arb_f32()).prop_map(
            |(utime_us, x_m, y_m, theta_rad)| OdometryMsg {
                utime_us,
                x_m,
                y_m,
                theta_rad,
            },
        )
    }

    fn arb_encoders() -> impl Strategy<Value = EncodersMsg> {
        (
            any::<u64>(),
            any::<i64>(),
            any::<i64>(),
            any::<i16>(),
            any::<i16>(),
        )
            .prop_map(
                |(utime_us, left_ticks, right_ticks, left_delta, right_delta)| EncodersMsg {
                    utime_us,
                    left_ticks,
                    right_ticks,
                    left_delta,
                    right_delta,
                },
            )
    }

    fn arb_message() -> impl Strategy<Value = MbotMessage> {
        prop_oneof![
            any::<u64>().prop_map(|utime_us| MbotMessage::Timesync(Timesync { utime_us })),
            arb_odometry().prop_map(MbotMessage::Odometry),
            arb_odometry().prop_map(MbotMessage::ResetOdometry),
            (
                any::<u64>(),
                arb_f32x3(),
                arb_f32x3(),
                arb_f32x3(),
                arb_f32x3(),
                arb_f32()
            )
                .prop_map(|(utime_us, g, a, m, tb, t)| MbotMessage::Imu(ImuMsg {
                    utime_us,
                    gyro_deg_s: g,
                    accel_m_s2: a,
                    mag_ut: m,
                    tait_bryan_rad: tb,
                    temperature_c: t,
                })),
            (any::<u64>(), arb_f32(), arb_f32()).prop_map(|(utime_us, v, w)| {
                MbotMessage::MotorCommand(MotorCommandMsg {
                    utime_us,
                    trans_v_m_s: v,
                    angular_v_rad_s: w,
                })
            }),
            arb_encoders().prop_map(MbotMessage::Encoders),
            arb_encoders().prop_map(MbotMessage::ResetEncoders),
        ]
    }

    /// Bytes biased towards the protocol's special values.
    fn noisy_byte() -> impl Strategy<Value = u8> {
        prop_oneof![4 => any::<u8>(), 2 => Just(SYNC), 1 => Just(VERSION), 1 => Just(0x00)]
    }

    /// Noise, whole frames and truncated frames, concatenated.
    fn arb_stream() -> impl Strategy<Value = Vec<u8>> {
        let segment = prop_oneof![
            prop::collection::vec(noisy_byte(), 0..64),
            arb_message().prop_map(|m| m.encode()),
            (arb_message(), any::<Index>()).prop_map(|(m, cut)| {
                let mut f = m.encode();
                f.truncate(cut.index(f.len()));
                f
            }),
            // Headers with random length / topic fields.
            (noisy_byte(), noisy_byte(), any::<u8>(), any::<u16>()).prop_map(|(lo, hi, c, t)| {
                let [t0, t1] = t.to_le_bytes();
                vec![SYNC, VERSION, lo, hi, c, t0, t1]
            }),
        ];
        prop::collection::vec(segment, 0..40).prop_map(|s| s.concat())
    }

    /// Push `stream` in chunks of the given (cycled) sizes.
    fn push_chunked(
        d: &mut FrameDecoder,
        stream: &[u8],
        sizes: &[usize],
        mut after_push: impl FnMut(&FrameDecoder),
    ) -> Vec<MbotMessage> {
        let mut out = Vec::new();
        let mut rest = stream;
        for &size in sizes.iter().cycle() {
            if rest.is_empty() {
                break;
            }
            let (now, later) = rest.split_at(size.clamp(1, rest.len()));
            out.extend(d.push(now));
            after_push(d);
            rest = later;
        }
        out
    }

    proptest! {
        /// (a) Any input: no panic, bounded buffer, every byte accounted for.
        #[test]
        fn arbitrary_bytes_never_panic_and_stay_bounded(
            stream in prop_oneof![prop::collection::vec(any::<u8>(), 0..2000), arb_stream()],
            sizes in prop::collection::vec(1usize..400, 1..8),
        ) {
            let mut d = FrameDecoder::new();
            let mut got = push_chunked(&mut d, &stream, &sizes, |d| {
                assert!(d.buffered_len() < MAX_FRAME_LEN);
            });
            let mut expiries = 0;
            while d.has_partial() {
                got.extend(d.expire_partial());
                expiries += 1;
                prop_assert!(expiries <= MAX_FRAME_LEN);
            }
            let s = d.stats();
            let decoded: usize = got.iter().map(frame_len).sum();
            prop_assert_eq!(s.frames_ok as usize, got.len());
            prop_assert_eq!(decoded + s.bytes_discarded as usize, stream.len());
            prop_assert_eq!(s.partial_timeouts, expiries as u64);
        }

        /// (b) Valid frames with garbage between them and some frames hit by a
        /// single-byte corruption: exactly the uncorrupted frames come out, in
        /// order.
        ///
        /// Why this is strictly true: the decoder only ever skips bytes by
        /// consuming an accepted frame; every rejection drops one byte, so each
        /// position is tried as a frame start in turn. Hence a good frame can
        /// only be lost if a *spurious* frame is accepted starting before it
        /// and overlapping it, and a spurious frame needs `FF FE` at its start.
        /// We therefore require that outside good frames the only `FF FE`
        /// pairs are the starts of corrupted frames. Those are always rejected:
        /// one changed byte in bytes 2..=4 breaks len_chk, and in bytes 5.. it
        /// changes the topic+payload+msg_chk sum by a nonzero amount mod 256
        /// (or, for a changed topic, first fails the length check). Garbage is
        /// built without `FF FE` pairs (an FE after an FF is replaced) but with
        /// plenty of lone FF/FE bytes; the rare remaining cases (an `FF FE`
        /// inside a corrupted frame's random payload, or across a boundary) are
        /// filtered with `prop_assume!`.
        #[test]
        fn uncorrupted_frames_survive_garbage_and_corruption(
            lead in prop::collection::vec(noisy_byte(), 0..16),
            items in prop::collection::vec(
                (
                    arb_message(),
                    prop::option::weighted(0.3, (any::<Index>(), 1u8..=255)),
                    prop::collection::vec(noisy_byte(), 0..16),
                ),
                0..16,
            ),
            sizes in prop::collection::vec(1usize..100, 1..8),
        ) {
            fn push_garbage(stream: &mut Vec<u8>, garbage: &[u8]) {
                for &b in garbage {
                    let forms_header = b == VERSION && stream.last() == Some(&SYNC);
                    stream.push(if forms_header { 0x00 } else { b });
                }
            }

            let mut stream = Vec::new();
            let mut expected = Vec::new();
            let mut good_spans = Vec::new();
            let mut corrupted_starts = Vec::new();
            let mut rejected_headers = 0u64;
            push_garbage(&mut stream, &lead);
            for (msg, corruption, garbage) in &items {
                let mut frame = msg.encode();
                let start = stream.len();
                match corruption {
                    Some((at, xor)) => {
                        let i = at.index(frame.len());
                        frame[i] ^= xor;
                        corrupted_starts.push(start);
                        if i >= 2 {
                            rejected_headers += 1; // an intact FF FE start
                        }
                    }
                    None => {
                        expected.push(*msg);
                        good_spans.push(start..start + frame.len());
                    }
                }
                stream.extend(frame);
                push_garbage(&mut stream, garbage);
            }
            let stray_header = stream.windows(2).enumerate().any(|(q, w)| {
                w == [SYNC, VERSION]
                    && !corrupted_starts.contains(&q)
                    && !good_spans.iter().any(|span| span.contains(&q))
            });
            prop_assume!(!stray_header);

            let mut d = FrameDecoder::new();
            let got = push_chunked(&mut d, &stream, &sizes, |_| {});
            // All good frames are out before any timeout is needed.
            assert_same(&got, &expected);
            let s = *d.stats();
            prop_assert_eq!(s.frames_ok as usize, expected.len());
            prop_assert_eq!(
                s.length_checksum_errors + s.message_checksum_errors + s.wrong_length,
                rejected_headers
            );
            prop_assert_eq!(s.unknown_topic, 0);
            let mut extra = Vec::new();
            while d.has_partial() {
                extra.extend(d.expire_partial());
            }
            prop_assert!(extra.is_empty());
            let good_bytes: usize = good_spans.iter().map(|span| span.len()).sum();
            prop_assert_eq!(good_bytes + d.stats().bytes_discarded as usize, stream.len());
        }
    }
}
