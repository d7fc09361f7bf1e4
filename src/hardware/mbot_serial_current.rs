//! MBot Pi <-> Pico serial protocol of the current `mbot_firmware` generation (v1.0 to v1.2
//! and `main`; `shared/specs/mbot-serial-current.md`).
//!
//! The framing is the W23 one ([`super::mbot_frame`]); topics and payloads differ. Every
//! payload is the packed little-endian C struct of the spec's section 4.

use super::mbot_frame::{DecodeError, Protocol, build_frame};
use super::mbot_reading::{BoardReading, EncoderReading, ImuReading, OdometryReading};

/// Pi -> board: timestamp; the board stops when none came for more than 1 s.
pub const TOPIC_TIMESYNC: u16 = 201;
/// Board -> Pi: odometry pose.
pub const TOPIC_ODOMETRY: u16 = 210;
/// Pi -> board: overwrite the board's pose.
pub const TOPIC_ODOMETRY_RESET: u16 = 211;
/// Pi -> board: body velocity command (drive mode MBOT_VEL).
pub const TOPIC_VEL_CMD: u16 = 214;
/// Board -> Pi: IMU sample.
pub const TOPIC_IMU: u16 = 220;
/// Board -> Pi: encoders (first frame of every tick).
pub const TOPIC_ENCODERS: u16 = 221;
/// Pi -> board: overwrite the encoder counters.
pub const TOPIC_ENCODERS_RESET: u16 = 222;
/// Board -> Pi: ADC readings (v1.2.0 and later).
pub const TOPIC_ANALOG_IN: u16 = 223;
/// Pi -> board: raw PWM duties (drive mode MOTOR_PWM). botlab drives with [`TOPIC_VEL_CMD`];
/// this id means a W23 velocity command on the other generation, so botlab never sends it.
pub const TOPIC_MOTOR_PWM_CMD: u16 = 230;
/// Pi -> board: open-loop wheel velocity command.
pub const TOPIC_MOTOR_VEL_CMD: u16 = 231;
/// Board -> Pi: wheel velocities.
pub const TOPIC_MOTOR_VEL: u16 = 232;
/// Board -> Pi: applied PWM duties.
pub const TOPIC_MOTOR_PWM: u16 = 233;
/// Board -> Pi: body velocity.
pub const TOPIC_VEL: u16 = 234;
/// Board -> Pi: Balbot build only (recognised, not decoded).
pub const TOPIC_BALBOT_FEEDBACK: u16 = 236;

/// Payload length of a topic of this generation, `None` for any other id.
pub fn expected_payload_len(topic: u16) -> Option<usize> {
    match topic {
        TOPIC_TIMESYNC => Some(8),
        TOPIC_ODOMETRY | TOPIC_ODOMETRY_RESET | TOPIC_VEL_CMD | TOPIC_VEL => Some(20),
        TOPIC_MOTOR_PWM_CMD | TOPIC_MOTOR_VEL_CMD | TOPIC_MOTOR_VEL | TOPIC_MOTOR_PWM => Some(20),
        TOPIC_IMU => Some(ImuMsg::PAYLOAD_LEN),
        TOPIC_ENCODERS | TOPIC_ENCODERS_RESET => Some(EncodersMsg::PAYLOAD_LEN),
        TOPIC_ANALOG_IN => Some(32),
        TOPIC_BALBOT_FEEDBACK => Some(64),
        _ => None,
    }
}

/// `pose2D`: odometry and its reset.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Pose2dMsg {
    /// Board clock plus offset, us (ignored in the reset).
    pub utime_us: i64,
    pub x_m: f32,
    pub y_m: f32,
    /// Heading, rad, wrapped to (-pi, pi] by the firmware.
    pub theta_rad: f32,
}

/// `twist2D`: body velocity command and report.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Twist2dMsg {
    pub utime_us: i64,
    /// Forward, m/s.
    pub vx_m_s: f32,
    /// Lateral, m/s (Omni only; the Classic ignores it).
    pub vy_m_s: f32,
    /// Counter-clockwise, rad/s.
    pub wz_rad_s: f32,
}

/// `mbot_encoders`: raw per-slot counts (Classic: slot 0 left, slot 1 right, slot 2 unused),
/// not corrected by the board's stored polarity.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EncodersMsg {
    pub utime_us: i64,
    pub ticks: [i64; 3],
    pub delta_ticks: [i32; 3],
    /// us between this tick and the previous one.
    pub delta_time_us: i32,
}

/// `mbot_imu` (BHI160B): rates in rad/s.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ImuMsg {
    pub utime_us: i64,
    pub gyro_rad_s: [f32; 3],
    pub accel_m_s2: [f32; 3],
    pub mag_ut: [f32; 3],
    /// Roll, pitch, yaw, rad.
    pub angles_rpy: [f32; 3],
    /// w, x, y, z.
    pub angles_quat: [f32; 4],
    pub temp: f32,
}

/// Three per-slot values with a timestamp: `mbot_motor_pwm` (duty -1..1) and
/// `mbot_motor_vel` (rad/s).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SlotsMsg {
    pub utime_us: i64,
    pub slots: [f32; 3],
}

/// `mbot_analog`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AnalogMsg {
    pub utime_us: i64,
    pub raw: [i16; 4],
    /// `volts[3]` is the battery.
    pub volts: [f32; 4],
}

impl EncodersMsg {
    pub const PAYLOAD_LEN: usize = 48;
}

impl ImuMsg {
    pub const PAYLOAD_LEN: usize = 76;
}

/// Any message of this generation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CurrentMessage {
    Timesync {
        utime_us: i64,
    },
    Odometry(Pose2dMsg),
    OdometryReset(Pose2dMsg),
    VelocityCommand(Twist2dMsg),
    Velocity(Twist2dMsg),
    Imu(ImuMsg),
    Encoders(EncodersMsg),
    EncodersReset(EncodersMsg),
    AnalogIn(AnalogMsg),
    MotorPwmCommand(SlotsMsg),
    MotorVelCommand(SlotsMsg),
    MotorVel(SlotsMsg),
    MotorPwm(SlotsMsg),
    /// Balbot feedback, recognised by its id and size only.
    BalbotFeedback,
}

impl CurrentMessage {
    /// Topic id this message is sent on.
    pub fn topic(&self) -> u16 {
        match self {
            Self::Timesync { .. } => TOPIC_TIMESYNC,
            Self::Odometry(_) => TOPIC_ODOMETRY,
            Self::OdometryReset(_) => TOPIC_ODOMETRY_RESET,
            Self::VelocityCommand(_) => TOPIC_VEL_CMD,
            Self::Velocity(_) => TOPIC_VEL,
            Self::Imu(_) => TOPIC_IMU,
            Self::Encoders(_) => TOPIC_ENCODERS,
            Self::EncodersReset(_) => TOPIC_ENCODERS_RESET,
            Self::AnalogIn(_) => TOPIC_ANALOG_IN,
            Self::MotorPwmCommand(_) => TOPIC_MOTOR_PWM_CMD,
            Self::MotorVelCommand(_) => TOPIC_MOTOR_VEL_CMD,
            Self::MotorVel(_) => TOPIC_MOTOR_VEL,
            Self::MotorPwm(_) => TOPIC_MOTOR_PWM,
            Self::BalbotFeedback => TOPIC_BALBOT_FEEDBACK,
        }
    }

    /// The packed payload alone.
    pub fn encode_payload(&self) -> Vec<u8> {
        let mut w = Writer(Vec::with_capacity(ImuMsg::PAYLOAD_LEN));
        match self {
            Self::Timesync { utime_us } => w.i64(*utime_us),
            Self::Odometry(p) | Self::OdometryReset(p) => {
                w.i64(p.utime_us);
                w.f32s(&[p.x_m, p.y_m, p.theta_rad]);
            }
            Self::VelocityCommand(t) | Self::Velocity(t) => {
                w.i64(t.utime_us);
                w.f32s(&[t.vx_m_s, t.vy_m_s, t.wz_rad_s]);
            }
            Self::Imu(m) => {
                w.i64(m.utime_us);
                w.f32s(&m.gyro_rad_s);
                w.f32s(&m.accel_m_s2);
                w.f32s(&m.mag_ut);
                w.f32s(&m.angles_rpy);
                w.f32s(&m.angles_quat);
                w.f32s(&[m.temp]);
            }
            Self::Encoders(e) | Self::EncodersReset(e) => {
                w.i64(e.utime_us);
                for t in e.ticks {
                    w.i64(t);
                }
                for d in e.delta_ticks {
                    w.0.extend_from_slice(&d.to_le_bytes());
                }
                w.0.extend_from_slice(&e.delta_time_us.to_le_bytes());
            }
            Self::AnalogIn(a) => {
                w.i64(a.utime_us);
                for r in a.raw {
                    w.0.extend_from_slice(&r.to_le_bytes());
                }
                w.f32s(&a.volts);
            }
            Self::MotorPwmCommand(m)
            | Self::MotorVelCommand(m)
            | Self::MotorVel(m)
            | Self::MotorPwm(m) => {
                w.i64(m.utime_us);
                w.f32s(&m.slots);
            }
            Self::BalbotFeedback => w.0.resize(64, 0),
        }
        w.0
    }

    /// A complete frame, ready to be written with a single `write`.
    pub fn encode(&self) -> Vec<u8> {
        // Every payload is at most 76 bytes: within the framing's limit.
        build_frame(self.topic(), &self.encode_payload())
    }

    /// Decode a payload; its length must match the topic's struct exactly.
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
        let r = &mut Reader(payload);
        let message = match topic {
            TOPIC_TIMESYNC => r.i64().map(|utime_us| Self::Timesync { utime_us }),
            TOPIC_ODOMETRY => r.pose().map(Self::Odometry),
            TOPIC_ODOMETRY_RESET => r.pose().map(Self::OdometryReset),
            TOPIC_VEL_CMD => r.twist().map(Self::VelocityCommand),
            TOPIC_VEL => r.twist().map(Self::Velocity),
            TOPIC_IMU => r.imu().map(Self::Imu),
            TOPIC_ENCODERS => r.encoders().map(Self::Encoders),
            TOPIC_ENCODERS_RESET => r.encoders().map(Self::EncodersReset),
            TOPIC_ANALOG_IN => r.analog().map(Self::AnalogIn),
            TOPIC_MOTOR_PWM_CMD => r.slots().map(Self::MotorPwmCommand),
            TOPIC_MOTOR_VEL_CMD => r.slots().map(Self::MotorVelCommand),
            TOPIC_MOTOR_VEL => r.slots().map(Self::MotorVel),
            TOPIC_MOTOR_PWM => r.slots().map(Self::MotorPwm),
            TOPIC_BALBOT_FEEDBACK => Some(Self::BalbotFeedback),
            _ => None,
        };
        message.ok_or(wrong_length)
    }

    /// What botlab takes from this message: slots 0 and 1 are the left and right wheels; a
    /// board time before the epoch (negative) reads as 0.
    pub fn reading(&self) -> Option<BoardReading> {
        let utime = |t: i64| u64::try_from(t).unwrap_or(0);
        match *self {
            Self::Encoders(e) => {
                let [left_ticks, right_ticks, _] = e.ticks;
                let [left_delta, right_delta, _] = e.delta_ticks;
                Some(BoardReading::Encoders(EncoderReading {
                    utime_us: utime(e.utime_us),
                    left_ticks,
                    right_ticks,
                    left_delta,
                    right_delta,
                }))
            }
            Self::Imu(i) => Some(BoardReading::Imu(ImuReading {
                utime_us: utime(i.utime_us),
                gyro_z_rad_s: i.gyro_rad_s[2],
            })),
            Self::Odometry(o) => Some(BoardReading::Odometry(OdometryReading {
                x_m: o.x_m,
                y_m: o.y_m,
                theta_rad: o.theta_rad,
            })),
            Self::Timesync { .. }
            | Self::OdometryReset(_)
            | Self::VelocityCommand(_)
            | Self::Velocity(_)
            | Self::EncodersReset(_)
            | Self::AnalogIn(_)
            | Self::MotorPwmCommand(_)
            | Self::MotorVelCommand(_)
            | Self::MotorVel(_)
            | Self::MotorPwm(_)
            | Self::BalbotFeedback => None,
        }
    }
}

/// The current generation's topics for [`super::mbot_frame::FrameDecoderOf`].
#[derive(Debug, Clone, Copy, Default)]
pub struct Current;

impl Protocol for Current {
    type Message = CurrentMessage;
    fn expected_payload_len(topic: u16) -> Option<usize> {
        expected_payload_len(topic)
    }
    fn decode_payload(topic: u16, payload: &[u8]) -> Result<CurrentMessage, DecodeError> {
        CurrentMessage::decode_payload(topic, payload)
    }
}

struct Writer(Vec<u8>);

impl Writer {
    fn i64(&mut self, v: i64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f32s(&mut self, vs: &[f32]) {
        for v in vs {
            self.0.extend_from_slice(&v.to_le_bytes());
        }
    }
}

/// Little-endian cursor; every read is bounds-checked.
struct Reader<'a>(&'a [u8]);

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> Option<[u8; N]> {
        let (head, rest) = self.0.split_first_chunk::<N>()?;
        self.0 = rest;
        Some(*head)
    }
    fn i64(&mut self) -> Option<i64> {
        self.take().map(i64::from_le_bytes)
    }
    fn i32(&mut self) -> Option<i32> {
        self.take().map(i32::from_le_bytes)
    }
    fn i16(&mut self) -> Option<i16> {
        self.take().map(i16::from_le_bytes)
    }
    fn f32(&mut self) -> Option<f32> {
        self.take().map(f32::from_le_bytes)
    }
    fn f32n<const N: usize>(&mut self) -> Option<[f32; N]> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f32()?;
        }
        Some(out)
    }
    fn pose(&mut self) -> Option<Pose2dMsg> {
        Some(Pose2dMsg {
            utime_us: self.i64()?,
            x_m: self.f32()?,
            y_m: self.f32()?,
            theta_rad: self.f32()?,
        })
    }
    fn twist(&mut self) -> Option<Twist2dMsg> {
        Some(Twist2dMsg {
            utime_us: self.i64()?,
            vx_m_s: self.f32()?,
            vy_m_s: self.f32()?,
            wz_rad_s: self.f32()?,
        })
    }
    fn imu(&mut self) -> Option<ImuMsg> {
        Some(ImuMsg {
            utime_us: self.i64()?,
            gyro_rad_s: self.f32n()?,
            accel_m_s2: self.f32n()?,
            mag_ut: self.f32n()?,
            angles_rpy: self.f32n()?,
            angles_quat: self.f32n()?,
            temp: self.f32()?,
        })
    }
    fn encoders(&mut self) -> Option<EncodersMsg> {
        Some(EncodersMsg {
            utime_us: self.i64()?,
            ticks: [self.i64()?, self.i64()?, self.i64()?],
            delta_ticks: [self.i32()?, self.i32()?, self.i32()?],
            delta_time_us: self.i32()?,
        })
    }
    fn analog(&mut self) -> Option<AnalogMsg> {
        Some(AnalogMsg {
            utime_us: self.i64()?,
            raw: [self.i16()?, self.i16()?, self.i16()?, self.i16()?],
            volts: self.f32n()?,
        })
    }
    fn slots(&mut self) -> Option<SlotsMsg> {
        Some(SlotsMsg {
            utime_us: self.i64()?,
            slots: self.f32n()?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hardware::mbot_frame::FrameDecoderOf;

    fn hex(text: &str) -> Vec<u8> {
        text.split_whitespace()
            .filter(|t| *t != "|")
            .map(|t| u8::from_str_radix(t, 16).expect("hex"))
            .collect()
    }

    const UTIME: i64 = 1_700_000_000_004_545;

    /// The worked frames of the spec's section 7 (computed by running the upstream code).
    fn worked_examples() -> Vec<(CurrentMessage, Vec<u8>)> {
        let zero_frame = |header: &str, n: usize, chk: &str| {
            let mut f = hex(header);
            f.extend(std::iter::repeat_n(0, n));
            f.extend(hex(chk));
            f
        };
        vec![
            (
                CurrentMessage::Timesync {
                    utime_us: 1_700_000_000_000_000,
                },
                hex("FF FE 08 00 F7 C9 00 | 00 40 1E 18 24 0A 06 00 | 8C"),
            ),
            (
                CurrentMessage::VelocityCommand(Twist2dMsg {
                    utime_us: 1_000_000,
                    vx_m_s: 0.25,
                    vy_m_s: 0.0,
                    wz_rad_s: 0.5,
                }),
                hex("FF FE 14 00 EB D6 00 | 40 42 0F 00 00 00 00 00 | 00 00 80 3E | 00 00 00 00 | 00 00 00 3F | 9B"),
            ),
            (
                CurrentMessage::MotorVelCommand(SlotsMsg {
                    utime_us: 1_000_000,
                    slots: [5.0, -5.0, 0.0],
                }),
                hex("FF FE 14 00 EB E7 00 | 40 42 0F 00 00 00 00 00 | 00 00 A0 40 | 00 00 A0 C0 | 00 00 00 00 | 47"),
            ),
            (
                CurrentMessage::MotorPwmCommand(SlotsMsg {
                    utime_us: 1_000_000,
                    slots: [0.3, -0.3, 0.0],
                }),
                hex("FF FE 14 00 EB E6 00 | 40 42 0F 00 00 00 00 00 | 9A 99 99 3E | 9A 99 99 BE | 00 00 00 00 | F4"),
            ),
            (
                CurrentMessage::MotorPwmCommand(SlotsMsg::default()),
                zero_frame("FF FE 14 00 EB E6 00", 20, "19"),
            ),
            (
                CurrentMessage::VelocityCommand(Twist2dMsg::default()),
                zero_frame("FF FE 14 00 EB D6 00", 20, "29"),
            ),
            (
                CurrentMessage::EncodersReset(EncodersMsg::default()),
                zero_frame("FF FE 30 00 CF DE 00", 48, "21"),
            ),
            (
                CurrentMessage::OdometryReset(Pose2dMsg::default()),
                zero_frame("FF FE 14 00 EB D3 00", 20, "2C"),
            ),
            (
                CurrentMessage::Encoders(EncodersMsg {
                    utime_us: UTIME,
                    ticks: [1234, -1234, 0],
                    delta_ticks: [8, -8, 0],
                    delta_time_us: 4545,
                }),
                hex("FF FE 30 00 CF DD 00 | C1 51 1E 18 24 0A 06 00 | D2 04 00 00 00 00 00 00 | 2E FB FF FF FF FF FF FF |
                     00 00 00 00 00 00 00 00 | 08 00 00 00 | F8 FF FF FF | 00 00 00 00 | C1 11 00 00 | DE"),
            ),
            (
                CurrentMessage::Odometry(Pose2dMsg {
                    utime_us: UTIME,
                    x_m: 1.0,
                    y_m: -0.5,
                    theta_rad: 1.570_796_4,
                }),
                hex("FF FE 14 00 EB D2 00 | C1 51 1E 18 24 0A 06 00 | 00 00 80 3F | 00 00 00 BF | DB 0F C9 3F | 41"),
            ),
            (
                CurrentMessage::Imu(ImuMsg {
                    utime_us: UTIME,
                    gyro_rad_s: [0.0, 0.0, 0.5],
                    accel_m_s2: [0.0, 0.0, 9.81],
                    mag_ut: [20.0, 0.0, -40.0],
                    angles_rpy: [0.0, 0.0, 1.0],
                    angles_quat: [1.0, 0.0, 0.0, 0.0],
                    temp: 0.0,
                }),
                hex("FF FE 4C 00 B3 DC 00 | C1 51 1E 18 24 0A 06 00 | 00 00 00 00 00 00 00 00 00 00 00 3F |
                     00 00 00 00 00 00 00 00 C3 F5 1C 41 | 00 00 A0 41 00 00 00 00 00 00 20 C2 | 00 00 00 00 00 00 00 00 00 00 80 3F |
                     00 00 80 3F 00 00 00 00 00 00 00 00 00 00 00 00 | 00 00 00 00 | 12"),
            ),
            (
                CurrentMessage::AnalogIn(AnalogMsg {
                    utime_us: UTIME,
                    raw: [0, 0, 0, 3000],
                    volts: [0.0, 0.0, 0.0, 10.986_328],
                }),
                hex("FF FE 20 00 DF DF 00 | C1 51 1E 18 24 0A 06 00 | 00 00 00 00 00 00 B8 0B | 00 00 00 00 00 00 00 00 00 00 00 00 00 C8 2F 41 | A9"),
            ),
        ]
    }

    #[test]
    fn worked_examples_encode_byte_for_byte() {
        for (message, frame) in worked_examples() {
            assert_eq!(message.encode(), frame, "{message:?}");
        }
    }

    #[test]
    fn worked_examples_decode_to_their_values() {
        let stream: Vec<u8> = worked_examples().into_iter().flat_map(|(_, f)| f).collect();
        let mut decoder = FrameDecoderOf::<Current>::new();
        let got = decoder.push(&stream);
        let want: Vec<CurrentMessage> = worked_examples().into_iter().map(|(m, _)| m).collect();
        assert_eq!(got, want);
        assert_eq!(decoder.stats().frames_ok, want.len() as u64);
    }

    #[test]
    fn w23_frames_are_not_current_messages() {
        // W23 encoders (240, 28 bytes) and a W23 IMU (220 with 60 bytes, the wrong size here).
        let mut stream = build_frame(240, &[0; 28]);
        stream.extend(build_frame(TOPIC_IMU, &[0; 60]));
        let mut decoder = FrameDecoderOf::<Current>::new();
        assert!(decoder.push(&stream).is_empty());
        assert_eq!(decoder.stats().unknown_topic, 1);
        assert!(decoder.stats().wrong_length >= 1);
    }

    #[test]
    fn readings_take_the_wheel_slots_and_clamp_the_time() {
        let encoders = CurrentMessage::Encoders(EncodersMsg {
            utime_us: -4,
            ticks: [11, -22, 33],
            delta_ticks: [1, -2, 3],
            delta_time_us: 4545,
        });
        assert_eq!(
            encoders.reading(),
            Some(BoardReading::Encoders(EncoderReading {
                utime_us: 0,
                left_ticks: 11,
                right_ticks: -22,
                left_delta: 1,
                right_delta: -2,
            }))
        );
        let imu = CurrentMessage::Imu(ImuMsg {
            utime_us: UTIME,
            gyro_rad_s: [0.1, 0.2, 0.5],
            ..ImuMsg::default()
        });
        assert_eq!(
            imu.reading(),
            Some(BoardReading::Imu(ImuReading {
                utime_us: UTIME as u64,
                gyro_z_rad_s: 0.5,
            }))
        );
        assert_eq!(
            CurrentMessage::MotorVel(SlotsMsg::default()).reading(),
            None
        );
    }

    #[test]
    fn short_payload_is_refused() {
        assert_eq!(
            CurrentMessage::decode_payload(TOPIC_VEL_CMD, &[0; 16]),
            Err(DecodeError::WrongLength {
                topic: TOPIC_VEL_CMD,
                expected: 20,
                actual: 16
            })
        );
    }
}
