//! The board side of the MBot serial framing, written from the specs
//! (`mbot-serial.md` section 2, `mbot-serial-current.md` section 2) independently of botlab's
//! codec, so that a framing error shared by both sides cannot pass the tests.
//!
//! ```text
//! FF FE len_lo len_hi len_chk topic_lo topic_hi payload msg_chk
//! len_chk = 255 - (len_lo + len_hi) % 256;  msg_chk = 255 - (topic bytes + payload) % 256
//! ```

/// One frame as the firmware's `encode_msg()` builds it (lengths and ids stay below 255, so
/// its `% 255` quirk does not show).
pub fn frame(topic: u16, payload: &[u8]) -> Vec<u8> {
    let len = payload.len() as u16;
    let [len_lo, len_hi] = len.to_le_bytes();
    let [topic_lo, topic_hi] = topic.to_le_bytes();
    let len_sum = (u32::from(len_lo) + u32::from(len_hi)) % 256;
    let msg_sum = payload
        .iter()
        .fold(u32::from(topic_lo) + u32::from(topic_hi), |a, &b| {
            a + u32::from(b)
        })
        % 256;
    let mut out = vec![
        0xFF,
        0xFE,
        len_lo,
        len_hi,
        (255 - len_sum) as u8,
        topic_lo,
        topic_hi,
    ];
    out.extend_from_slice(payload);
    out.push((255 - msg_sum) as u8);
    out
}

/// Little-endian payload builder.
#[derive(Default)]
pub struct Payload(pub Vec<u8>);

impl Payload {
    pub fn i64(mut self, v: i64) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    pub fn u64(mut self, v: u64) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    pub fn i32(mut self, v: i32) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    pub fn i16(mut self, v: i16) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    pub fn f32(mut self, v: f32) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    pub fn f32s(mut self, vs: &[f32]) -> Self {
        for v in vs {
            self.0.extend_from_slice(&v.to_le_bytes());
        }
        self
    }
}

/// A little-endian field at `offset`, zero where the payload is short (the firmware reads
/// whatever its buffer holds; zero is what the emulator assumes there).
pub fn field<const N: usize>(payload: &[u8], offset: usize) -> [u8; N] {
    let mut out = [0u8; N];
    for (i, b) in out.iter_mut().enumerate() {
        *b = payload.get(offset + i).copied().unwrap_or(0);
    }
    out
}

pub fn f32_at(payload: &[u8], offset: usize) -> f32 {
    f32::from_le_bytes(field(payload, offset))
}

pub fn i64_at(payload: &[u8], offset: usize) -> i64 {
    i64::from_le_bytes(field(payload, offset))
}

/// Counters of a [`WireParser`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WireStats {
    pub frames_ok: u64,
    pub header_errors: u64,
    pub checksum_errors: u64,
    pub partial_timeouts: u64,
}

/// Splits the host's byte stream into `(topic, payload)` frames. Like the firmware it does
/// not know lengths per topic; unlike it, a rejected candidate costs only its first byte.
#[derive(Debug, Default)]
pub struct WireParser {
    buf: Vec<u8>,
    pub stats: WireStats,
}

impl WireParser {
    pub fn push(&mut self, bytes: &[u8]) -> Vec<(u16, Vec<u8>)> {
        self.buf.extend_from_slice(bytes);
        let mut out = Vec::new();
        loop {
            match self.buf.iter().position(|&b| b == 0xFF) {
                Some(0) => {}
                Some(n) => {
                    self.buf.drain(..n);
                }
                None => {
                    self.buf.clear();
                    return out;
                }
            }
            if self.buf.len() < 7 {
                return out;
            }
            let (len_lo, len_hi, len_chk) = (self.buf[2], self.buf[3], self.buf[4]);
            let len_ok = (u32::from(len_lo) + u32::from(len_hi) + u32::from(len_chk)) % 256 == 255;
            if self.buf[1] != 0xFE || !len_ok {
                self.stats.header_errors += 1;
                self.buf.remove(0);
                continue;
            }
            let len = usize::from(u16::from_le_bytes([len_lo, len_hi]));
            if self.buf.len() < 7 + len + 1 {
                return out;
            }
            let sum = self.buf[5..7 + len + 1]
                .iter()
                .fold(0u32, |a, &b| a + u32::from(b));
            if sum % 256 != 255 {
                self.stats.checksum_errors += 1;
                self.buf.remove(0);
                continue;
            }
            let topic = u16::from_le_bytes([self.buf[5], self.buf[6]]);
            let payload = self.buf[7..7 + len].to_vec();
            self.buf.drain(..7 + len + 1);
            self.stats.frames_ok += 1;
            out.push((topic, payload));
        }
    }

    /// No byte for a while: give up on a partial frame.
    pub fn expire_partial(&mut self) -> Vec<(u16, Vec<u8>)> {
        if self.buf.is_empty() {
            return Vec::new();
        }
        self.stats.partial_timeouts += 1;
        self.buf.remove(0);
        self.push(&[])
    }

    pub fn has_partial(&self) -> bool {
        !self.buf.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spec_timesync_example() {
        let payload = Payload::default().u64(1_700_000_000_000_000).0;
        let want = [
            0xFF, 0xFE, 0x08, 0x00, 0xF7, 0xC9, 0x00, 0x00, 0x40, 0x1E, 0x18, 0x24, 0x0A, 0x06,
            0x00, 0x8C,
        ];
        assert_eq!(frame(201, &payload), want);
        let mut p = WireParser::default();
        assert_eq!(p.push(&want), vec![(201, payload)]);
    }
}
