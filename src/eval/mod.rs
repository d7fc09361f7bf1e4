//! The evaluation campaign's plain data (`botlab eval`): the matrix of runs, one row of
//! figures per run read from its `summary.json`, and the tables over the rows (median, 90th
//! percentile and worst per task and world kind). Running the matrix is the command's
//! (`commands::eval`); everything here is a plain function on plain data.

pub mod relations;

use serde::Serialize;
use std::fmt::Write as _;

/// What a run of the campaign does in its world.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    /// SLAM along the world's tour (`--mission path --estimator slam`).
    SlamTour,
    /// Exploration with SLAM (`--mission explore --estimator slam`).
    Explore,
    /// Global MCL on the world's map, then the tour (`--estimator mcl --init global`).
    MclGlobal,
    /// Goto the tour's farthest point with SLAM (`--mission goto`).
    Goto,
}

impl Task {
    /// Every task, in report order.
    pub const ALL: [Task; 4] = [Task::SlamTour, Task::Explore, Task::MclGlobal, Task::Goto];

    /// The name on the command line and in the files.
    pub fn name(self) -> &'static str {
        match self {
            Task::SlamTour => "slam-tour",
            Task::Explore => "explore",
            Task::MclGlobal => "mcl-global",
            Task::Goto => "goto",
        }
    }

    /// The task called `name`.
    pub fn parse(name: &str) -> Result<Task, String> {
        Task::ALL
            .into_iter()
            .find(|t| t.name() == name)
            .ok_or_else(|| {
                let names: Vec<_> = Task::ALL.iter().map(|t| t.name()).collect();
                format!("unknown task {name:?}; the tasks are {}", names.join(", "))
            })
    }
}

/// Seeds from `1-10`, `3`, `1,5,9` or `1-3,10001-10003`.
pub fn parse_seeds(text: &str) -> Result<Vec<u64>, String> {
    let mut seeds = Vec::new();
    for part in text.split(',').map(str::trim) {
        let number = |s: &str| {
            s.trim()
                .parse::<u64>()
                .map_err(|_| format!("{s:?} in {text:?} is not a seed (a whole number)"))
        };
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (number(a)?, number(b)?);
                if b < a {
                    return Err(format!("{part:?}: the range runs backwards"));
                }
                if b - a >= 100_000 {
                    return Err(format!("{part:?}: more than 100,000 seeds"));
                }
                seeds.extend(a..=b);
            }
            None => seeds.push(number(part)?),
        }
    }
    if seeds.is_empty() {
        return Err("no seeds".into());
    }
    seeds.sort_unstable();
    seeds.dedup();
    Ok(seeds)
}

/// One run of the matrix.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct RunSpec {
    /// The generator's kind of world.
    pub kind: String,
    /// The world's seed, which is also the run's `--seed`.
    pub seed: u64,
    /// What the run does.
    pub task: Task,
}

impl RunSpec {
    /// The run's folder name under the campaign's `runs/`.
    pub fn folder(&self) -> String {
        format!("{}-{}-{}", self.kind, self.seed, self.task.name())
    }
}

/// Kinds x seeds x tasks, in that order.
pub fn matrix(kinds: &[String], seeds: &[u64], tasks: &[Task]) -> Vec<RunSpec> {
    let mut runs = Vec::with_capacity(kinds.len() * seeds.len() * tasks.len());
    for kind in kinds {
        for &seed in seeds {
            for &task in tasks {
                runs.push(RunSpec {
                    kind: kind.clone(),
                    seed,
                    task,
                });
            }
        }
    }
    runs
}

/// One run's figures (NaN where the run has no such figure, e.g. coverage outside explore).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunRow {
    /// World kind.
    pub kind: String,
    /// Seed.
    pub seed: u64,
    /// Task.
    pub task: Task,
    /// `succeeded`, `failed`, `timed-out`, or `error` (the run did not produce a summary).
    pub outcome: String,
    /// Why it failed (the mission's reason, the truth check's, or the error), else empty.
    pub reason: String,
    /// The child's exit status (-1: killed or none).
    pub exit_code: i32,
    /// Simulated time, s.
    pub sim_time_s: f64,
    /// Wall time of the run, s.
    pub wall_time_s: f64,
    /// Collisions the simulator counted.
    pub collisions: f64,
    /// Estimate against the truth, RMS, m.
    pub position_rms_m: f64,
    /// Estimate against the truth, RMS, degrees.
    pub heading_rms_deg: f64,
    /// Odometry alone against the truth, RMS, m.
    pub odometry_position_rms_m: f64,
    /// Odometry alone against the truth, RMS, degrees.
    pub odometry_heading_rms_deg: f64,
    /// The filter's own position spread at the end, m.
    pub filter_std_xy_m: f64,
    /// `filter_std_xy_m / position_rms_m`: 1 is an honest filter, far below 1 overconfident.
    pub std_to_error_ratio: f64,
    /// Share of the seen wall cells occupied in the built map.
    pub walls_occupied: f64,
    /// Share of the built free cells truly free.
    pub free_truly_free: f64,
    /// Share of the reachable free area known at the end (explore).
    pub coverage: f64,
    /// Distance of the true end from the start (explore's return home), m.
    pub home_error_m: f64,
    /// Heading error at home, degrees.
    pub home_heading_deg: f64,
    /// When the filter first reported a lock, s.
    pub first_lock_s: f64,
    /// Locks reported on a pose more than 0.3 m or 10 degrees from the truth.
    pub wrong_locks: f64,
    /// Distance the true robot drove, m.
    pub distance_m: f64,
    /// Explore: simulated time over the tour's time (its length at cruise speed).
    pub tour_times: f64,
    /// The run's folder, relative to the campaign's.
    pub folder: String,
}

/// The number at `path` in `v`, NaN when absent or null.
fn num(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut v = v;
    for key in path {
        v = &v[*key];
    }
    match v {
        serde_json::Value::Number(n) => n.as_f64().unwrap_or(f64::NAN),
        serde_json::Value::Bool(b) => f64::from(u8::from(*b)),
        _ => f64::NAN,
    }
}

impl RunRow {
    /// The row of a run that produced no summary (it could not start, or crashed).
    pub fn error(spec: &RunSpec, exit_code: i32, wall_time_s: f64, reason: String) -> Self {
        let mut row = Self::from_summary(spec, &serde_json::Value::Null, exit_code, wall_time_s);
        row.outcome = "error".into();
        row.reason = reason;
        row
    }

    /// The row of a run from its `summary.json`.
    pub fn from_summary(
        spec: &RunSpec,
        summary: &serde_json::Value,
        exit_code: i32,
        wall_time_s: f64,
    ) -> Self {
        let (outcome, mut reason) = match &summary["outcome"] {
            serde_json::Value::String(s) => (s.clone(), String::new()),
            serde_json::Value::Object(o) => match o.iter().next() {
                Some((k, v)) => (k.to_lowercase(), v.as_str().unwrap_or_default().to_string()),
                None => ("error".into(), String::new()),
            },
            _ => ("error".into(), String::new()),
        };
        let check = &summary["truth_check"];
        if check["passed"] == serde_json::Value::Bool(false) && reason.is_empty() {
            reason = format!(
                "truth check: {}",
                check["reason"].as_str().unwrap_or_default()
            );
        }
        let metrics = &summary["truth_metrics"];
        let position_rms_m = num(metrics, &["estimate", "position_rms_m"]);
        let filter_std_xy_m = num(summary, &["localization", "std_xy_m"]);
        Self {
            kind: spec.kind.clone(),
            seed: spec.seed,
            task: spec.task,
            outcome,
            reason,
            exit_code,
            sim_time_s: num(summary, &["sim_time_s"]),
            wall_time_s,
            collisions: num(summary, &["collisions"]),
            position_rms_m,
            heading_rms_deg: num(metrics, &["estimate", "heading_rms_deg"]),
            odometry_position_rms_m: num(metrics, &["odometry", "position_rms_m"]),
            odometry_heading_rms_deg: num(metrics, &["odometry", "heading_rms_deg"]),
            filter_std_xy_m,
            std_to_error_ratio: filter_std_xy_m / position_rms_m,
            walls_occupied: num(summary, &["map_agreement", "seen_walls_occupied_fraction"]),
            free_truly_free: num(
                summary,
                &["map_agreement", "built_free_truly_free_fraction"],
            ),
            coverage: num(
                summary,
                &["exploration_coverage", "reachable_free_known_fraction"],
            ),
            home_error_m: if spec.task == Task::Explore {
                num(summary, &["truth_check", "true_end_error_m"])
            } else {
                f64::NAN
            },
            home_heading_deg: if spec.task == Task::Explore {
                num(summary, &["truth_check", "true_end_heading_error_rad"]).to_degrees()
            } else {
                f64::NAN
            },
            first_lock_s: num(summary, &["localization", "first_converged_s"]),
            wrong_locks: num(metrics, &["wrong_locks"]),
            distance_m: num(summary, &["distance_driven_m"]),
            tour_times: f64::NAN,
            folder: format!("runs/{}", spec.folder()),
        }
    }

    /// Whether the run succeeded (its mission, and the truth check where there is one).
    pub fn succeeded(&self) -> bool {
        self.outcome == "succeeded" && self.reason.is_empty()
    }
}

/// The columns of `eval.csv`, in order.
pub const CSV_COLUMNS: [&str; 26] = [
    "kind",
    "seed",
    "task",
    "outcome",
    "reason",
    "exit_code",
    "sim_time_s",
    "wall_time_s",
    "collisions",
    "position_rms_m",
    "heading_rms_deg",
    "odometry_position_rms_m",
    "odometry_heading_rms_deg",
    "filter_std_xy_m",
    "std_to_error_ratio",
    "walls_occupied",
    "free_truly_free",
    "coverage",
    "home_error_m",
    "home_heading_deg",
    "first_lock_s",
    "wrong_locks",
    "distance_m",
    "tour_times",
    "folder",
    "succeeded",
];

/// A CSV field: quoted when it holds a comma, a quote or a line break.
fn csv_field(text: &str) -> String {
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_string()
    }
}

/// A number for the CSV: empty when NaN.
fn csv_number(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        String::new()
    }
}

/// `eval.csv`: a header, then a row a run.
pub fn csv(rows: &[RunRow]) -> String {
    let mut out = CSV_COLUMNS.join(",");
    out.push('\n');
    for r in rows {
        let numbers = [
            r.sim_time_s,
            r.wall_time_s,
            r.collisions,
            r.position_rms_m,
            r.heading_rms_deg,
            r.odometry_position_rms_m,
            r.odometry_heading_rms_deg,
            r.filter_std_xy_m,
            r.std_to_error_ratio,
            r.walls_occupied,
            r.free_truly_free,
            r.coverage,
            r.home_error_m,
            r.home_heading_deg,
            r.first_lock_s,
            r.wrong_locks,
            r.distance_m,
            r.tour_times,
        ];
        let mut fields = vec![
            csv_field(&r.kind),
            r.seed.to_string(),
            r.task.name().to_string(),
            csv_field(&r.outcome),
            csv_field(&r.reason),
            r.exit_code.to_string(),
        ];
        fields.extend(numbers.iter().map(|&v| csv_number(v)));
        fields.push(csv_field(&r.folder));
        fields.push(r.succeeded().to_string());
        out.push_str(&fields.join(","));
        out.push('\n');
    }
    out
}

/// Median, 90th percentile and worst of one figure over runs (NaN values left out).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Spread {
    /// Runs with the figure.
    pub n: usize,
    /// The median.
    pub median: f64,
    /// The 90th percentile on the bad side (the 10th for figures where higher is better).
    pub p90: f64,
    /// The worst.
    pub worst: f64,
}

/// Which way a figure is good.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Better {
    /// Lower is better (errors, times).
    Lower,
    /// Higher is better (coverage, agreement).
    Higher,
}

/// The value at quantile `q` of sorted `values` (linear between ranks).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (rank.floor() as usize, rank.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (rank - lo as f64)
}

/// The spread of `values` (NaN left out), its percentile and worst taken on the bad side.
pub fn spread(values: impl IntoIterator<Item = f64>, better: Better) -> Spread {
    let mut v: Vec<f64> = values.into_iter().filter(|x| !x.is_nan()).collect();
    v.sort_by(f64::total_cmp);
    let (p90, worst) = match better {
        Better::Lower => (quantile(&v, 0.9), v.last().copied().unwrap_or(f64::NAN)),
        Better::Higher => (quantile(&v, 0.1), v.first().copied().unwrap_or(f64::NAN)),
    };
    Spread {
        n: v.len(),
        median: quantile(&v, 0.5),
        p90,
        worst,
    }
}

/// A figure of a task's table: its name, unit scale, and its value in a row.
struct Figure {
    name: &'static str,
    better: Better,
    scale: f64,
    value: fn(&RunRow) -> f64,
}

/// The figures reported for `task`, in column order.
fn figures(task: Task) -> Vec<Figure> {
    let position = Figure {
        name: "position RMS (cm)",
        better: Better::Lower,
        scale: 100.0,
        value: |r| r.position_rms_m,
    };
    let heading = Figure {
        name: "heading RMS (deg)",
        better: Better::Lower,
        scale: 1.0,
        value: |r| r.heading_rms_deg,
    };
    let odometry = Figure {
        name: "odometry RMS (cm)",
        better: Better::Lower,
        scale: 100.0,
        value: |r| r.odometry_position_rms_m,
    };
    let walls = Figure {
        name: "walls occupied (%)",
        better: Better::Higher,
        scale: 100.0,
        value: |r| r.walls_occupied,
    };
    let free = Figure {
        name: "free truly free (%)",
        better: Better::Higher,
        scale: 100.0,
        value: |r| r.free_truly_free,
    };
    let ratio = Figure {
        name: "filter std / error",
        better: Better::Higher,
        scale: 1.0,
        value: |r| r.std_to_error_ratio,
    };
    let sim_time = Figure {
        name: "sim time (s)",
        better: Better::Lower,
        scale: 1.0,
        value: |r| r.sim_time_s,
    };
    match task {
        Task::SlamTour => vec![position, heading, odometry, walls, free, ratio],
        Task::Explore => vec![
            Figure {
                name: "coverage (%)",
                better: Better::Higher,
                scale: 100.0,
                value: |r| r.coverage,
            },
            Figure {
                name: "home error (cm)",
                better: Better::Lower,
                scale: 100.0,
                value: |r| r.home_error_m,
            },
            sim_time,
            Figure {
                name: "time / tour time",
                better: Better::Lower,
                scale: 1.0,
                value: |r| r.tour_times,
            },
            position,
            walls,
        ],
        Task::MclGlobal => vec![
            Figure {
                name: "lock time (s)",
                better: Better::Lower,
                scale: 1.0,
                value: |r| r.first_lock_s,
            },
            Figure {
                name: "wrong locks",
                better: Better::Lower,
                scale: 1.0,
                value: |r| r.wrong_locks,
            },
            position,
            heading,
        ],
        Task::Goto => vec![sim_time, position],
    }
}

/// One task and kind's line of figures.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GroupReport {
    /// Task.
    pub task: Task,
    /// World kind.
    pub kind: String,
    /// Runs.
    pub runs: usize,
    /// Runs that succeeded.
    pub succeeded: usize,
    /// Runs with a collision.
    pub with_collisions: usize,
    /// (figure name, its spread, in the unit the name gives).
    pub figures: Vec<(String, Spread)>,
}

/// The report of every task and kind in `rows`, in task then kind order.
pub fn groups(rows: &[RunRow]) -> Vec<GroupReport> {
    let mut keys: Vec<(Task, String)> = rows.iter().map(|r| (r.task, r.kind.clone())).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter()
        .map(|(task, kind)| {
            let group: Vec<&RunRow> = rows
                .iter()
                .filter(|r| r.task == task && r.kind == kind)
                .collect();
            GroupReport {
                task,
                runs: group.len(),
                succeeded: group.iter().filter(|r| r.succeeded()).count(),
                with_collisions: group.iter().filter(|r| r.collisions > 0.0).count(),
                figures: figures(task)
                    .iter()
                    .map(|f| {
                        let s = spread(group.iter().map(|r| (f.value)(r) * f.scale), f.better);
                        (f.name.to_string(), s)
                    })
                    .collect(),
                kind,
            }
        })
        .collect()
}

/// How bad a run is for its task, for the list of worst runs (higher is worse): a failure
/// first, then the task's first figure.
fn badness(row: &RunRow) -> (bool, f64) {
    let first = &figures(row.task)[0];
    let v = (first.value)(row);
    let v = if v.is_nan() { f64::INFINITY } else { v };
    let v = match first.better {
        Better::Lower => v,
        Better::Higher => -v,
    };
    (!row.succeeded(), v)
}

fn cell(v: f64) -> String {
    if v.is_nan() {
        "-".into()
    } else if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.2}")
    }
}

/// `eval.md`: per task, a table of its kinds (runs, succeeded, collisions, then median / p90
/// / worst of each figure; p90 is the 10th percentile for figures where higher is better),
/// then the task's worst runs with their folders.
pub fn markdown(rows: &[RunRow], title: &str, worst_listed: usize) -> String {
    let mut out = format!("# {title}\n\n");
    let groups = groups(rows);
    for task in Task::ALL {
        let of_task: Vec<&GroupReport> = groups.iter().filter(|g| g.task == task).collect();
        if of_task.is_empty() {
            continue;
        }
        let _ = writeln!(out, "## {}\n", task.name());
        let names: Vec<String> = figures(task).iter().map(|f| f.name.to_string()).collect();
        let _ = writeln!(
            out,
            "| kind | runs | succeeded | with collisions | {} |",
            names
                .iter()
                .map(|n| format!("{n} median / p90 / worst"))
                .collect::<Vec<_>>()
                .join(" | ")
        );
        let _ = writeln!(out, "|---|---|---|---|{}", "---|".repeat(names.len()));
        for g in of_task {
            let figures: Vec<String> = g
                .figures
                .iter()
                .map(|(_, s)| format!("{} / {} / {}", cell(s.median), cell(s.p90), cell(s.worst)))
                .collect();
            let _ = writeln!(
                out,
                "| {} | {} | {} | {} | {} |",
                g.kind,
                g.runs,
                g.succeeded,
                g.with_collisions,
                figures.join(" | ")
            );
        }
        let mut of_rows: Vec<&RunRow> = rows.iter().filter(|r| r.task == task).collect();
        of_rows.sort_by(|a, b| {
            let (fa, va) = badness(a);
            let (fb, vb) = badness(b);
            fb.cmp(&fa).then(vb.total_cmp(&va))
        });
        let _ = writeln!(out, "\nWorst runs:\n");
        for r in of_rows.iter().take(worst_listed) {
            let first = &figures(task)[0];
            let why = if r.reason.is_empty() {
                r.outcome.clone()
            } else {
                format!("{}: {}", r.outcome, r.reason)
            };
            let _ = writeln!(
                out,
                "- `{}` seed {}: {} {}; {} ([{}]({}))",
                r.kind,
                r.seed,
                first.name,
                cell((first.value)(r) * first.scale),
                why,
                r.folder,
                r.folder
            );
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(task: Task, kind: &str, seed: u64, rms: f64, outcome: &str) -> RunRow {
        let summary = serde_json::json!({
            "outcome": outcome,
            "sim_time_s": 100.0 + seed as f64,
            "collisions": 0,
            "truth_metrics": {
                "estimate": {"position_rms_m": rms, "heading_rms_deg": 0.5},
                "odometry": {"position_rms_m": 0.05, "heading_rms_deg": 1.0},
                "wrong_locks": 0
            },
            "localization": {"std_xy_m": rms / 2.0, "first_converged_s": 3.0},
            "map_agreement": {
                "seen_walls_occupied_fraction": 0.97,
                "built_free_truly_free_fraction": 0.995
            },
            "truth_check": {"passed": true, "reason": "ok", "true_end_error_m": 0.01,
                            "true_end_heading_error_rad": 0.01},
        });
        let spec = RunSpec {
            kind: kind.into(),
            seed,
            task,
        };
        RunRow::from_summary(&spec, &summary, 0, 1.5)
    }

    #[test]
    fn seeds_parse_ranges_and_lists_and_reject_nonsense() {
        assert_eq!(parse_seeds("1-3").unwrap(), vec![1, 2, 3]);
        assert_eq!(parse_seeds("5, 1,3-4").unwrap(), vec![1, 3, 4, 5]);
        assert_eq!(parse_seeds("10001-10002").unwrap(), vec![10001, 10002]);
        for bad in ["", "a", "3-1", "1-x", "-5", "0-200000"] {
            assert!(parse_seeds(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn tasks_parse_by_name() {
        for t in Task::ALL {
            assert_eq!(Task::parse(t.name()), Ok(t));
        }
        let e = Task::parse("slam").unwrap_err();
        assert!(e.contains("slam-tour"), "{e}");
    }

    #[test]
    fn the_matrix_is_kinds_by_seeds_by_tasks() {
        let m = matrix(
            &["maze".into(), "rooms".into()],
            &[1, 2, 3],
            &[Task::SlamTour, Task::Explore],
        );
        assert_eq!(m.len(), 12);
        assert_eq!(m[0].folder(), "maze-1-slam-tour");
        assert_eq!(m[11].folder(), "rooms-3-explore");
    }

    #[test]
    fn a_row_reads_the_summary_and_a_failure_keeps_its_reason() {
        let r = row(Task::SlamTour, "maze", 1, 0.02, "succeeded");
        assert!(r.succeeded());
        assert_eq!(r.position_rms_m, 0.02);
        assert!((r.std_to_error_ratio - 0.5).abs() < 1e-12);
        assert!(r.coverage.is_nan(), "no coverage outside explore");
        let spec = RunSpec {
            kind: "maze".into(),
            seed: 2,
            task: Task::Explore,
        };
        let failed = RunRow::from_summary(
            &spec,
            &serde_json::json!({"outcome": {"failed": "blocked at (1.00, 2.00)"}}),
            3,
            2.0,
        );
        assert_eq!(failed.outcome, "failed");
        assert_eq!(failed.reason, "blocked at (1.00, 2.00)");
        assert!(!failed.succeeded());
        let error = RunRow::error(&spec, -1, 0.1, "killed".into());
        assert_eq!(error.outcome, "error");
    }

    #[test]
    fn spreads_take_the_bad_side() {
        let s = spread((1..=11).map(f64::from), Better::Lower);
        assert_eq!((s.n, s.median, s.p90, s.worst), (11, 6.0, 10.0, 11.0));
        let s = spread((1..=11).map(f64::from), Better::Higher);
        assert_eq!((s.median, s.p90, s.worst), (6.0, 2.0, 1.0));
        let s = spread([f64::NAN, 2.0], Better::Lower);
        assert_eq!((s.n, s.worst), (1, 2.0));
        assert!(spread([], Better::Lower).median.is_nan());
    }

    #[test]
    fn the_csv_has_a_row_a_run_and_quotes_reasons() {
        let mut rows = vec![row(Task::SlamTour, "maze", 1, 0.02, "succeeded")];
        let spec = RunSpec {
            kind: "maze".into(),
            seed: 2,
            task: Task::SlamTour,
        };
        rows.push(RunRow::error(&spec, 101, 0.5, "panicked, at \"x\"".into()));
        let text = csv(&rows);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 3);
        assert_eq!(lines[0].split(',').count(), CSV_COLUMNS.len());
        assert!(
            lines[2].contains("\"panicked, at \"\"x\"\"\""),
            "{}",
            lines[2]
        );
        assert!(lines[1].starts_with("maze,1,slam-tour,succeeded,,0,"));
    }

    #[test]
    fn the_markdown_has_a_table_per_task_and_lists_the_worst_first() {
        let rows = vec![
            row(Task::SlamTour, "maze", 1, 0.01, "succeeded"),
            row(Task::SlamTour, "maze", 2, 0.09, "succeeded"),
            row(Task::SlamTour, "rooms", 1, 0.02, "succeeded"),
            row(Task::Explore, "maze", 1, 0.01, "timed-out"),
        ];
        let md = markdown(&rows, "campaign", 3);
        assert!(md.contains("## slam-tour"), "{md}");
        assert!(md.contains("## explore"), "{md}");
        assert!(md.contains("| maze | 2 | 2 | 0 |"), "{md}");
        let worst = md.find("`maze` seed 2").expect("listed");
        let better = md.find("`maze` seed 1").expect("listed");
        assert!(worst < better, "{md}");
        assert!(md.contains("runs/maze-2-slam-tour"), "{md}");
    }
}
