//! A small open-addressing table of 3-D bin keys with a weight per bin, reused between calls
//! so that KLD bin counting and pose clustering allocate nothing once warm.

/// Marks an empty slot; no packed key has its top bit set.
const EMPTY: u64 = u64::MAX;
/// Bits per packed coordinate (three coordinates fit in 63 bits).
const COORD_BITS: u32 = 21;
const COORD_MASK: u64 = (1 << COORD_BITS) - 1;

/// Packs three bin coordinates into one key. Coordinates that differ by a multiple of 2^21
/// bins share a key (at 5 cm bins: 100 km apart), which only merges far-apart bins.
pub(crate) fn pack_bin(ix: i32, iy: i32, itheta: i32) -> u64 {
    ((ix as u32 as u64 & COORD_MASK) << (2 * COORD_BITS))
        | ((iy as u32 as u64 & COORD_MASK) << COORD_BITS)
        | (itheta as u32 as u64 & COORD_MASK)
}

/// Bin index of `value` for bins of `size`: `floor(value / size)`, saturated to `i32`
/// (NaN gives 0).
pub(crate) fn bin_of(value: f64, size: f64) -> i32 {
    (value / size).floor() as i32
}

/// Bins with their summed weight.
#[derive(Clone, Debug, Default)]
pub(crate) struct BinTable {
    keys: Vec<u64>,
    weights: Vec<f64>,
    mask: usize,
    occupied: usize,
}

impl BinTable {
    /// Empties the table and sizes it for up to `expected` distinct bins (load <= 1/2).
    pub(crate) fn reset(&mut self, expected: usize) {
        let slots = (expected.max(8).saturating_mul(2)).next_power_of_two();
        self.keys.clear();
        self.keys.resize(slots, EMPTY);
        self.weights.clear();
        self.weights.resize(slots, 0.0);
        self.mask = slots - 1;
        self.occupied = 0;
    }

    /// Number of distinct bins added since the last reset.
    pub(crate) fn len(&self) -> usize {
        self.occupied
    }

    /// Adds `weight` to the bin `key`; returns whether the bin is new. A full table (more
    /// keys than `reset` was told) ignores new keys rather than loop.
    pub(crate) fn add(&mut self, key: u64, weight: f64) -> bool {
        if self.keys.is_empty() {
            return false;
        }
        let mut slot = (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 32) as usize & self.mask;
        for _ in 0..self.keys.len() {
            let k = self.keys[slot];
            if k == key {
                self.weights[slot] += weight;
                return false;
            }
            if k == EMPTY {
                if self.occupied * 4 >= self.keys.len() * 3 {
                    return false;
                }
                self.keys[slot] = key;
                self.weights[slot] = weight;
                self.occupied += 1;
                return true;
            }
            slot = (slot + 1) & self.mask;
        }
        false
    }

    /// The key of the heaviest bin (the first in slot order on ties), if any.
    pub(crate) fn heaviest(&self) -> Option<u64> {
        let mut best: Option<(u64, f64)> = None;
        for (&k, &w) in self.keys.iter().zip(&self.weights) {
            if k != EMPTY && best.is_none_or(|(_, bw)| w > bw) {
                best = Some((k, w));
            }
        }
        best.map(|(k, _)| k)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_distinct_bins_and_sums_weights() {
        let mut t = BinTable::default();
        t.reset(4);
        assert!(t.add(pack_bin(1, 2, 3), 0.5));
        assert!(!t.add(pack_bin(1, 2, 3), 0.25));
        assert!(t.add(pack_bin(-1, 2, 3), 0.5));
        assert!(t.add(pack_bin(1, -2, 3), 0.1));
        assert_eq!(t.len(), 3);
        assert_eq!(t.heaviest(), Some(pack_bin(1, 2, 3)));
        t.reset(4);
        assert_eq!(t.len(), 0);
        assert_eq!(t.heaviest(), None);
    }

    #[test]
    fn a_full_table_ignores_new_keys() {
        let mut t = BinTable::default();
        t.reset(1);
        let added = (0..100).filter(|&i| t.add(pack_bin(i, 0, 0), 1.0)).count();
        assert!(added < 100 && added == t.len());
    }
}
