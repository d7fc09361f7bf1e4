//! The streaming revolution assembler: scan nodes in, whole revolutions out, with the lidar's
//! clockwise angles turned into counter-clockwise robot-frame angles and every node kept in
//! acquisition order (the scan contract of `LidarScan`).
//!
//! Kept apart from the codec (it holds state across pushes: a partial node, the revolution
//! being built, counters) and from the driver (it never touches the port), so its
//! resynchronisation guarantees are property-tested on bytes alone.

use std::f64::consts::{PI, TAU};

use super::codec::*;

// ---------------------------------------------------------------------------------------------
// Revolution assembly
// ---------------------------------------------------------------------------------------------

/// Wraps an angle to `[-pi, pi)`.
pub fn wrap_angle(rad: f32) -> f32 {
    robot_angle(0.0, -f64::from(rad))
}

/// `wrap(mount_yaw - angle_cw)` computed in f64, returned as f32 in `[-pi, pi)`.
fn robot_angle(mount_yaw_rad: f32, angle_cw_rad: f64) -> f32 {
    let x = f64::from(mount_yaw_rad) - angle_cw_rad;
    let wrapped = (x + PI).rem_euclid(TAU) - PI;
    // Rounding to f32 can land exactly on +pi (f32 pi > f64 pi); fold it onto -pi.
    let mut a = wrapped as f32;
    if !a.is_finite() {
        a = 0.0;
    }
    if a >= std::f32::consts::PI {
        a -= std::f32::consts::TAU;
    }
    // Normalise -0.0 to 0.0 so sorting by total order behaves as expected.
    a + 0.0
}

/// One sample (node) of a revolution, in the robot frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidarSample {
    /// Counter-clockwise angle in `[-pi, pi)`, 0 = robot forward (after mount yaw).
    pub angle_rad: f32,
    /// Range in metres; 0.0 for a zero-distance node (no return).
    pub range_m: f32,
    /// Quality 0..63, as the device sent it (also for no-return nodes).
    pub quality: u8,
}

/// One complete 360-degree revolution: every node from one S=1 node up to the next, in the
/// order the device measured and sent them (clockwise), no-return nodes included.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Revolution {
    /// Every node's sample, in acquisition order.
    pub samples: Vec<LidarSample>,
}

impl Revolution {
    /// Nodes in this revolution, including zero-distance ones.
    pub fn node_count(&self) -> usize {
        self.samples.len()
    }

    /// The samples with a return (range > 0).
    pub fn returns(&self) -> impl Iterator<Item = &LidarSample> {
        self.samples.iter().filter(|s| s.range_m > 0.0)
    }
}

/// Counters of a [`ScanAssembler`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AssemblerStats {
    /// Nodes that passed the check bits (including zero-distance and discarded ones).
    pub nodes_ok: u64,
    /// Bytes dropped one at a time while resynchronising.
    pub resync_bytes_dropped: u64,
    /// Valid nodes with distance 0 (no return), kept in the output with range 0.0.
    pub invalid_distance: u64,
    /// Revolutions emitted.
    pub revolutions: u64,
    /// Valid nodes discarded because they preceded the first S=1 node (partial revolution).
    pub partial_nodes_discarded: u64,
    /// Revolutions discarded for exceeding [`ScanAssembler::MAX_NODES_PER_REVOLUTION`].
    pub oversized_revolutions: u64,
}

/// Streaming decoder from the byte stream following a `0x81` descriptor to revolutions.
///
/// Bytes are examined through a 5-byte window: a window that passes the node check is
/// consumed as a node; one that fails drops its first byte (counted in
/// [`AssemblerStats::resync_bytes_dropped`]) and is re-tested once the next byte arrives.
/// Internal memory is bounded: at most 4 pending bytes and
/// [`ScanAssembler::MAX_NODES_PER_REVOLUTION`] samples. Revolutions keep every node in
/// acquisition order (see [`Revolution`]).
#[derive(Debug, Clone)]
pub struct ScanAssembler {
    mount_yaw_rad: f32,
    window: [u8; SCAN_NODE_LEN],
    window_len: usize,
    in_revolution: bool,
    current: Vec<LidarSample>,
    stats: AssemblerStats,
}

impl Default for ScanAssembler {
    fn default() -> Self {
        Self::new(0.0)
    }
}

impl ScanAssembler {
    /// A revolution longer than this is discarded (an A1 produces ~360-720 nodes per turn).
    pub const MAX_NODES_PER_REVOLUTION: usize = 8192;

    /// New assembler. `mount_yaw_rad` is the robot-frame CCW yaw of the lidar's 0-degree mark
    /// (0 = the lidar's 0 degrees faces robot forward).
    pub fn new(mount_yaw_rad: f32) -> Self {
        ScanAssembler {
            mount_yaw_rad: if mount_yaw_rad.is_finite() {
                mount_yaw_rad
            } else {
                0.0
            },
            window: [0; SCAN_NODE_LEN],
            window_len: 0,
            in_revolution: false,
            current: Vec::new(),
            stats: AssemblerStats::default(),
        }
    }

    /// Mount yaw used for the conversion.
    pub fn mount_yaw_rad(&self) -> f32 {
        self.mount_yaw_rad
    }

    /// Counters so far.
    pub fn stats(&self) -> AssemblerStats {
        self.stats
    }

    /// Bytes held waiting for the rest of a node (0..=4).
    pub fn pending_bytes(&self) -> usize {
        self.window_len
    }

    /// Forgets pending bytes and the revolution in progress (e.g. after a scan restart); the
    /// next revolution starts at the next S=1 node. Counters are kept.
    pub fn reset(&mut self) {
        self.window_len = 0;
        self.in_revolution = false;
        self.current.clear();
    }

    /// Converts one node to a robot-frame sample (range 0.0 for a zero-distance node).
    pub fn to_sample(&self, node: &ScanNode) -> LidarSample {
        LidarSample {
            angle_rad: robot_angle(self.mount_yaw_rad, f64::from(node.angle_deg).to_radians()),
            range_m: if node.distance_mm > 0.0 {
                node.distance_mm / 1000.0
            } else {
                0.0
            },
            quality: node.quality,
        }
    }

    /// Feeds bytes; returns every revolution completed by them, oldest first.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<Revolution> {
        let mut out = Vec::new();
        for &b in bytes {
            if let Some(slot) = self.window.get_mut(self.window_len) {
                *slot = b;
                self.window_len += 1;
            }
            if self.window_len < SCAN_NODE_LEN {
                continue;
            }
            match ScanNode::decode(self.window) {
                Some(node) => {
                    self.window_len = 0;
                    if let Some(rev) = self.on_node(&node) {
                        out.push(rev);
                    }
                }
                None => {
                    self.window.copy_within(1.., 0);
                    self.window_len = SCAN_NODE_LEN - 1;
                    self.stats.resync_bytes_dropped += 1;
                }
            }
        }
        out
    }

    fn on_node(&mut self, node: &ScanNode) -> Option<Revolution> {
        self.stats.nodes_ok += 1;
        let mut finished = None;
        if node.start {
            if self.in_revolution {
                finished = Some(self.finish_revolution());
            }
            self.in_revolution = true;
        }
        let sample = self.to_sample(node);
        if sample.range_m == 0.0 {
            self.stats.invalid_distance += 1;
        }
        if !self.in_revolution {
            self.stats.partial_nodes_discarded += 1;
            return finished;
        }
        if self.current.len() >= Self::MAX_NODES_PER_REVOLUTION {
            self.stats.oversized_revolutions += 1;
            self.in_revolution = false;
            self.current.clear();
            return finished;
        }
        self.current.push(sample);
        finished
    }

    fn finish_revolution(&mut self) -> Revolution {
        // Acquisition order is kept: consumers read each beam's time from its position.
        let samples = std::mem::replace(&mut self.current, Vec::with_capacity(1024));
        self.stats.revolutions += 1;
        Revolution { samples }
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::hardware::rplidar::codec::tests::assert_close;
    use proptest::prelude::*;
    use std::f32::consts::{FRAC_PI_2, PI as PI32};

    // --- helpers -------------------------------------------------------------------------

    /// Raw wire quantities of one node.
    #[derive(Debug, Clone, Copy)]
    pub(crate) struct RawNode {
        start: bool,
        quality: u8,
        angle_q6: u16,
        distance_q2: u16,
    }

    impl RawNode {
        fn bytes(&self) -> [u8; 5] {
            encode_scan_node(self.start, self.quality, self.angle_q6, self.distance_q2)
        }
    }

    pub(crate) fn stream(nodes: &[RawNode]) -> Vec<u8> {
        nodes.iter().flat_map(|n| n.bytes()).collect()
    }

    /// Reference model: the revolutions a perfect decoder emits for `nodes`.
    pub(crate) fn model_revolutions(nodes: &[RawNode], yaw: f32) -> Vec<Revolution> {
        let conv = ScanAssembler::new(yaw);
        let mut out = Vec::new();
        let mut current: Option<Revolution> = None;
        for n in nodes {
            if n.start {
                if let Some(rev) = current.take() {
                    out.push(rev);
                }
                current = Some(Revolution::default());
            }
            if let Some(rev) = current.as_mut() {
                let node = ScanNode::decode(n.bytes()).expect("model nodes are valid");
                rev.samples.push(conv.to_sample(&node));
            }
        }
        out
    }

    /// A realistic revolution set: `revs` turns of `per_rev` nodes plus one extra start node.
    pub(crate) fn realistic_nodes(revs: usize, per_rev: usize) -> Vec<RawNode> {
        let mut nodes = Vec::new();
        // A partial revolution first (discarded).
        for i in 0..17u32 {
            nodes.push(RawNode {
                start: false,
                quality: 40,
                angle_q6: (20_000 + i * 64) as u16,
                distance_q2: 3000,
            });
        }
        for r in 0..revs {
            for i in 0..per_rev {
                let angle = (i as u32 * 360 * 64 / per_rev as u32 + 13 + r as u32) as u16;
                let dist = if i % 50 == 7 {
                    0
                } else {
                    (4000 + (i * 37 + r * 11) % 3000) as u16
                };
                nodes.push(RawNode {
                    start: i == 0,
                    quality: (10 + i % 50) as u8,
                    angle_q6: angle,
                    distance_q2: dist,
                });
            }
        }
        nodes.push(RawNode {
            start: true,
            quality: 47,
            angle_q6: 5,
            distance_q2: 1000,
        });
        nodes
    }

    fn is_subsequence(needle: &[Revolution], hay: &[Revolution]) -> bool {
        let mut it = hay.iter();
        needle.iter().all(|n| it.any(|h| h == n))
    }

    // --- frame conversion ----------------------------------------------------------------

    fn one_sample(yaw: f32, angle_deg_q6: u16) -> f32 {
        let a = ScanAssembler::new(yaw);
        let node = ScanNode::decode(encode_scan_node(false, 1, angle_deg_q6, 400)).unwrap();
        a.to_sample(&node).angle_rad
    }

    #[test]
    fn clockwise_to_ccw_with_yaw_zero() {
        assert_close(one_sample(0.0, 90 * 64), -FRAC_PI_2);
        assert_eq!(one_sample(0.0, 0), 0.0);
        assert_close(one_sample(0.0, 180 * 64), -PI32);
        assert_close(one_sample(0.0, 270 * 64), FRAC_PI_2);
        assert_close(one_sample(0.0, 45 * 64), -PI32 / 4.0);
        assert_close(one_sample(0.0, 360 * 64), 0.0);
    }

    #[test]
    fn clockwise_to_ccw_with_yaw_pi() {
        assert_close(one_sample(PI32, 90 * 64), FRAC_PI_2);
        assert_close(one_sample(PI32, 0), -PI32);
        assert_close(one_sample(PI32, 180 * 64), 0.0);
        assert_close(one_sample(PI32, 270 * 64), -FRAC_PI_2);
    }

    #[test]
    fn wrap_is_half_open() {
        // f32 PI is slightly above the real pi, so it wraps to just above -pi.
        assert_close(wrap_angle(PI32), -PI32);
        assert!(wrap_angle(PI32) >= -PI32);
        // A value that rounds to f32 PI after wrapping is folded onto -pi.
        assert_eq!(robot_angle(0.0, -std::f64::consts::PI), -PI32);
        assert_eq!(robot_angle(0.0, std::f64::consts::PI), -PI32);
        assert_close(wrap_angle(3.0 * PI32 / 2.0), -FRAC_PI_2);
        assert_eq!(wrap_angle(0.0), 0.0);
        assert_eq!(wrap_angle(-0.0).to_bits(), 0.0f32.to_bits());
        assert_eq!(wrap_angle(f32::NAN), 0.0);
        for a in [1e-9f32, -1e-9, 7.0, -7.0, 1000.0, -1000.0] {
            let w = wrap_angle(a);
            assert!((-PI32..PI32).contains(&w), "{a} -> {w}");
        }
    }

    #[test]
    fn range_and_quality_conversion() {
        let a = ScanAssembler::default();
        let n = ScanNode::decode([0xBD, 0x41, 0x2D, 0x4A, 0x13]).unwrap();
        let s = a.to_sample(&n);
        assert_close(s.range_m, 1.2345);
        assert_eq!(s.quality, 47);
        let zero = ScanNode::decode(encode_scan_node(false, 5, 64, 0)).unwrap();
        assert_eq!(a.to_sample(&zero).range_m, 0.0);
        assert_eq!(
            a.to_sample(&zero).quality,
            5,
            "no-return nodes keep their quality"
        );
    }

    // --- assembler -----------------------------------------------------------------------

    #[test]
    fn splits_revolutions_and_discards_first_partial() {
        let nodes = realistic_nodes(3, 360);
        let bytes = stream(&nodes);
        let mut a = ScanAssembler::new(0.0);
        let revs = a.push(&bytes);
        assert_eq!(revs.len(), 3);
        assert_eq!(revs, model_revolutions(&nodes, 0.0));
        for r in &revs {
            assert_eq!(r.node_count(), 360);
            assert_eq!(r.returns().count(), 360 - 8); // i % 50 == 7 has distance 0
            // Acquisition order: the robot-frame angle turns clockwise (decreases, wrapped).
            assert!(r.samples.windows(2).all(|w| {
                let step = f64::from(w[1].angle_rad) - f64::from(w[0].angle_rad);
                crate::geometry::wrap_angle(step) < 0.0
            }));
            for (i, s) in r.samples.iter().enumerate() {
                assert_eq!(s.range_m == 0.0, i % 50 == 7, "beam {i}");
                assert_eq!(s.quality as usize, 10 + i % 50, "quality kept, beam {i}");
            }
        }
        let st = a.stats();
        assert_eq!(st.revolutions, 3);
        assert_eq!(st.partial_nodes_discarded, 17);
        assert_eq!(st.nodes_ok, nodes.len() as u64);
        assert_eq!(st.invalid_distance, 3 * 8);
        assert_eq!(st.resync_bytes_dropped, 0);
        assert_eq!(a.pending_bytes(), 0);
    }

    #[test]
    fn revolution_is_emitted_only_at_the_next_start() {
        let nodes = realistic_nodes(1, 10);
        let bytes = stream(&nodes);
        let (body, last) = bytes.split_at(bytes.len() - 5);
        let mut a = ScanAssembler::default();
        assert!(a.push(body).is_empty());
        let (l1, l2) = last.split_at(3);
        assert!(a.push(l1).is_empty());
        assert_eq!(a.pending_bytes(), 3);
        let revs = a.push(l2);
        assert_eq!(revs.len(), 1);
        assert_eq!(revs[0].node_count(), 10);
    }

    #[test]
    fn byte_by_byte_equals_one_push() {
        let nodes = realistic_nodes(4, 100);
        let bytes = stream(&nodes);
        let mut whole = ScanAssembler::new(0.3);
        let expected = whole.push(&bytes);
        let mut split = ScanAssembler::new(0.3);
        let got: Vec<Revolution> = bytes.iter().flat_map(|b| split.push(&[*b])).collect();
        assert_eq!(got, expected);
        assert_eq!(split.stats(), whole.stats());
    }

    #[test]
    fn samples_keep_acquisition_order() {
        // Clockwise 10, 100, 200, 350 deg -> CCW -10, -100, 160, 10 deg.
        let mut nodes: Vec<RawNode> = [10u16, 100, 200, 350]
            .iter()
            .enumerate()
            .map(|(i, d)| RawNode {
                start: i == 0,
                quality: i as u8,
                angle_q6: d * 64,
                distance_q2: 400,
            })
            .collect();
        nodes.push(RawNode {
            start: true,
            quality: 0,
            angle_q6: 0,
            distance_q2: 4,
        });
        let revs = ScanAssembler::default().push(&stream(&nodes));
        let deg: Vec<f32> = revs[0]
            .samples
            .iter()
            .map(|s| s.angle_rad.to_degrees().round())
            .collect();
        assert_eq!(deg, [-10.0, -100.0, 160.0, 10.0]);
        let q: Vec<u8> = revs[0].samples.iter().map(|s| s.quality).collect();
        assert_eq!(q, [0, 1, 2, 3]);
    }

    #[test]
    fn resync_after_garbage() {
        let nodes = realistic_nodes(3, 200);
        let mut bytes = vec![0x00, 0x00, 0xFF, 0x03];
        bytes.extend(stream(&nodes));
        let mut a = ScanAssembler::default();
        let revs = a.push(&bytes);
        assert_eq!(revs, model_revolutions(&nodes, 0.0));
        assert_eq!(a.stats().resync_bytes_dropped, 4);
    }

    #[test]
    fn lost_byte_in_realistic_stream_only_costs_its_revolution() {
        let nodes = realistic_nodes(4, 360);
        let expected = model_revolutions(&nodes, 0.0);
        assert_eq!(expected.len(), 4);
        let mut bytes = stream(&nodes);
        // Lose the angle byte of a node in the middle of the second revolution.
        let lost = (17 + 360 + 100) * 5 + 2;
        bytes.remove(lost);
        let mut a = ScanAssembler::default();
        let revs = a.push(&bytes);
        let st = a.stats();
        assert!(st.resync_bytes_dropped >= 1, "{st:?}");
        assert_eq!(revs.first(), Some(&expected[0]));
        assert!(is_subsequence(&expected[2..], &revs), "{st:?}");
        assert!(!revs.contains(&expected[1]));
        // Whatever was salvaged of revolution 1 sits between revolutions 0 and 2.
        let salvaged: usize = revs[1..revs.len() - 2].iter().map(|r| r.node_count()).sum();
        assert!(
            salvaged < 360 && salvaged > 300,
            "salvaged {salvaged}, {st:?}"
        );
    }

    #[test]
    fn zero_distance_kept_as_no_return_and_counted() {
        let nodes = vec![
            RawNode {
                start: true,
                quality: 1,
                angle_q6: 64,
                distance_q2: 0,
            },
            RawNode {
                start: false,
                quality: 1,
                angle_q6: 128,
                distance_q2: 0,
            },
            RawNode {
                start: false,
                quality: 1,
                angle_q6: 192,
                distance_q2: 8,
            },
            RawNode {
                start: true,
                quality: 1,
                angle_q6: 1,
                distance_q2: 0,
            },
            RawNode {
                start: true,
                quality: 1,
                angle_q6: 1,
                distance_q2: 4,
            },
        ];
        let mut a = ScanAssembler::default();
        let revs = a.push(&stream(&nodes));
        assert_eq!(revs.len(), 2);
        assert_eq!((revs[0].node_count(), revs[0].returns().count()), (3, 1));
        assert_eq!((revs[1].node_count(), revs[1].returns().count()), (1, 0));
        let ranges: Vec<f32> = revs[0].samples.iter().map(|s| s.range_m).collect();
        assert_eq!(ranges, [0.0, 0.0, 0.002]);
        assert_eq!(a.stats().invalid_distance, 3);
    }

    #[test]
    fn oversized_revolution_is_discarded_and_memory_bounded() {
        let mut a = ScanAssembler::default();
        let start = encode_scan_node(true, 1, 0, 400);
        let body = encode_scan_node(false, 1, 64, 400);
        let mut bytes = start.to_vec();
        for _ in 0..ScanAssembler::MAX_NODES_PER_REVOLUTION + 10 {
            bytes.extend_from_slice(&body);
        }
        bytes.extend_from_slice(&start);
        bytes.extend_from_slice(&body);
        bytes.extend_from_slice(&start);
        let revs = a.push(&bytes);
        assert_eq!(a.stats().oversized_revolutions, 1);
        assert_eq!(revs.len(), 1);
        assert_eq!(revs[0].node_count(), 2);
        assert!(a.current.capacity() <= 2 * ScanAssembler::MAX_NODES_PER_REVOLUTION);
    }

    #[test]
    fn reset_drops_pending_state() {
        let nodes = realistic_nodes(2, 20);
        let bytes = stream(&nodes);
        let mut a = ScanAssembler::default();
        a.push(&bytes[..(17 + 30) * 5 + 2]);
        a.reset();
        assert_eq!(a.pending_bytes(), 0);
        // After reset the next start begins a fresh revolution.
        let revs = a.push(&bytes[(17 + 40) * 5..]);
        assert!(revs.is_empty());
        assert_eq!(a.stats().revolutions, 1);
    }

    // --- properties ----------------------------------------------------------------------

    pub(crate) fn raw_node() -> impl Strategy<Value = RawNode> {
        (
            prop::bool::weighted(0.05),
            0u8..64,
            0u16..0x8000,
            any::<u16>(),
        )
            .prop_map(|(start, quality, angle_q6, distance_q2)| RawNode {
                start,
                quality,
                angle_q6,
                distance_q2,
            })
    }

    /// Nodes whose misaligned 5-byte windows all fail the check (angle_q6 odd, distance_q2
    /// with bits 0 and 1 clear and bit 8 == bit 9): offset 1 has S = !S = 1, offset 2 has
    /// C = 0, offset 3 has S = !S = 0, offset 4 has S = !S.
    fn self_sync_node() -> impl Strategy<Value = RawNode> {
        raw_node().prop_map(|mut n| {
            n.angle_q6 |= 1;
            let d = n.distance_q2 & !0b11;
            n.distance_q2 = (d & !(1 << 9)) | (((d >> 8) & 1) << 9);
            n
        })
    }

    #[derive(Debug, Clone)]
    enum Corruption {
        /// XOR a byte of the node with a non-zero mask.
        Flip(usize, u8),
        /// Lose a byte of the node.
        Drop(usize),
        /// Insert a garbage byte before the node.
        Insert(u8),
    }

    fn corruption() -> impl Strategy<Value = Corruption> {
        prop_oneof![
            (0usize..5, 1u8..=255).prop_map(|(o, m)| Corruption::Flip(o, m)),
            (0usize..5).prop_map(Corruption::Drop),
            any::<u8>().prop_map(Corruption::Insert),
        ]
    }

    /// Builds the corrupted stream; returns it, each node's start offset and whether the node's
    /// own bytes are intact, and a per-byte "dirty" mask.
    fn corrupt(
        nodes: &[RawNode],
        garbage: &[u8],
        hits: &std::collections::BTreeMap<usize, Corruption>,
    ) -> (Vec<u8>, Vec<(usize, bool)>, Vec<bool>) {
        let mut out = garbage.to_vec();
        let mut dirty = vec![true; garbage.len()];
        let mut layout = Vec::new();
        for (i, n) in nodes.iter().enumerate() {
            let mut b = n.bytes().to_vec();
            let mut intact = true;
            match hits.get(&i) {
                Some(Corruption::Flip(o, m)) => {
                    b[*o] ^= m;
                    intact = false;
                }
                Some(Corruption::Drop(o)) => {
                    b.remove(*o);
                    intact = false;
                }
                Some(Corruption::Insert(g)) => {
                    out.push(*g);
                    dirty.push(true);
                }
                None => {}
            }
            layout.push((out.len(), intact));
            dirty.extend(std::iter::repeat_n(!intact, b.len()));
            out.extend(b);
        }
        (out, layout, dirty)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn arbitrary_bytes_never_panic_the_assembler(
            bytes in prop::collection::vec(any::<u8>(), 0..4096),
            cuts in prop::collection::vec(0usize..4096, 0..8),
            yaw in -10.0f32..10.0,
        ) {
            let mut a = ScanAssembler::new(yaw);
            let mut cuts: Vec<usize> = cuts.into_iter().map(|c| c.min(bytes.len())).collect();
            cuts.sort_unstable();
            let mut prev = 0;
            let mut revs = Vec::new();
            for c in cuts.into_iter().chain([bytes.len()]) {
                revs.extend(a.push(&bytes[prev..c]));
                prev = c;
            }
            let st = a.stats();
            // Every byte is accounted for exactly once.
            prop_assert_eq!(
                st.nodes_ok * 5 + st.resync_bytes_dropped + a.pending_bytes() as u64,
                bytes.len() as u64
            );
            prop_assert_eq!(st.revolutions, revs.len() as u64);
            for r in &revs {
                prop_assert!(r.node_count() <= ScanAssembler::MAX_NODES_PER_REVOLUTION);
                for s in &r.samples {
                    prop_assert!((-PI32..PI32).contains(&s.angle_rad));
                    prop_assert!(s.range_m.is_finite() && s.range_m >= 0.0 && s.quality < 64);
                }
            }
        }

        #[test]
        fn clean_stream_any_chunking_matches_the_model(
            nodes in prop::collection::vec(raw_node(), 0..400),
            cuts in prop::collection::vec(0usize..2000, 0..10),
            yaw in -4.0f32..4.0,
        ) {
            let bytes = stream(&nodes);
            let mut cuts: Vec<usize> = cuts.into_iter().map(|c| c.min(bytes.len())).collect();
            cuts.sort_unstable();
            let mut a = ScanAssembler::new(yaw);
            let mut prev = 0;
            let mut revs = Vec::new();
            for c in cuts.into_iter().chain([bytes.len()]) {
                revs.extend(a.push(&bytes[prev..c]));
                prev = c;
            }
            prop_assert_eq!(revs, model_revolutions(&nodes, yaw));
            prop_assert_eq!(a.stats().resync_bytes_dropped, 0);
        }

        /// Guarantee for self-synchronising node streams (see `self_sync_node`) with leading
        /// garbage and single-byte corruptions (flip, loss, insertion) of distinct nodes:
        /// a misaligned window can only be accepted if it contains a dirty byte, so every
        /// intact node whose 4 preceding bytes are clean is decoded exactly, and every
        /// revolution whose nodes (and the next start node) are all such nodes is emitted
        /// exactly and in order (extra, spurious revolutions may appear around corruption).
        #[test]
        fn corrupted_self_sync_stream_keeps_untouched_revolutions(
            nodes in prop::collection::vec(self_sync_node(), 1..400),
            garbage in prop::collection::vec(any::<u8>(), 0..12),
            hits in prop::collection::btree_map(0usize..400, corruption(), 0..6),
        ) {
            let (bytes, layout, dirty) = corrupt(&nodes, &garbage, &hits);
            let decodable: Vec<bool> = layout
                .iter()
                .map(|&(s, intact)| intact && dirty[s.saturating_sub(4)..s].iter().all(|d| !d))
                .collect();
            // Revolutions of the model with the node range each one spans (start..=next start).
            let mut expected = Vec::new();
            let starts: Vec<usize> = (0..nodes.len()).filter(|&i| nodes[i].start).collect();
            let all = model_revolutions(&nodes, 0.0);
            for (rev, w) in all.iter().zip(starts.windows(2)) {
                if decodable[w[0]..=w[1]].iter().all(|&d| d) {
                    expected.push(rev.clone());
                }
            }
            let mut a = ScanAssembler::default();
            let revs = a.push(&bytes);
            prop_assert!(is_subsequence(&expected, &revs),
                "expected {} guaranteed revolutions in order, got {}", expected.len(), revs.len());
            if hits.is_empty() && garbage.is_empty() {
                prop_assert_eq!(&revs, &all);
            }
        }

        /// Without any structure in the data no resync guarantee exists (misaligned windows
        /// pass the check with probability ~1/4 each), but everything before the first
        /// corrupted byte is exact: revolutions completed before it are emitted unchanged.
        #[test]
        fn arbitrary_stream_is_exact_up_to_first_corruption(
            nodes in prop::collection::vec(raw_node(), 1..400),
            hits in prop::collection::btree_map(0usize..400, corruption(), 1..4),
        ) {
            let (bytes, layout, _) = corrupt(&nodes, &[], &hits);
            let first_hit = *hits.keys().next().unwrap();
            let clean_nodes = &nodes[..first_hit.min(nodes.len())];
            let expected = model_revolutions(clean_nodes, 0.0);
            let mut a = ScanAssembler::default();
            let revs = a.push(&bytes);
            prop_assert!(layout.len() == nodes.len());
            prop_assert!(revs.len() >= expected.len());
            prop_assert_eq!(&revs[..expected.len()], expected.as_slice());
        }

    }
}
