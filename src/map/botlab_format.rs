//! botlab `.map` text files (`OccupancyGrid::saveToFile` / `loadFromFile` of the reference C++ code).
//!
//! See `shared/specs/botlab-files.md` section 1. Header `origin_x origin_y width height
//! meters_per_cell`, then `height` lines of `width` integers. The first data line is grid row
//! `y = 0`, the **bottom** row (smallest global y).

use super::error::{MapError, check_geometry, format_error, numbered_lines, parse_finite};
use super::geometry::GridGeometry;
use super::grid::Grid;
use super::occupancy_grid::{LOG_ODDS_UNKNOWN, OccupancyGrid};
use std::fmt::Write as _;

fn parse_dimension(token: &str, what: &str) -> Result<usize, String> {
    match token.parse::<i128>() {
        Ok(v) if v > 0 => usize::try_from(v).map_err(|_| format!("{what} {token} is too large")),
        Ok(_) => Err(format!("{what} must be > 0, found {token}")),
        Err(_) => Err(format!("{what} '{token}' is not an integer")),
    }
}

/// Problem with one data row of a `.map` file.
enum RowError<'a> {
    /// The row has this many cells (not `width`).
    Count(usize),
    /// Cell `x` is not an integer.
    NotInteger(usize, &'a str),
    /// Cell `x` is an integer outside -128..=127.
    Range(usize, &'a str),
}

/// Parses one cell token as i8. `Err(true)` = integer out of range, `Err(false)` = not an integer.
fn parse_cell(token: &[u8]) -> Result<i8, bool> {
    let (negative, digits) = match token {
        [b'-', rest @ ..] => (true, rest),
        [b'+', rest @ ..] => (false, rest),
        _ => (false, token),
    };
    if digits.is_empty() || !digits.iter().all(u8::is_ascii_digit) {
        return Err(false);
    }
    let mut value: i32 = 0;
    for &d in digits {
        value = value * 10 + i32::from(d - b'0');
        if value > 1000 {
            return Err(true);
        }
    }
    let value = if negative { -value } else { value };
    i8::try_from(value).map_err(|_| true)
}

/// Appends the cells of one row to `out`; on success exactly `width` cells were appended.
fn parse_row<'a>(line: &'a str, width: usize, out: &mut Vec<i8>) -> Result<(), RowError<'a>> {
    let mut count = 0usize;
    for token in line.split([' ', '\t']).filter(|t| !t.is_empty()) {
        match parse_cell(token.as_bytes()) {
            Ok(v) => {
                if count < width {
                    out.push(v);
                }
            }
            Err(true) => return Err(RowError::Range(count, token)),
            Err(false) => return Err(RowError::NotInteger(count, token)),
        }
        count += 1;
    }
    if count == width {
        Ok(())
    } else {
        Err(RowError::Count(count))
    }
}

/// Parses a botlab `.map` file. `source_name` is used in error messages.
///
/// Accepted: the reference layout (header line, then one line per row, each value followed by a
/// space), with or without the trailing spaces, CRLF line ends, a missing final newline, a UTF-8 BOM,
/// tabs as separators and blank lines after the last row. Rejected (with file:line): a header without
/// exactly 5 fields, non-positive or absurd sizes, non-finite numbers, rows of the wrong length, values
/// outside -128..=127, too few rows and anything else after the last row.
pub fn parse_map(text: &str, source_name: &str) -> Result<OccupancyGrid, MapError> {
    let file = source_name;
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = numbered_lines(text).peekable();

    let header = match lines.next() {
        Some((_, l)) if !l.trim().is_empty() => l,
        _ => {
            return Err(format_error(
                file,
                Some(1),
                "missing header: expected 'origin_x origin_y width height meters_per_cell' on the first line",
            ));
        }
    };
    let fields: Vec<&str> = header.split_ascii_whitespace().collect();
    let [ox, oy, w, h, res] = fields.as_slice() else {
        return Err(format_error(
            file,
            Some(1),
            format!(
                "header needs 5 fields (origin_x origin_y width height meters_per_cell), found {}",
                fields.len()
            ),
        ));
    };
    let header_err = |m: String| format_error(file, Some(1), m);
    let origin_x = parse_finite(ox, "origin_x").map_err(header_err)?;
    let origin_y = parse_finite(oy, "origin_y").map_err(header_err)?;
    let width = parse_dimension(w, "width").map_err(header_err)?;
    let height = parse_dimension(h, "height").map_err(header_err)?;
    let resolution = match res.parse::<f64>() {
        Ok(r) => r,
        Err(_) => {
            return Err(header_err(format!(
                "meters_per_cell '{res}' is not a number"
            )));
        }
    };
    let n = check_geometry(
        file,
        Some(1),
        width,
        height,
        resolution,
        (origin_x, origin_y),
    )?;

    // Each cell takes at least 2 bytes of text, so a short file cannot make us allocate a huge grid.
    let mut cells = Vec::with_capacity(n.min(text.len() / 2 + 1));
    let shape = format!("expected {height} rows of {width} cells");
    for y in 0..height {
        let (line_no, line) = match lines.next() {
            // The empty piece after the final newline is the end of the file, not an empty row.
            Some((line_no, "")) if lines.peek().is_none() => {
                return Err(format_error(
                    file,
                    Some(line_no),
                    format!("{shape}, file ends after {y} rows"),
                ));
            }
            Some(item) => item,
            None => {
                // Only reachable when the last row had no newline: the file ends right there.
                return Err(format_error(
                    file,
                    Some(y + 2),
                    format!("{shape}, file ends after {y} rows"),
                ));
            }
        };
        if let Err(e) = parse_row(line, width, &mut cells) {
            let message = match e {
                RowError::Count(c) => format!("{shape}, row y={y} has {c}"),
                RowError::NotInteger(x, t) => {
                    format!("cell '{t}' (x={x}, y={y}) is not an integer")
                }
                RowError::Range(x, t) => {
                    format!("cell value {t} (x={x}, y={y}) outside -128..=127")
                }
            };
            return Err(format_error(file, Some(line_no), message));
        }
    }
    if let Some((line_no, _)) = lines.find(|(_, l)| !l.trim().is_empty()) {
        return Err(format_error(
            file,
            Some(line_no),
            format!("unexpected data after the last row ({shape})"),
        ));
    }
    Ok(Grid {
        geometry: GridGeometry::new(origin_x, origin_y, width, height, resolution),
        cells,
    })
}

/// Formats a float like a C++ `std::ostream` with default flags (`%g`, precision 6):
/// `-5`, `-7.5`, `0.05`, `1e-05`, `1.23457e+08`.
pub fn format_cpp_default(v: f64) -> String {
    if v.is_nan() {
        return if v.is_sign_negative() { "-nan" } else { "nan" }.to_string();
    }
    if v.is_infinite() {
        return if v < 0.0 { "-inf" } else { "inf" }.to_string();
    }
    if v == 0.0 {
        return if v.is_sign_negative() { "-0" } else { "0" }.to_string();
    }
    fn strip_zeros(s: &str) -> &str {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.')
        } else {
            s
        }
    }
    // The exponent after rounding to 6 significant digits decides the style, as in C's %g.
    let sci = format!("{v:.5e}");
    let (mantissa, exp) = sci.split_once('e').unwrap_or((sci.as_str(), "0"));
    let exp: i32 = exp.parse().unwrap_or(0);
    if (-4..6).contains(&exp) {
        let fixed = format!("{:.*}", (5 - exp) as usize, v);
        strip_zeros(&fixed).to_string()
    } else {
        let sign = if exp < 0 { '-' } else { '+' };
        format!("{}e{sign}{:02}", strip_zeros(mantissa), exp.unsigned_abs())
    }
}

fn push_i8(out: &mut String, v: i8) {
    let mut buf = [0u8; 4];
    let mut n = i32::from(v).unsigned_abs();
    let mut i = buf.len();
    loop {
        i -= 1;
        buf[i] = b'0' + (n % 10) as u8;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    if v < 0 {
        out.push('-');
    }
    for &b in &buf[i..] {
        out.push(char::from(b));
    }
}

/// Writes a grid in the botlab `.map` format, byte-identical to the reference writer: header floats in
/// C++ default stream style (`-5 -5 200 200 0.05`, no trailing space), then one line per row from y = 0
/// (bottom) up, each value followed by a space.
///
/// Header floats keep 6 significant digits (as the reference does), so an origin or resolution with more
/// digits does not survive a round trip exactly.
pub fn write_map(grid: &OccupancyGrid) -> String {
    let mut s =
        String::with_capacity(64 + grid.width.saturating_mul(grid.height).saturating_mul(5));
    // Writing to a String cannot fail.
    let _ = writeln!(
        s,
        "{} {} {} {} {}",
        format_cpp_default(grid.origin_x_m),
        format_cpp_default(grid.origin_y_m),
        grid.width,
        grid.height,
        format_cpp_default(grid.resolution_m)
    );
    for y in 0..grid.height {
        for x in 0..grid.width {
            let v = grid
                .cells
                .get(grid.index(x, y))
                .copied()
                .unwrap_or(LOG_ODDS_UNKNOWN);
            push_i8(&mut s, v);
            s.push(' ');
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::test_support::*;
    use crate::map::*;
    use proptest::prelude::*;
    #[allow(unused_imports)]
    use std::path::{Path, PathBuf};
    // --- .map writing --------------------------------------------------------------------------

    #[test]
    fn cpp_default_float_format() {
        let cases: [(f64, &str); 18] = [
            (-5.0, "-5"),
            (-7.5, "-7.5"),
            (0.05, "0.05"),
            (0.0, "0"),
            (-0.0, "-0"),
            (1.0, "1"),
            (0.1 + 0.2, "0.3"),
            (1.0 / 3.0, "0.333333"),
            (0.0001, "0.0001"),
            (0.00001, "1e-05"),
            (2.5e-5, "2.5e-05"),
            (100000.0, "100000"),
            (999999.0, "999999"),
            (1000000.0, "1e+06"),
            (999999.5, "1e+06"),
            (123456789.0, "1.23457e+08"),
            (-7.123456789, "-7.12346"),
            (9.999995, "10"),
        ];
        for (v, want) in cases {
            assert_eq!(format_cpp_default(v), want, "formatting {v:e}");
        }
        // More cases checked against glibc printf("%g").
        for (v, want) in [
            (12345.65, "12345.6"),
            (0.000123456789, "0.000123457"),
            (-4.951, "-4.951"),
            (1234567.0, "1.23457e+06"),
            (0.15, "0.15"),
        ] {
            assert_eq!(format_cpp_default(v), want, "formatting {v:e}");
        }
        assert_eq!(format_cpp_default(1e100), "1e+100");
        assert_eq!(format_cpp_default(f64::INFINITY), "inf");
    }

    #[test]
    fn write_map_matches_reference_bytes() {
        let mut g = OccupancyGrid::new(-7.5, -5.0, 4, 3, 0.05);
        g.cells = vec![0, -128, 127, -1, 5, 0, 0, 0, -127, 12, 100, -99];
        let want = "-7.5 -5 4 3 0.05\n0 -128 127 -1 \n5 0 0 0 \n-127 12 100 -99 \n";
        assert_eq!(write_map(&g), want);
        assert_eq!(parse_map(want, "ref.map").unwrap(), g);
    }

    #[test]
    fn round_trip_small() {
        let g = parse_map(SMALL, "small.map").unwrap();
        assert_eq!(write_map(&g), SMALL);
        assert_eq!(parse_map(&write_map(&g), "again.map").unwrap(), g);
    }

    // --- .map reading: tolerance ---------------------------------------------------------------

    #[test]
    fn tolerant_whitespace_variants() {
        let want = parse_map(SMALL, "a.map").unwrap();
        for text in [
            "-1 -0.5 3 2 0.5\n1 2 3\n-4 0 127", // no trailing spaces, no final newline
            "-1 -0.5 3 2 0.5\r\n1 2 3 \r\n-4 0 127 \r\n", // CRLF
            "\u{feff}-1 -0.5 3 2 0.5\n1 2 3 \n-4 0 127 \n", // BOM
            "-1  -0.5\t3 2 0.5 \n 1\t2  3 \n-4 0 +127 \n\n  \n", // tabs, doubles, blank tail
            "-1 -0.5 3 2 5e-1\n1 2 3 \n-4 0 127 ", // exponent float, no newline
        ] {
            assert_eq!(parse_map(text, "t.map").unwrap(), want, "text {text:?}");
        }
    }

    #[test]
    fn large_map_parses_fast() {
        let mut g = OccupancyGrid::new(-7.5, -7.5, 300, 300, 0.05);
        for (i, c) in g.cells.iter_mut().enumerate() {
            *c = ((i * 37) % 256) as u8 as i8;
        }
        let text = write_map(&g);
        let t = std::time::Instant::now();
        let back = parse_map(&text, "big.map").unwrap();
        let elapsed = t.elapsed();
        assert_eq!(back, g);
        // Generous bound (debug build, shared CI machine); release is ~1 ms.
        assert!(elapsed.as_millis() < 500, "parse took {elapsed:?}");
    }

    // --- .map reading: errors ------------------------------------------------------------------

    #[test]
    fn header_errors_name_file_and_line() {
        let cases: [(&str, &str); 14] = [
            ("", "maps/x.map:1: missing header"),
            ("\n1 2\n", "maps/x.map:1: missing header"),
            (
                "1 2 3\n",
                "maps/x.map:1: header needs 5 fields (origin_x origin_y width height meters_per_cell), found 3",
            ),
            ("0 0 1 1 0.05 7\n0 \n", "found 6"),
            (
                "a 0 1 1 0.05\n0\n",
                "maps/x.map:1: origin_x 'a' is not a number",
            ),
            (
                "0 nan 1 1 0.05\n0\n",
                "maps/x.map:1: origin_y must be finite, found 'nan'",
            ),
            ("0 0 0 1 0.05\n", "maps/x.map:1: width must be > 0, found 0"),
            (
                "0 0 2 -3 0.05\n",
                "maps/x.map:1: height must be > 0, found -3",
            ),
            (
                "0 0 2.5 3 0.05\n",
                "maps/x.map:1: width '2.5' is not an integer",
            ),
            (
                "0 0 2 3 0\n",
                "maps/x.map:1: resolution must be a finite number > 0, found 0",
            ),
            (
                "0 0 2 3 -0.05\n",
                "resolution must be a finite number > 0, found -0.05",
            ),
            (
                "0 0 2 3 inf\n",
                "resolution must be a finite number > 0, found inf",
            ),
            (
                "0 0 100000 100000 0.05\n",
                "maps/x.map:1: grid of 100000 x 100000 cells exceeds the limit of 100000000 cells",
            ),
            ("0 0 2 3 1e308\n", "maps/x.map:1: grid extent is not finite"),
        ];
        for (text, want) in cases {
            let got = err_text(parse_map(text, "maps/x.map"));
            assert!(
                got.contains(want),
                "for {text:?}: got {got:?}, want {want:?}"
            );
            assert!(got.starts_with("maps/x.map:1: "), "{got}");
        }
        let huge = "0 0 99999999999999999999999 99999999999999999999 1\n";
        assert!(err_text(parse_map(huge, "h.map")).starts_with("h.map:1: "));
    }

    #[test]
    fn row_errors_name_file_and_line() {
        let head = "0 0 3 3 0.05\n";
        let cases: [(&str, &str); 9] = [
            (
                "1 2 3 \n1 2 \n1 2 3 \n",
                "maps/x.map:3: expected 3 rows of 3 cells, row y=1 has 2",
            ),
            (
                "1 2 3 4 \n1 2 3 \n1 2 3 \n",
                "maps/x.map:2: expected 3 rows of 3 cells, row y=0 has 4",
            ),
            (
                "1 2 3 \n\n1 2 3 \n1 2 3 \n",
                "maps/x.map:3: expected 3 rows of 3 cells, row y=1 has 0",
            ),
            (
                "1 2 3 \n1 2 300 \n1 2 3 \n",
                "maps/x.map:3: cell value 300 (x=2, y=1) outside -128..=127",
            ),
            (
                "1 2 3 \n1 2 3 \n-129 2 3 \n",
                "maps/x.map:4: cell value -129 (x=0, y=2) outside -128..=127",
            ),
            (
                "1 2 3 \n1 99999999999999999999 3 \n",
                "maps/x.map:3: cell value 99999999999999999999 (x=1, y=1) outside",
            ),
            (
                "1 x 3 \n1 2 3 \n1 2 3 \n",
                "maps/x.map:2: cell 'x' (x=1, y=0) is not an integer",
            ),
            (
                "1 2 3 \n1 2 3 \n",
                "maps/x.map:4: expected 3 rows of 3 cells, file ends after 2 rows",
            ),
            (
                "1 2 3 \n1 2 3 \n1 2 3 \n0\n",
                "maps/x.map:5: unexpected data after the last row (expected 3 rows of 3 cells)",
            ),
        ];
        for (rows, want) in cases {
            let got = err_text(parse_map(&format!("{head}{rows}"), "maps/x.map"));
            assert!(
                got.contains(want),
                "for {rows:?}: got {got:?}, want {want:?}"
            );
        }
        // Truncated without a final newline.
        let got = err_text(parse_map("0 0 3 3 0.05\n1 2 3 \n1 2 3", "t.map"));
        assert_eq!(
            got,
            "t.map:4: expected 3 rows of 3 cells, file ends after 2 rows"
        );
        // Only a header.
        let got = err_text(parse_map("0 0 3 3 0.05", "t.map"));
        assert_eq!(
            got,
            "t.map:2: expected 3 rows of 3 cells, file ends after 0 rows"
        );
        // Line numbers count CRLF lines the same way.
        let got = err_text(parse_map("0 0 2 2 1\r\n1 2\r\n1 2 3\r\n", "c.map"));
        assert_eq!(got, "c.map:3: expected 2 rows of 2 cells, row y=1 has 3");
        // Data after blank lines past the end.
        let got = err_text(parse_map("0 0 1 1 1\n0\n\n\nx\n", "g.map"));
        assert!(got.starts_with("g.map:5: unexpected data"), "{got}");
        let e = parse_map("0 0 1 1 1\n0 0\n", "g.map").unwrap_err();
        assert_eq!(e.line(), Some(2));
    }

    /// Every `.map` shipped in the repository (`maps/`, `tests/data/`), or under
    /// `$BOTLAB_SHARED_DATA` when set, parses and is rewritten byte-identically.
    #[test]
    fn shared_data_maps_parse_and_rewrite_identically() {
        let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
        let roots: Vec<PathBuf> = match std::env::var_os("BOTLAB_SHARED_DATA") {
            Some(root) => vec![PathBuf::from(root)],
            None => vec![manifest.join("maps"), manifest.join("tests/data")],
        };
        fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
            let Ok(entries) = std::fs::read_dir(dir) else {
                return;
            };
            for entry in entries.flatten() {
                let p = entry.path();
                if p.is_dir() {
                    walk(&p, out);
                } else if p.extension().is_some_and(|e| e == "map") {
                    out.push(p);
                }
            }
        }
        let mut maps = Vec::new();
        for root in &roots {
            walk(root, &mut maps);
        }
        assert!(
            maps.len() >= 10,
            "expected the shipped maps, found {}",
            maps.len()
        );
        for path in &maps {
            let text = std::fs::read_to_string(path).unwrap();
            let g = load_map_file(path).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(g.cells.len(), g.width * g.height);
            assert!(g.resolution_m > 0.0);
            let written = write_map(&g);
            if written != text {
                // The shipped astar/wide.map has one row (line 152) ending in two spaces, which
                // no writer reproduces; anything beyond trailing whitespace is a real difference.
                let (a, b): (Vec<&str>, Vec<&str>) =
                    (written.lines().collect(), text.lines().collect());
                assert_eq!(a.len(), b.len(), "{}: line count differs", path.display());
                for (i, (w, t)) in a.iter().zip(&b).enumerate() {
                    if w != t {
                        assert_eq!(w.trim_end(), t.trim_end(), "{}:{}", path.display(), i + 1);
                        eprintln!(
                            "{}:{}: differs only in trailing whitespace",
                            path.display(),
                            i + 1
                        );
                    }
                }
            }
        }
        eprintln!("checked {} shipped maps", maps.len());
    }

    /// Text that looks like a .map file: a plausible header then digits, signs and whitespace.
    fn near_map() -> impl Strategy<Value = String> {
        (
            "-?[0-9]{1,3}(\\.[0-9]{1,2})? -?[0-9]{1,2} -?[0-9]{1,2} -?[0-9]{1,2} [0-9.e-]{1,5}",
            "[0-9 \\-+\n\r\tx]{0,200}",
        )
            .prop_map(|(h, b)| format!("{h}\n{b}"))
    }

    proptest! {
        #[test]
        fn parse_map_never_panics(s in any::<String>()) {
            let _ = parse_map(&s, "p.map");
        }

        #[test]
        fn parse_map_near_valid_never_panics(s in near_map()) {
            if let Err(e) = parse_map(&s, "p.map") {
                prop_assert!(e.to_string().starts_with("p.map:"));
            }
        }
        #[test]
        fn map_text_round_trip(g in arb_grid()) {
            let text = write_map(&g);
            prop_assert_eq!(parse_map(&text, "rt.map").unwrap(), g);
        }
    }
}
