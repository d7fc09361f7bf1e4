//! The tag36h11 family's printed patterns, from the detector crate's code table (the real
//! 587 codes of the AprilTag library, not typed here).

use std::sync::LazyLock;

/// Modules across a tag36h11 tag: a white ring, a black ring, then 6 x 6 data bits.
pub const TAG36H11_MODULES: usize = 10;
/// Modules across the black square (the AprilTag library's `tagsize` spans these).
pub const TAG36H11_BLACK_MODULES: usize = 8;
/// Number of tags in the family.
pub const TAG36H11_COUNT: u32 = 587;

/// The family's data bits: each bit's module (x right, y down, counted from the black
/// square's top-left module) and the codes, most significant bit first.
struct Family {
    bit_x: Vec<i8>,
    bit_y: Vec<i8>,
    codes: Vec<usize>,
}

static TAG36H11: LazyLock<Option<Family>> = LazyLock::new(|| {
    let family = kornia_apriltag::family::TagFamily::tag36_h11().ok()?;
    Some(Family {
        bit_x: family.bit_x,
        bit_y: family.bit_y,
        codes: family.code_data,
    })
});

/// A tag's printed pattern: `white[row][column]`, row 0 at the top as printed, over the
/// whole 10 x 10 modules (the outer white ring included).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TagPattern {
    /// True where the module is white.
    pub white: [[bool; TAG36H11_MODULES]; TAG36H11_MODULES],
}

/// The printed pattern of tag36h11 tag `id`, as the AprilTag library's `apriltag_to_image`
/// draws it; None for an id outside the family.
pub fn tag36h11_pattern(id: u32) -> Option<TagPattern> {
    let family = TAG36H11.as_ref()?;
    let code = *family.codes.get(usize::try_from(id).ok()?)? as u64;
    let n = TAG36H11_MODULES;
    let mut white = [[false; TAG36H11_MODULES]; TAG36H11_MODULES];
    for (row, line) in white.iter_mut().enumerate() {
        for (column, module) in line.iter_mut().enumerate() {
            *module = row == 0 || column == 0 || row == n - 1 || column == n - 1;
        }
    }
    let nbits = family.bit_x.len();
    // The black square starts one module in (the white ring).
    let border_start = (TAG36H11_MODULES - TAG36H11_BLACK_MODULES) / 2;
    for (i, (&x, &y)) in family.bit_x.iter().zip(&family.bit_y).enumerate() {
        if code >> (nbits - 1 - i) & 1 == 1 {
            let row = usize::try_from(y).ok()? + border_start;
            let column = usize::try_from(x).ok()? + border_start;
            *white.get_mut(row)?.get_mut(column)? = true;
        }
    }
    Some(TagPattern { white })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_id_has_a_pattern_with_its_rings_and_ids_beyond_have_none() {
        for id in 0..TAG36H11_COUNT {
            let pattern = tag36h11_pattern(id).expect("in the family");
            for i in 0..10 {
                assert!(pattern.white[0][i] && pattern.white[9][i], "white ring");
                assert!(pattern.white[i][0] && pattern.white[i][9], "white ring");
            }
            for i in 1..9 {
                assert!(!pattern.white[1][i] && !pattern.white[8][i], "black ring");
                assert!(!pattern.white[i][1] && !pattern.white[i][8], "black ring");
            }
        }
        assert!(tag36h11_pattern(TAG36H11_COUNT).is_none());
        assert!(tag36h11_pattern(u32::MAX).is_none());
    }

    #[test]
    fn tag_0_is_the_librarys_first_code() {
        // tag36h11 code 0 is 0xd7e00984b (the AprilTag library's tag36h11.c): its most
        // significant of 36 bits is bit_x[0] = 1, bit_y[0] = 1, the top-left data module.
        let pattern = tag36h11_pattern(0).expect("id 0");
        let code: u64 = 0xd_7e00_984b;
        assert_eq!(pattern.white[2][2], code >> 35 & 1 == 1);
        let data_white = (2..8)
            .flat_map(|r| (2..8).map(move |c| (r, c)))
            .filter(|&(r, c)| pattern.white[r][c])
            .count();
        assert_eq!(data_white as u32, code.count_ones());
    }

    #[test]
    fn patterns_differ_between_ids() {
        let a = tag36h11_pattern(3).expect("3");
        let b = tag36h11_pattern(4).expect("4");
        assert_ne!(a, b);
    }
}
