//! The relation metric of Kümmerle et al., "On measuring the accuracy of SLAM algorithms"
//! (Autonomous Robots 27(4), 2009): a SLAM trajectory judged by the relative motions between
//! pairs of its poses against reference motions obtained by hand.
//!
//! A `.relations` file has one relation a line, `t1 t2 x y z roll pitch yaw`: the timestamps
//! of two scans of the log, and the reference motion from the pose at t1 to the pose at t2
//! in the frame of the pose at t1 (z, roll and pitch are 0 in 2-D and not used). For each
//! relation whose two timestamps are both, exactly, the log timestamp of a scan of the run,
//! δ = x(t1)⁻¹ ⊕ x(t2); the translational error is |δ.xy − δ*.xy| and the rotational error
//! |wrap(δ.yaw − δ*.yaw)|. Reported: mean ± standard deviation (sample, n − 1), the squared
//! forms (mean ± std of the squared errors), median and worst; over all relations and split
//! into local (|t2 − t1| < [`LOCAL_SPAN_S`]) and loop relations; and how many relations
//! matched no scan.

use crate::geometry::{Pose2, wrap_angle};
use serde::Serialize;
use std::collections::HashMap;

/// Relations whose scans are less than this far apart in time are local; the others close
/// loops (or span long stretches), s.
pub const LOCAL_SPAN_S: f64 = 10.0;

/// One reference relation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Relation {
    /// The line of the file it was read from (from 1).
    pub line: usize,
    /// The first scan's log timestamp.
    pub t1: f64,
    /// The second scan's log timestamp.
    pub t2: f64,
    /// The reference motion from the pose at t1 to the pose at t2, in t1's frame.
    pub motion: Pose2,
}

/// Read a `.relations` file's text (`file` names it in errors, with the line). Blank lines
/// and `#` comments are skipped.
pub fn parse_relations(text: &str, file: &str) -> Result<Vec<Relation>, String> {
    let mut relations = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let number = i + 1;
        let content = line.trim();
        if content.is_empty() || content.starts_with('#') {
            continue;
        }
        let words: Vec<&str> = content.split_whitespace().collect();
        if words.len() != 8 {
            return Err(format!(
                "{file}:{number}: {} fields, a relation has 8 (t1 t2 x y z roll pitch yaw)",
                words.len()
            ));
        }
        let mut v = [0.0f64; 8];
        for (k, (word, value)) in words.iter().zip(v.iter_mut()).enumerate() {
            *value = word
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| {
                    format!(
                        "{file}:{number}: field {} `{word}` is not a finite number",
                        k + 1
                    )
                })?;
        }
        relations.push(Relation {
            line: number,
            t1: v[0],
            t2: v[1],
            motion: Pose2::new(v[2], v[3], v[7]),
        });
    }
    Ok(relations)
}

/// The header line of `scan_poses.csv`.
pub const SCAN_POSES_HEADER: &str = "log_timestamp_s,x_m,y_m,theta_rad";

/// `scan_poses.csv` as text: the header, then one row a scan (its log timestamp, written so
/// that it reads back to the same number, and the estimated pose at the scan).
pub fn scan_poses_csv(poses: &[(f64, Pose2)]) -> String {
    let mut text = String::with_capacity(poses.len() * 48 + 40);
    text.push_str(SCAN_POSES_HEADER);
    text.push('\n');
    for (t, p) in poses {
        // `{}` of an f64 is the shortest text that parses back to the same value.
        text.push_str(&format!("{t},{},{},{}\n", p.x_m, p.y_m, p.theta_rad));
    }
    text
}

/// Read `scan_poses.csv` (`file` names it in errors, with the line).
pub fn parse_scan_poses(text: &str, file: &str) -> Result<Vec<(f64, Pose2)>, String> {
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, header)) if header.trim() == SCAN_POSES_HEADER => {}
        Some((_, header)) => {
            return Err(format!(
                "{file}:1: header `{header}`, expected `{SCAN_POSES_HEADER}`"
            ));
        }
        None => return Err(format!("{file}: empty (no header)")),
    }
    let mut poses = Vec::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let parsed: Option<Vec<f64>> = fields
            .iter()
            .map(|f| f.parse::<f64>().ok().filter(|v| v.is_finite()))
            .collect();
        match parsed.as_deref() {
            Some(&[t, x, y, theta]) => poses.push((t, Pose2::new(x, y, theta))),
            _ => {
                return Err(format!(
                    "{file}:{}: `{line}` is not four finite numbers",
                    i + 1
                ));
            }
        }
    }
    Ok(poses)
}

/// Mean, standard deviation, median and worst of some errors.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ErrorStats {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (n - 1).
    pub std: f64,
    /// Median.
    pub median: f64,
    /// Largest.
    pub worst: f64,
}

/// Mean and standard deviation of squared errors.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct SquaredStats {
    /// Mean of the squares.
    pub mean: f64,
    /// Sample standard deviation of the squares (n - 1).
    pub std: f64,
}

impl ErrorStats {
    /// Of `errors` (all zero when empty).
    pub fn of(errors: &[f64]) -> Self {
        if errors.is_empty() {
            return Self::default();
        }
        let (mean, std) = mean_std(errors);
        let mut sorted = errors.to_vec();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        let median = if n % 2 == 1 {
            sorted[n / 2]
        } else {
            0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
        };
        Self {
            mean,
            std,
            median,
            worst: sorted[n - 1],
        }
    }
}

impl SquaredStats {
    /// Of the squares of `errors` (zero when empty).
    pub fn of(errors: &[f64]) -> Self {
        if errors.is_empty() {
            return Self::default();
        }
        let squares: Vec<f64> = errors.iter().map(|e| e * e).collect();
        let (mean, std) = mean_std(&squares);
        Self { mean, std }
    }
}

/// Mean and sample standard deviation (n - 1; 0 for one value).
fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let squares = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>();
    let variance = if values.len() > 1 {
        squares / (n - 1.0)
    } else {
        0.0
    };
    (mean, variance.sqrt())
}

/// The metric over one set of matched relations.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RelationErrors {
    /// Relations in the set.
    pub count: usize,
    /// Translational error |δ.xy − δ*.xy|, m.
    pub translational_m: ErrorStats,
    /// Its squared form, m².
    pub translational_squared_m2: SquaredStats,
    /// Rotational error |wrap(δ.yaw − δ*.yaw)|, degrees.
    pub rotational_deg: ErrorStats,
    /// Its squared form, deg².
    pub rotational_squared_deg2: SquaredStats,
    /// The relation of the worst translational error: its (t1, t2).
    pub worst_translational_relation: Option<[f64; 2]>,
}

impl RelationErrors {
    fn of(errors: &[RelationError]) -> Self {
        let translational: Vec<f64> = errors.iter().map(|e| e.translational_m).collect();
        let rotational: Vec<f64> = errors.iter().map(|e| e.rotational_deg).collect();
        let worst = errors
            .iter()
            .max_by(|a, b| a.translational_m.total_cmp(&b.translational_m))
            .map(|e| [e.relation.t1, e.relation.t2]);
        Self {
            count: errors.len(),
            translational_m: ErrorStats::of(&translational),
            translational_squared_m2: SquaredStats::of(&translational),
            rotational_deg: ErrorStats::of(&rotational),
            rotational_squared_deg2: SquaredStats::of(&rotational),
            worst_translational_relation: worst,
        }
    }
}

/// `relations.json`: the metric of one run against one relations file.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RelationsReport {
    /// Relations in the file.
    pub relations: usize,
    /// Relations whose two timestamps are both a scan's.
    pub matched: usize,
    /// Relations with a timestamp that is no scan's (not counted in the errors).
    pub unmatched: usize,
    /// Scans in the run (distinct log timestamps).
    pub scans: usize,
    /// Over every matched relation.
    pub all: RelationErrors,
    /// The matched relations less than [`LOCAL_SPAN_S`] apart.
    pub local: RelationErrors,
    /// The other matched relations (loops).
    pub loops: RelationErrors,
    /// The local/loop split, s.
    pub local_span_s: f64,
}

/// The headline `summary.json` carries.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RelationsHeadline {
    /// The relations file.
    pub file: String,
    /// Matched relations.
    pub matched: usize,
    /// Unmatched relations.
    pub unmatched: usize,
    /// Mean translational error over all matched relations, m.
    pub translational_mean_m: f64,
    /// Its standard deviation, m.
    pub translational_std_m: f64,
    /// Mean rotational error, degrees.
    pub rotational_mean_deg: f64,
    /// Its standard deviation, degrees.
    pub rotational_std_deg: f64,
    /// Mean translational error of the local relations, m.
    pub local_translational_mean_m: f64,
    /// Mean translational error of the loop relations, m.
    pub loop_translational_mean_m: f64,
}

impl RelationsReport {
    /// The headline of this report, for `file`.
    pub fn headline(&self, file: &str) -> RelationsHeadline {
        RelationsHeadline {
            file: file.to_string(),
            matched: self.matched,
            unmatched: self.unmatched,
            translational_mean_m: self.all.translational_m.mean,
            translational_std_m: self.all.translational_m.std,
            rotational_mean_deg: self.all.rotational_deg.mean,
            rotational_std_deg: self.all.rotational_deg.std,
            local_translational_mean_m: self.local.translational_m.mean,
            loop_translational_mean_m: self.loops.translational_m.mean,
        }
    }

    /// One line for the log.
    pub fn describe(&self) -> String {
        let part = |name: &str, e: &RelationErrors| {
            format!(
                "{name} {}: {:.3} ± {:.3} m, {:.2} ± {:.2}°",
                e.count,
                e.translational_m.mean,
                e.translational_m.std,
                e.rotational_deg.mean,
                e.rotational_deg.std
            )
        };
        format!(
            "relations: {} of {} matched ({} unmatched); {}; {}; {}",
            self.matched,
            self.relations,
            self.unmatched,
            part("all", &self.all),
            part("local", &self.local),
            part("loops", &self.loops)
        )
    }
}

/// One matched relation's errors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelationError {
    /// The relation.
    pub relation: Relation,
    /// |δ.xy − δ*.xy|, m.
    pub translational_m: f64,
    /// |wrap(δ.yaw − δ*.yaw)|, degrees.
    pub rotational_deg: f64,
}

/// The error of the estimated motion `estimated` (δ) against `relation`'s reference (δ*).
pub fn relation_error(relation: &Relation, estimated: &Pose2) -> RelationError {
    let r = &relation.motion;
    RelationError {
        relation: *relation,
        translational_m: (estimated.x_m - r.x_m).hypot(estimated.y_m - r.y_m),
        rotational_deg: wrap_angle(estimated.theta_rad - r.theta_rad)
            .abs()
            .to_degrees(),
    }
}

/// The metric of the trajectory `poses` (each scan's log timestamp and estimated pose)
/// against `relations`. A timestamp matches a scan only exactly; where two scans share a
/// timestamp, the first is taken.
pub fn evaluate(relations: &[Relation], poses: &[(f64, Pose2)]) -> RelationsReport {
    let mut by_stamp: HashMap<u64, Pose2> = HashMap::with_capacity(poses.len());
    for (t, pose) in poses {
        // Bits, not values: matching is exact, and -0.0 equals 0.0 as a log's text does not.
        by_stamp.entry(t.to_bits()).or_insert(*pose);
    }
    let mut local = Vec::new();
    let mut loops = Vec::new();
    let mut unmatched = 0;
    for relation in relations {
        let (Some(a), Some(b)) = (
            by_stamp.get(&relation.t1.to_bits()),
            by_stamp.get(&relation.t2.to_bits()),
        ) else {
            unmatched += 1;
            continue;
        };
        let error = relation_error(relation, &a.between(b));
        if (relation.t2 - relation.t1).abs() < LOCAL_SPAN_S {
            local.push(error);
        } else {
            loops.push(error);
        }
    }
    let all: Vec<RelationError> = local.iter().chain(&loops).copied().collect();
    RelationsReport {
        relations: relations.len(),
        matched: all.len(),
        unmatched,
        scans: by_stamp.len(),
        all: RelationErrors::of(&all),
        local: RelationErrors::of(&local),
        loops: RelationErrors::of(&loops),
        local_span_s: LOCAL_SPAN_S,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A trajectory (a loop with turns) at stamps 100.0, 100.5, ...
    fn trajectory() -> Vec<(f64, Pose2)> {
        (0..60)
            .map(|i| {
                let s = i as f64 * 0.2;
                (
                    100.0 + i as f64 * 0.5,
                    Pose2::new(3.0 * s.cos(), 2.0 * s.sin(), wrap_angle(s + 0.3)),
                )
            })
            .collect()
    }

    /// The true relations of `truth` between the given scan indices, as a file's text.
    fn relations_text(truth: &[(f64, Pose2)], pairs: &[(usize, usize)]) -> String {
        pairs
            .iter()
            .map(|&(i, j)| {
                let d = truth[i].1.between(&truth[j].1);
                format!(
                    "{} {} {} {} 0 0 0 {}\n",
                    truth[i].0,
                    truth[j].0,
                    d.x_m,
                    d.y_m,
                    wrap_angle(d.theta_rad)
                )
            })
            .collect()
    }

    const PAIRS: [(usize, usize); 5] = [(0, 1), (3, 5), (10, 12), (0, 40), (5, 59)];

    #[test]
    fn the_true_trajectory_scores_zero() {
        let truth = trajectory();
        let relations = parse_relations(&relations_text(&truth, &PAIRS), "r").unwrap();
        assert_eq!(relations.len(), 5);
        let report = evaluate(&relations, &truth);
        assert_eq!((report.matched, report.unmatched), (5, 0));
        // 10 s apart or more: (0, 40) is 20 s, (5, 59) 27 s.
        assert_eq!((report.local.count, report.loops.count), (3, 2));
        assert!(report.all.translational_m.worst < 1e-9, "{report:?}");
        assert!(report.all.rotational_deg.worst < 1e-9, "{report:?}");
        // A global transform of the whole trajectory changes no relative motion.
        let moved = Pose2::new(5.0, -2.0, 1.0);
        let shifted: Vec<(f64, Pose2)> =
            truth.iter().map(|(t, p)| (*t, moved.compose(p))).collect();
        let report = evaluate(&relations, &shifted);
        assert!(report.all.translational_m.worst < 1e-9, "{report:?}");
        assert!(report.all.rotational_deg.worst < 1e-9, "{report:?}");
    }

    #[test]
    fn a_known_perturbation_gives_the_known_error() {
        let truth = trajectory();
        let relations = parse_relations(&relations_text(&truth, &PAIRS), "r").unwrap();
        // Scan 40's estimate is off by 0.3 m along its own x and 2°: only (0, 40) sees it.
        let mut estimate = truth.clone();
        estimate[40].1 = truth[40]
            .1
            .compose(&Pose2::new(0.3, 0.0, 2f64.to_radians()));
        let report = evaluate(&relations, &estimate);
        assert_eq!(report.loops.count, 2);
        assert!((report.loops.translational_m.worst - 0.3).abs() < 1e-9);
        assert!((report.loops.translational_m.mean - 0.15).abs() < 1e-9);
        // Sample standard deviation of (0.3, 0): sqrt(2 x 0.15² / 1).
        assert!((report.loops.translational_m.std - 0.15 * 2f64.sqrt()).abs() < 1e-9);
        assert!((report.loops.translational_m.median - 0.15).abs() < 1e-9);
        assert!((report.loops.translational_squared_m2.mean - 0.045).abs() < 1e-9);
        assert!((report.loops.rotational_deg.worst - 2.0).abs() < 1e-9);
        assert!((report.all.translational_m.mean - 0.3 / 5.0).abs() < 1e-9);
        assert!((report.all.rotational_deg.mean - 2.0 / 5.0).abs() < 1e-9);
        assert!(report.local.translational_m.worst < 1e-9);
        assert_eq!(
            report.all.worst_translational_relation,
            Some([100.0, 120.0])
        );
        // The rotational error wraps: 359° off is 1° off.
        let e = relation_error(
            &relations[0],
            &Pose2::new(
                relations[0].motion.x_m,
                relations[0].motion.y_m,
                relations[0].motion.theta_rad + 359f64.to_radians(),
            ),
        );
        assert!((e.rotational_deg - 1.0).abs() < 1e-9, "{e:?}");
    }

    #[test]
    fn unmatched_timestamps_are_counted_not_scored() {
        let truth = trajectory();
        let mut text = relations_text(&truth, &PAIRS);
        // One stamp a microsecond off a scan's, one far from any: exact matching only.
        text.push_str("100.000001 101.0 0.1 0 0 0 0 0\n# a comment\n\n");
        text.push_str("100.0 5000.0 0.1 0 0 0 0 0\n");
        let relations = parse_relations(&text, "r").unwrap();
        let report = evaluate(&relations, &truth);
        assert_eq!(
            (report.relations, report.matched, report.unmatched),
            (7, 5, 2)
        );
        assert!(report.all.translational_m.worst < 1e-9);
        let empty = evaluate(&relations, &[]);
        assert_eq!((empty.matched, empty.unmatched), (0, 7));
        assert_eq!(empty.all.translational_m, ErrorStats::default());
    }

    #[test]
    fn scan_poses_round_trip_exactly() {
        let poses = vec![
            (976052905.167303, Pose2::new(1.0, -2.5, 0.1)),
            (1216.630413, Pose2::new(0.1 + 0.2, 3.0, -3.0)),
        ];
        let text = scan_poses_csv(&poses);
        assert!(text.starts_with("log_timestamp_s,x_m,y_m,theta_rad\n976052905.167303,"));
        let back = parse_scan_poses(&text, "p.csv").unwrap();
        assert_eq!(back, poses);
        let relations = parse_relations("976052905.167303 1216.630413 0 0 0 0 0 0", "r").unwrap();
        assert_eq!(evaluate(&relations, &back).matched, 1);
    }

    #[test]
    fn bad_files_name_file_and_line() {
        let err = parse_relations("1 2 3 4 5 6 7 8\n1 2 3\n", "a.relations").unwrap_err();
        assert!(err.starts_with("a.relations:2: 3 fields"), "{err}");
        let err = parse_relations("1 2 3 4 5 6 x 8\n", "a.relations").unwrap_err();
        assert!(err.starts_with("a.relations:1: field 7 `x`"), "{err}");
        let err = parse_relations("1 2 3 4 5 6 inf 8\n", "a.relations").unwrap_err();
        assert!(err.contains("field 7"), "{err}");
        let err = parse_scan_poses("t,x\n", "p.csv").unwrap_err();
        assert!(err.starts_with("p.csv:1: header"), "{err}");
        let err = parse_scan_poses(&format!("{SCAN_POSES_HEADER}\n1,2,3\n"), "p.csv").unwrap_err();
        assert!(err.starts_with("p.csv:2:"), "{err}");
        assert!(parse_scan_poses("", "p.csv").is_err());
    }
}
