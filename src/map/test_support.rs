//! Helpers shared by the map modules' tests.

use super::*;
use proptest::prelude::*;
use std::path::PathBuf;

pub(crate) const SMALL: &str = "-1 -0.5 3 2 0.5\n1 2 3 \n-4 0 127 \n";

pub(crate) const NAV2_YAML: &str = "image: map.pgm\nmode: trinary\nresolution: 0.05\norigin: [-5, -5, 0]\n\
                             negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.25\n";

pub(crate) fn err_text(r: Result<OccupancyGrid, MapError>) -> String {
    match r {
        Ok(g) => panic!("expected an error, parsed {g:?}"),
        Err(e) => e.to_string(),
    }
}

pub(crate) fn grid_from(w: usize, h: usize, cells: &[i8]) -> OccupancyGrid {
    let mut g = OccupancyGrid::new(-5.0, -7.5, w, h, 0.05);
    g.cells = cells.to_vec();
    g
}

pub(crate) fn classes(g: &OccupancyGrid) -> Vec<CellClass> {
    g.cells.iter().map(|&v| CellClass::of(v)).collect()
}

/// A fresh empty directory under the system temp dir.
pub(crate) fn temp_dir(tag: &str) -> PathBuf {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static N: AtomicUsize = AtomicUsize::new(0);
    let dir = std::env::temp_dir().join(format!(
        "mapfmt-test-{}-{tag}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

pub(crate) fn arb_grid() -> impl Strategy<Value = OccupancyGrid> {
    (
        1usize..9,
        1usize..9,
        -99_999i32..99_999,
        -99_999i32..99_999,
        1u32..=1000,
    )
        .prop_flat_map(|(w, h, ox, oy, res)| {
            proptest::collection::vec(any::<i8>(), w * h).prop_map(move |cells| OccupancyGrid {
                // Values with at most 6 significant digits survive the %g header exactly.
                geometry: GridGeometry::new(
                    f64::from(ox) / 100.0,
                    f64::from(oy) / 100.0,
                    w,
                    h,
                    f64::from(res) / 1000.0,
                ),
                cells,
            })
        })
}
