//! The two MBot control-board firmware generations, telling them apart from the byte stream
//! (`shared/specs/mbot-serial-current.md` section 8), their keep-alive timing, and which
//! `robot.ron` encoder section each one's counts follow (the only place that picks one: the
//! plugin hands the core forward-positive counts, so nothing else knows the board).

use super::mbot_frame::RawFrame;
use super::mbot_serial::{self, MbotMessage, MotorCommandMsg, Timesync};
use super::mbot_serial_current::{self as current, CurrentMessage, Twist2dMsg};
use crate::config::{BoardEncoders, EncoderSpec, RobotConfig};
use std::time::Duration;

/// A control-board firmware generation. Same framing, different topics and payloads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum BoardGeneration {
    /// ROB550 W23 firmware (`mbot-serial.md`): topics 240/220/210, 50 Hz.
    W23,
    /// Current mbot_firmware v1.x (`mbot-serial-current.md`): topics 221/220/234..., 1 s
    /// timesync watchdog.
    Current,
}

impl BoardGeneration {
    /// Name as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::W23 => "w23",
            Self::Current => "current",
        }
    }

    /// The generation named `name` ([`BoardGeneration::name`]), if any.
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::W23, Self::Current]
            .into_iter()
            .find(|g| g.name() == name)
    }

    /// This generation's section of `robot.ron`'s `encoders`.
    pub fn encoder(self, encoders: &BoardEncoders) -> &EncoderSpec {
        match self {
            Self::W23 => &encoders.w23,
            Self::Current => &encoders.current,
        }
    }

    /// This generation's section of `robot.ron`'s `encoders`, to replace.
    pub fn encoder_mut(self, encoders: &mut BoardEncoders) -> &mut EncoderSpec {
        match self {
            Self::W23 => &mut encoders.w23,
            Self::Current => &mut encoders.current,
        }
    }

    /// Period between timesyncs. The current board stops its motors and its stream when no
    /// timesync came for more than 1 s, so sync well inside that (spec 5.2: 100 to 250 ms);
    /// W23 uses only the first one, a slow refresh is enough.
    pub fn timesync_period(self) -> Duration {
        match self {
            Self::W23 => Duration::from_secs(1),
            Self::Current => Duration::from_millis(250),
        }
    }

    /// The timesync frame (byte-identical in both generations).
    pub fn timesync_frame(self, utime_us: u64) -> Vec<u8> {
        match self {
            Self::W23 => MbotMessage::Timesync(Timesync { utime_us }).encode(),
            Self::Current => CurrentMessage::Timesync {
                utime_us: i64::try_from(utime_us).unwrap_or(i64::MAX),
            }
            .encode(),
        }
    }

    /// The body velocity command of this generation: W23 topic 230 (16 bytes), current
    /// MBOT_VEL_CMD 214 (20 bytes). Each is meaningless or dangerous on the other board.
    pub fn velocity_frame(self, utime_us: u64, linear_m_s: f32, angular_rad_s: f32) -> Vec<u8> {
        match self {
            Self::W23 => MbotMessage::MotorCommand(MotorCommandMsg {
                utime_us,
                trans_v_m_s: linear_m_s,
                angular_v_rad_s: angular_rad_s,
            })
            .encode(),
            Self::Current => CurrentMessage::VelocityCommand(Twist2dMsg {
                utime_us: i64::try_from(utime_us).unwrap_or(i64::MAX),
                vx_m_s: linear_m_s,
                vy_m_s: 0.0,
                wz_rad_s: angular_rad_s,
            })
            .encode(),
        }
    }
}

impl std::fmt::Display for BoardGeneration {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// `--board`: detect, or insist on one generation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BoardChoice {
    /// Take whatever the stream shows.
    #[default]
    Auto,
    /// Refuse any other generation.
    Only(BoardGeneration),
}

impl std::str::FromStr for BoardChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            other => BoardGeneration::from_name(other)
                .map(Self::Only)
                .ok_or_else(|| format!("unknown board `{other}`: expected w23, current or auto")),
        }
    }
}

/// `robot.ron` with `board`'s encoder section replaced by `spec` (`botlab calibrate encoders`).
pub fn robot_ron_with_encoders(
    robot: &RobotConfig,
    board: BoardGeneration,
    spec: EncoderSpec,
    how: &str,
) -> String {
    let mut robot = robot.clone();
    *board.encoder_mut(&mut robot.encoders) = spec;
    let body =
        ron::ser::to_string_pretty(&robot, ron::ser::PrettyConfig::default()).unwrap_or_default();
    format!("// Robot geometry and sensors; the {board} encoders measured by `{how}`.\n{body}\n")
}

/// The generation a well-formed frame proves, if it is decisive (spec section 8 table).
/// ODOMETRY (210/20) and the timesync are the same in both: not decisive.
pub fn classify_frame(topic: u16, payload_len: usize) -> Option<BoardGeneration> {
    let w23 = mbot_serial::expected_payload_len(topic) == Some(payload_len);
    let cur = current::expected_payload_len(topic) == Some(payload_len);
    match (w23, cur) {
        (true, false) => Some(BoardGeneration::W23),
        (false, true) => Some(BoardGeneration::Current),
        // W23 omni build: OMNI_ENCODERS.
        (false, false) if topic == 241 && payload_len == 38 => Some(BoardGeneration::W23),
        _ => None,
    }
}

/// Reads the first frames after the first timesync and names the generation.
#[derive(Debug, Default, Clone)]
pub struct GenerationDetector {
    /// `(topic, payload length)` of the frames seen, first arrivals first (bounded).
    seen: Vec<(u16, usize, u32)>,
    frames: u64,
}

/// Frames without a decisive one after which the stream is declared unrecognised.
pub const UNDECIDED_FRAME_LIMIT: u64 = 40;

impl GenerationDetector {
    /// Take one frame; `Some` once a decisive frame arrived.
    pub fn push(&mut self, frame: &RawFrame) -> Option<BoardGeneration> {
        self.frames += 1;
        let len = frame.payload.len();
        let room = self.seen.len() < 16;
        match self
            .seen
            .iter_mut()
            .find(|(t, l, _)| *t == frame.topic && *l == len)
        {
            Some((_, _, n)) => *n = n.saturating_add(1),
            None if room => self.seen.push((frame.topic, len, 1)),
            None => {}
        }
        classify_frame(frame.topic, len)
    }

    /// Frames seen so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Enough frames arrived and none was decisive.
    pub fn gave_up(&self) -> bool {
        self.frames >= UNDECIDED_FRAME_LIMIT
    }

    /// What arrived, for an error message: "topic 210 (20 bytes) x12, topic 77 (3 bytes) x1".
    pub fn describe(&self) -> String {
        if self.seen.is_empty() {
            return "no well-formed frame".into();
        }
        self.seen
            .iter()
            .map(|(t, l, n)| format!("topic {t} ({l} bytes) x{n}"))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// When the next timesync is due: a fixed period counted from the last one sent, on any
/// clock (the link passes `Instant` offsets; tests pass simulated time).
#[derive(Debug, Clone, Copy)]
pub struct KeepAlive {
    period: Duration,
    last_sent: Option<Duration>,
}

impl KeepAlive {
    pub fn new(period: Duration) -> Self {
        Self {
            period,
            last_sent: None,
        }
    }

    /// Change the period (once the generation is known); the next one is due from the last.
    pub fn set_period(&mut self, period: Duration) {
        self.period = period;
    }

    /// Is a timesync due at `now`?
    pub fn due(&self, now: Duration) -> bool {
        self.last_sent
            .is_none_or(|t| now.saturating_sub(t) >= self.period)
    }

    /// A timesync went out at `now`.
    pub fn sent(&mut self, now: Duration) {
        self.last_sent = Some(now);
    }

    /// Forget the last one (new connection): the next is due at once.
    pub fn reset(&mut self) {
        self.last_sent = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(topic: u16, len: usize) -> RawFrame {
        RawFrame {
            topic,
            payload: vec![0; len],
        }
    }

    #[test]
    fn section_8_headers_classify() {
        use BoardGeneration::*;
        let table = [
            (221, 48, Some(Current)),
            (220, 76, Some(Current)),
            (234, 20, Some(Current)),
            (232, 20, Some(Current)),
            (233, 20, Some(Current)),
            (223, 32, Some(Current)),
            (236, 64, Some(Current)),
            (240, 28, Some(W23)),
            (241, 38, Some(W23)),
            (220, 60, Some(W23)),
            (210, 20, None),
            (201, 8, None),
            (99, 4, None),
        ];
        for (topic, len, want) in table {
            assert_eq!(classify_frame(topic, len), want, "topic {topic} len {len}");
        }
    }

    #[test]
    fn detector_names_what_arrived_when_undecided() {
        let mut d = GenerationDetector::default();
        for _ in 0..UNDECIDED_FRAME_LIMIT {
            assert_eq!(d.push(&raw(210, 20)), None);
        }
        assert!(d.gave_up());
        assert_eq!(
            d.describe(),
            format!("topic 210 (20 bytes) x{UNDECIDED_FRAME_LIMIT}")
        );
        assert_eq!(d.push(&raw(221, 48)), Some(BoardGeneration::Current));
    }

    #[test]
    fn commands_differ_by_generation() {
        let w23 = BoardGeneration::W23.velocity_frame(1, 0.0, 0.0);
        let cur = BoardGeneration::Current.velocity_frame(1, 0.0, 0.0);
        assert_eq!((w23[5], w23.len()), (230, 7 + 16 + 1));
        assert_eq!((cur[5], cur.len()), (214, 7 + 20 + 1));
        assert_eq!(
            BoardGeneration::W23.timesync_frame(5),
            BoardGeneration::Current.timesync_frame(5)
        );
    }

    /// Five simulated minutes of a link loop polling every 10 ms (with 0..40 ms of jitter
    /// from a loaded machine): the current board's 1 s watchdog is never reached.
    #[test]
    fn keep_alive_holds_the_current_board_for_five_minutes() {
        let mut keep_alive = KeepAlive::new(BoardGeneration::Current.timesync_period());
        let mut now = Duration::ZERO;
        let mut last: Option<Duration> = None;
        let mut worst = Duration::ZERO;
        let mut sent = 0;
        let mut jitter = 0u64;
        while now < Duration::from_secs(300) {
            if keep_alive.due(now) {
                keep_alive.sent(now);
                if let Some(l) = last {
                    worst = worst.max(now - l);
                }
                last = Some(now);
                sent += 1;
            }
            jitter = (jitter * 7 + 13) % 41;
            now += Duration::from_millis(10 + jitter);
        }
        assert!(worst < Duration::from_millis(300), "worst gap {worst:?}");
        assert!(sent > 300 * 3, "{sent} timesyncs");
    }

    #[test]
    fn each_generation_names_its_encoder_section() {
        use crate::config::ConfigFile;
        let robot = RobotConfig::embedded().expect("robot");
        for board in [BoardGeneration::W23, BoardGeneration::Current] {
            assert_eq!(BoardGeneration::from_name(board.name()), Some(board));
        }
        assert_eq!(BoardGeneration::from_name("auto"), None);
        assert_eq!(
            BoardGeneration::W23.encoder(&robot.encoders),
            &robot.encoders.w23
        );
        assert_eq!(
            BoardGeneration::Current.encoder(&robot.encoders),
            &robot.encoders.current
        );
        let spec = EncoderSpec {
            counts_per_revolution: 1558.0,
            left_polarity: -1,
            right_polarity: 1,
        };
        let text = robot_ron_with_encoders(&robot, BoardGeneration::W23, spec, "test");
        let back = RobotConfig::parse(&text, "robot.ron").expect("valid");
        assert_eq!(back.encoders.w23, spec);
        assert_eq!(back.encoders.current, robot.encoders.current);
    }

    #[test]
    fn board_choice_parses() {
        assert_eq!("auto".parse(), Ok(BoardChoice::Auto));
        assert_eq!(
            "current".parse(),
            Ok(BoardChoice::Only(BoardGeneration::Current))
        );
        assert!("w24".parse::<BoardChoice>().unwrap_err().contains("w24"));
    }
}
