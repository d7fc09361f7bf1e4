//! The framing both MBot firmware generations share (`shared/specs/mbot-serial.md` section 3,
//! `mbot-serial-current.md` section 3): the frame encoder, the checksums and a streaming,
//! resynchronising frame decoder, generic over a generation's topics and payloads
//! ([`Protocol`]: [`super::mbot_serial::W23`], [`super::mbot_serial_current::Current`], or
//! [`AnyTopic`] while the generation is not yet known).
//!
//! ```text
//! FF FE len_lo len_hi len_chk topic_lo topic_hi payload[len] msg_chk
//! ```
//!
//! All multi-byte values are little-endian. `len_chk` covers the two length bytes, `msg_chk`
//! covers the topic id and the payload; for both, `(sum of covered bytes + checksum) % 256 ==
//! 255`.

use thiserror::Error;

/// First byte of every frame.
pub const SYNC: u8 = 0xFF;
/// Second byte of every frame (rosserial "Hydro+" protocol version).
pub const VERSION: u8 = 0xFE;
/// Sync, version, 2 length bytes, length checksum, 2 topic bytes.
pub const HEADER_LEN: usize = 7;
/// Message checksum.
pub const FOOTER_LEN: usize = 1;
/// Largest payload the encoder emits. The reference firmware computes the low
/// length byte as `len % 255`, so it would mis-frame lengths >= 255.
pub const MAX_ENCODE_PAYLOAD_LEN: usize = 254;
/// Largest payload length the decoder accepts in a header (longer is rejected).
pub const MAX_DECODE_PAYLOAD_LEN: usize = 255;
/// Largest frame the decoder ever buffers; bounds its memory.
pub const MAX_FRAME_LEN: usize = HEADER_LEN + MAX_DECODE_PAYLOAD_LEN + FOOTER_LEN;

/// Why a frame could not be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum EncodeError {
    #[error(
        "payload of {len} bytes is too long: at most {MAX_ENCODE_PAYLOAD_LEN} bytes \
         (the reference firmware mis-encodes lengths >= 255)"
    )]
    PayloadTooLong { len: usize },
}

/// Why a payload could not be decoded into a generation's message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum DecodeError {
    #[error("unknown topic id {topic}")]
    UnknownTopic { topic: u16 },
    #[error("topic {topic} expects a {expected}-byte payload, got {actual} bytes")]
    WrongLength {
        topic: u16,
        expected: usize,
        actual: usize,
    },
}

/// What a [`FrameDecoderOf`] needs from a firmware generation: the payload length of each
/// topic it knows, and how to turn a checked payload into a message.
pub trait Protocol {
    /// The messages of this generation.
    type Message;
    /// Payload length of a known topic, `None` for any topic of any length.
    fn expected_payload_len(topic: u16) -> Option<usize>;
    /// Decode a checksum-verified payload.
    fn decode_payload(topic: u16, payload: &[u8]) -> Result<Self::Message, DecodeError>;
}

/// A well-formed frame of any topic, payload not interpreted: what the generation detector
/// and a link that speaks more than one generation read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawFrame {
    pub topic: u16,
    pub payload: Vec<u8>,
}

/// Frames of any topic and length (both generations share the framing).
#[derive(Debug, Clone, Copy, Default)]
pub struct AnyTopic;

impl Protocol for AnyTopic {
    type Message = RawFrame;
    fn expected_payload_len(_topic: u16) -> Option<usize> {
        None
    }
    fn decode_payload(topic: u16, payload: &[u8]) -> Result<RawFrame, DecodeError> {
        Ok(RawFrame {
            topic,
            payload: payload.to_vec(),
        })
    }
}

/// Frame an arbitrary payload. Refuses payloads of 255 bytes or more, which
/// the reference firmware cannot frame correctly.
pub fn encode_frame(topic: u16, payload: &[u8]) -> Result<Vec<u8>, EncodeError> {
    if payload.len() > MAX_ENCODE_PAYLOAD_LEN {
        return Err(EncodeError::PayloadTooLong { len: payload.len() });
    }
    Ok(build_frame(topic, payload))
}

/// Frame without the length check; callers guarantee `payload.len() <= 254`.
pub(super) fn build_frame(topic: u16, payload: &[u8]) -> Vec<u8> {
    let len = payload.len();
    // Masks, not `% 255` as in the reference encoder (see the spec's bug notes).
    let len_lo = (len & 0xFF) as u8;
    let len_hi = ((len >> 8) & 0xFF) as u8;
    let topic_lo = (topic & 0xFF) as u8;
    let topic_hi = (topic >> 8) as u8;
    let len_chk = 0xFF - sum8(&[len_lo, len_hi]);
    let msg_chk = 0xFF - sum8(&[topic_lo, topic_hi]).wrapping_add(sum8(payload));

    let mut frame = Vec::with_capacity(HEADER_LEN + len + FOOTER_LEN);
    frame.extend_from_slice(&[SYNC, VERSION, len_lo, len_hi, len_chk, topic_lo, topic_hi]);
    frame.extend_from_slice(payload);
    frame.push(msg_chk);
    frame
}

/// Sum of bytes modulo 256.
fn sum8(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0u8, |acc, &b| acc.wrapping_add(b))
}

/// Counters kept by [`FrameDecoderOf`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecoderStats {
    /// Frames decoded into messages.
    pub frames_ok: u64,
    /// Headers whose `len_chk` did not match.
    pub length_checksum_errors: u64,
    /// Frames whose `msg_chk` did not match.
    pub message_checksum_errors: u64,
    /// Headers with a length over 255, or not matching a known topic's layout.
    pub wrong_length: u64,
    /// Well-formed frames with a topic this module does not decode.
    pub unknown_topic: u64,
    /// Input bytes removed without becoming part of a decoded message
    /// (hunt skips, dropped sync bytes, whole unknown-topic frames).
    pub bytes_discarded: u64,
    /// Pending partial frames dropped by [`FrameDecoderOf::expire_partial`].
    pub partial_timeouts: u64,
}

/// Streaming decoder: feed it whatever `read` returned, get whole messages back.
///
/// Any rejected candidate frame costs only its sync byte; the hunt resumes at
/// the next byte, so a real frame starting inside a bad one is still found.
/// Memory is bounded by [`MAX_FRAME_LEN`] bytes regardless of input.
#[derive(Debug, Clone)]
pub struct FrameDecoderOf<P: Protocol> {
    /// Unconsumed input. Between calls it is empty or holds exactly one
    /// incomplete candidate frame (starting with `SYNC`), so it stays
    /// shorter than `MAX_FRAME_LEN`.
    buf: Vec<u8>,
    stats: DecoderStats,
    protocol: std::marker::PhantomData<P>,
}

impl<P: Protocol> Default for FrameDecoderOf<P> {
    fn default() -> Self {
        Self::new()
    }
}

/// Outcome of one parsing step at the front of the buffer.
enum Step<M> {
    /// The front is an incomplete candidate frame (or the buffer is empty).
    NeedMore,
    /// Bytes were dropped or skipped; look again.
    Continue,
    Message(M),
}

impl<P: Protocol> FrameDecoderOf<P> {
    pub fn new() -> Self {
        Self {
            buf: Vec::with_capacity(MAX_FRAME_LEN),
            stats: DecoderStats::default(),
            protocol: std::marker::PhantomData,
        }
    }

    /// Feed received bytes; returns the messages completed by them, in order.
    pub fn push(&mut self, mut bytes: &[u8]) -> Vec<P::Message> {
        let mut out = Vec::new();
        while !bytes.is_empty() {
            let room = MAX_FRAME_LEN.saturating_sub(self.buf.len());
            if room == 0 {
                // Unreachable: parsing always resolves a full-size buffer.
                // Kept so that a logic error can never grow memory or spin.
                self.discard(1);
                continue;
            }
            let (now, later) = bytes.split_at(room.min(bytes.len()));
            self.buf.extend_from_slice(now);
            bytes = later;
            self.parse(&mut out);
        }
        out
    }

    /// Call when no byte has arrived for the frame timeout (50-100 ms).
    ///
    /// Drops the pending partial frame's sync byte (counted in
    /// `partial_timeouts`) and re-parses the rest of the buffered bytes, which
    /// may contain complete frames (returned) or the start of another frame
    /// (kept). Does nothing if no partial frame is pending.
    pub fn expire_partial(&mut self) -> Vec<P::Message> {
        let mut out = Vec::new();
        if self.has_partial() {
            self.stats.partial_timeouts = self.stats.partial_timeouts.saturating_add(1);
            self.discard(1);
            self.parse(&mut out);
        }
        out
    }

    /// True if an incomplete candidate frame is buffered.
    pub fn has_partial(&self) -> bool {
        !self.buf.is_empty()
    }

    /// Number of buffered, not yet resolved bytes (always `< MAX_FRAME_LEN`
    /// between calls).
    pub fn buffered_len(&self) -> usize {
        self.buf.len()
    }

    pub fn stats(&self) -> &DecoderStats {
        &self.stats
    }

    fn parse(&mut self, out: &mut Vec<P::Message>) {
        loop {
            match self.step() {
                Step::NeedMore => return,
                Step::Continue => {}
                Step::Message(m) => out.push(m),
            }
        }
    }

    fn step(&mut self) -> Step<P::Message> {
        let Some(&first) = self.buf.first() else {
            return Step::NeedMore;
        };
        if first != SYNC {
            let junk = self
                .buf
                .iter()
                .position(|&b| b == SYNC)
                .unwrap_or(self.buf.len());
            self.discard(junk);
            return Step::Continue;
        }
        match self.buf.get(1) {
            None => return Step::NeedMore,
            Some(&VERSION) => {}
            // Rule 1: the offending byte may itself be a sync byte.
            Some(_) => return self.reject(),
        }

        let Some(&[len_lo, len_hi, len_chk]) = self.buf.get(2..5) else {
            return Step::NeedMore;
        };
        if sum8(&[len_lo, len_hi, len_chk]) != 0xFF {
            bump(&mut self.stats.length_checksum_errors, 1);
            return self.reject();
        }
        let payload_len = usize::from(len_lo) | (usize::from(len_hi) << 8);
        if payload_len > MAX_DECODE_PAYLOAD_LEN {
            bump(&mut self.stats.wrong_length, 1);
            return self.reject();
        }

        let Some(&[topic_lo, topic_hi]) = self.buf.get(5..7) else {
            return Step::NeedMore;
        };
        let topic = u16::from(topic_lo) | (u16::from(topic_hi) << 8);
        let expected = P::expected_payload_len(topic);
        // Reject early rather than wait for a payload of the wrong size.
        if expected.is_some_and(|n| n != payload_len) {
            bump(&mut self.stats.wrong_length, 1);
            return self.reject();
        }

        let frame_len = HEADER_LEN + payload_len + FOOTER_LEN;
        let Some(frame) = self.buf.get(..frame_len) else {
            return Step::NeedMore;
        };
        // msg_chk covers topic + payload; including it the sum must be 0xFF.
        let covered = frame.get(5..).unwrap_or_default();
        if sum8(covered) != 0xFF {
            bump(&mut self.stats.message_checksum_errors, 1);
            return self.reject();
        }
        let payload = frame
            .get(HEADER_LEN..HEADER_LEN + payload_len)
            .unwrap_or_default();
        match P::decode_payload(topic, payload) {
            Ok(msg) => {
                bump(&mut self.stats.frames_ok, 1);
                self.buf.drain(..frame_len);
                Step::Message(msg)
            }
            Err(DecodeError::UnknownTopic { .. }) => {
                bump(&mut self.stats.unknown_topic, 1);
                self.discard(frame_len);
                Step::Continue
            }
            Err(DecodeError::WrongLength { .. }) => {
                bump(&mut self.stats.wrong_length, 1);
                self.reject()
            }
        }
    }

    /// Drop only the sync byte of a bad candidate and hunt on from the next
    /// byte: a real frame may start inside the rejected one (rules 1, 2, 5).
    fn reject(&mut self) -> Step<P::Message> {
        self.discard(1);
        Step::Continue
    }

    fn discard(&mut self, n: usize) {
        let n = n.min(self.buf.len());
        self.buf.drain(..n);
        bump(&mut self.stats.bytes_discarded, n as u64);
    }
}

/// Counters saturate instead of overflowing (no panics in debug builds).
fn bump(counter: &mut u64, n: u64) {
    *counter = counter.saturating_add(n);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hardware::mbot_serial_current::{Current, CurrentMessage};
    use proptest::prelude::*;

    /// Push `stream` in chunks of the given (cycled) sizes, then expire what is left; check
    /// the buffer bound after every call. Returns the messages.
    fn drain<P: Protocol>(
        d: &mut FrameDecoderOf<P>,
        stream: &[u8],
        sizes: &[usize],
    ) -> Vec<P::Message> {
        let mut out = Vec::new();
        let mut rest = stream;
        for &size in sizes.iter().cycle() {
            if rest.is_empty() {
                break;
            }
            let (now, later) = rest.split_at(size.clamp(1, rest.len()));
            out.extend(d.push(now));
            assert!(d.buffered_len() < MAX_FRAME_LEN);
            rest = later;
        }
        let mut expiries = 0;
        while d.has_partial() {
            out.extend(d.expire_partial());
            expiries += 1;
            assert!(expiries <= MAX_FRAME_LEN, "expiring does not end");
        }
        out
    }

    /// Bytes biased towards the framing's special values, with whole frames of any topic.
    fn arb_stream() -> impl Strategy<Value = Vec<u8>> {
        let byte = prop_oneof![4 => any::<u8>(), 2 => Just(SYNC), 1 => Just(VERSION)];
        let segment = prop_oneof![
            prop::collection::vec(byte, 0..64),
            (any::<u16>(), prop::collection::vec(any::<u8>(), 0..80))
                .prop_map(|(topic, payload)| build_frame(topic, &payload)),
        ];
        prop::collection::vec(segment, 0..30).prop_map(|s| s.concat())
    }

    proptest! {
        /// The W23 decoder has its own properties (`mbot_serial`); the same framing under the
        /// other two protocols: no panic, bounded memory, every byte a frame's or discarded.
        #[test]
        fn any_protocol_accounts_for_every_byte(
            stream in prop_oneof![prop::collection::vec(any::<u8>(), 0..1500), arb_stream()],
            sizes in prop::collection::vec(1usize..300, 1..6),
        ) {
            let mut raw = FrameDecoderOf::<AnyTopic>::new();
            let frames = drain(&mut raw, &stream, &sizes);
            let framed: usize = frames.iter().map(|f| HEADER_LEN + f.payload.len() + FOOTER_LEN).sum();
            prop_assert_eq!(raw.stats().frames_ok as usize, frames.len());
            prop_assert_eq!(framed + raw.stats().bytes_discarded as usize, stream.len());

            let mut current = FrameDecoderOf::<Current>::new();
            let messages: Vec<CurrentMessage> = drain(&mut current, &stream, &sizes);
            let decoded: usize = messages
                .iter()
                .map(|m| HEADER_LEN + m.encode_payload().len() + FOOTER_LEN)
                .sum();
            prop_assert_eq!(current.stats().frames_ok as usize, messages.len());
            prop_assert_eq!(decoded + current.stats().bytes_discarded as usize, stream.len());
        }
    }

    #[test]
    fn checksums_make_each_covered_sum_255() {
        let frame = build_frame(0x1234, &[1, 2, 3]);
        let [_, _, len_lo, len_hi, len_chk, covered @ ..] = frame.as_slice() else {
            panic!("a frame has a header");
        };
        assert_eq!(sum8(&[*len_lo, *len_hi, *len_chk]), 0xFF);
        assert_eq!(sum8(covered), 0xFF);
        let mut d = FrameDecoderOf::<AnyTopic>::new();
        assert_eq!(
            d.push(&frame),
            [RawFrame {
                topic: 0x1234,
                payload: vec![1, 2, 3]
            }]
        );
    }
}
