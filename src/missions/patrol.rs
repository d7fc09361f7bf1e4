//! `patrol`: visit every tag of the robot's tag map in ascending id order. At each, stop in
//! front of it (within [`PatrolParams::max_range_m`] of its centre) facing it, then turn a
//! full circle; report each visit's time and distance.
//!
//! The tags are the robot's landmark map (the world file's wall tags, `TagLandmarks`), as
//! the `.map` is its wall map: the mission plans to the known tag positions through the
//! planner, so that the guard and the watchdog cover every leg.

use super::plan_request::{Candidate, Choice, PlanAnswer, PlanGoal, PlanOutcome};
use super::{MissionBehaviour, MissionInputs, MissionStep, ProgressMeter};
use crate::components::{FollowMode, Waypoint};
use crate::geometry::{Pose2, wrap_angle};
use crate::worlds::TagPlacement;
use std::f64::consts::FRAC_PI_2;

/// Where the robot stops in front of a tag.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatrolParams {
    /// The stop is planned this far from the tag's centre, m.
    pub standoff_m: f64,
    /// Stops tried besides straight in front (a box or a corner may be in the way): this
    /// much nearer and further, m, and at these angles off the tag's facing direction,
    /// either side, rad.
    pub standoff_spread_m: f64,
    /// See `standoff_spread_m`.
    pub off_axis_rad: [f64; 3],
    /// The planner may end its path this far from a stop (the nearest safe cell that sees
    /// it), m.
    pub goal_reach_m: f64,
    /// A visit counts when the estimate is this close to the tag's centre, m.
    pub max_range_m: f64,
}

impl Default for PatrolParams {
    fn default() -> Self {
        // 0.33 + 0.08 + 0.04 = 0.45 < 0.5: the furthest stop the planner may pick is still
        // a visit, with 5 cm left for the estimate's error.
        Self {
            standoff_m: 0.33,
            standoff_spread_m: 0.08,
            off_axis_rad: [0.45, 0.8, 1.1],
            goal_reach_m: 0.04,
            max_range_m: 0.5,
        }
    }
}

/// One tag visited, as the robot's estimate saw it.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct PatrolVisit {
    /// The tag's id.
    pub tag: u32,
    /// When the robot stood facing it, s (run time).
    pub arrived_s: f64,
    /// From the end of the previous visit's circle (or the mission's start) to the arrival, s.
    pub leg_time_s: f64,
    /// Driven on that leg (the estimate's path), m.
    pub leg_distance_m: f64,
    /// From the estimate to the tag's centre at the arrival, m.
    pub range_m: f64,
    /// The estimated heading's difference from facing the tag's centre, deg.
    pub facing_error_deg: f64,
    /// When the full circle ended, s.
    pub circled_s: Option<f64>,
}

/// What `summary.json` says of a patrol.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct PatrolReport {
    /// The tags in the order visited (ascending id).
    pub order: Vec<u32>,
    /// Each visit.
    pub visits: Vec<PatrolVisit>,
    /// Driven in all, m.
    pub distance_m: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// Ask the planner for the way to tag `index` (of the sorted list).
    Ask(usize),
    /// The request is out; driving once it is answered.
    Driving(usize),
    /// Turning to face the tag, about `at`.
    Facing(usize, [f64; 2]),
    /// Turning a full circle about `at`, from `heading` (the facing one).
    Circling(usize, [f64; 2], f64),
    Done,
}

/// Visits the tags in ascending id order.
#[derive(Clone, Debug)]
pub struct PatrolMission {
    params: PatrolParams,
    /// Sorted by id; read from the inputs at the first update.
    tags: Option<Vec<TagPlacement>>,
    phase: Phase,
    progress: Option<ProgressMeter>,
    last_position: Option<[f64; 2]>,
    leg_started_s: f64,
    leg_distance_m: f64,
    /// Where the latest circle was turned, with the facing heading (the mission's end).
    last_stop: Option<Waypoint>,
    report: PatrolReport,
}

impl PatrolMission {
    /// A patrol of the tags the mission finds in its inputs (the robot's tag map).
    pub fn new(params: PatrolParams) -> Self {
        Self {
            params,
            tags: None,
            phase: Phase::Ask(0),
            progress: None,
            last_position: None,
            leg_started_s: 0.0,
            leg_distance_m: 0.0,
            last_stop: None,
            report: PatrolReport::default(),
        }
    }

    /// The stops tried in front of `tag`, m, each with its worth in metres of path: straight
    /// in front at the standoff first (the camera sees the tag square on), then nearer and
    /// further, then off to either side. The planner takes the shortest path less the worth.
    pub fn stops(&self, tag: &TagPlacement) -> Vec<Candidate> {
        let p = &self.params;
        let ranges = [
            p.standoff_m,
            p.standoff_m - p.standoff_spread_m,
            p.standoff_m + p.standoff_spread_m,
        ];
        let angles = [
            (0.0, 2.0),
            (p.off_axis_rad[0], 1.0),
            (-p.off_axis_rad[0], 1.0),
            (p.off_axis_rad[1], 0.5),
            (-p.off_axis_rad[1], 0.5),
            (p.off_axis_rad[2], 0.0),
            (-p.off_axis_rad[2], 0.0),
        ];
        let mut stops = Vec::with_capacity(ranges.len() * angles.len());
        for (angle, worth_m) in angles {
            for (k, range) in ranges.iter().enumerate() {
                let (s, c) = (tag.yaw + angle).sin_cos();
                stops.push(Candidate {
                    point_m: [tag.x + range * c, tag.y + range * s],
                    // The standoff itself a little before nearer or further.
                    bonus_m: worth_m + if k == 0 { 0.2 } else { 0.0 },
                });
            }
        }
        stops
    }

    fn ask(&mut self, index: usize, tag: &TagPlacement, now_s: f64) -> MissionStep {
        self.phase = Phase::Driving(index);
        self.progress = Some(ProgressMeter::new(now_s));
        let candidates = self.stops(tag);
        MissionStep::Plan(PlanGoal::Choice(Choice::among(
            candidates,
            self.params.goal_reach_m,
        )))
    }
}

/// Heading from `at` to the tag's centre, rad.
fn bearing_to(at: [f64; 2], tag: &TagPlacement) -> f64 {
    (tag.y - at[1]).atan2(tag.x - at[0])
}

impl MissionBehaviour for PatrolMission {
    fn start(&mut self, start: Pose2) -> MissionStep {
        self.last_position = Some([start.x_m, start.y_m]);
        // The first plan needs the map and the tags: asked for on the first update.
        MissionStep::Hold
    }

    fn update(&mut self, inputs: &MissionInputs) -> MissionStep {
        let now_s = inputs.now_s;
        let at = [inputs.estimate.x_m, inputs.estimate.y_m];
        if let Some(last) = self.last_position.replace(at) {
            let step = (at[0] - last[0]).hypot(at[1] - last[1]);
            self.leg_distance_m += step;
            self.report.distance_m += step;
        }
        let tags = match &self.tags {
            Some(tags) => tags.clone(),
            None => {
                if inputs.tags.is_empty() {
                    return MissionStep::Failed(
                        "patrol needs tags: a world file with wall tags (--world FILE.ron)".into(),
                    );
                }
                if inputs.map.is_none() {
                    return MissionStep::Failed(
                        "patrol needs a map: --map with mcl, or slam".into(),
                    );
                }
                let mut tags = inputs.tags.to_vec();
                tags.sort_by_key(|t| t.id);
                self.report.order = tags.iter().map(|t| t.id).collect();
                self.leg_started_s = now_s;
                self.tags = Some(tags.clone());
                tags
            }
        };
        match self.phase {
            Phase::Ask(index) => match tags.get(index) {
                Some(tag) => self.ask(index, tag, now_s),
                None => {
                    self.phase = Phase::Done;
                    MissionStep::Succeeded
                }
            },
            Phase::Driving(index) => {
                let tag = tags[index];
                if inputs.path_finished() {
                    let heading = bearing_to(at, &tag);
                    self.phase = Phase::Facing(index, at);
                    return MissionStep::Follow {
                        waypoints: vec![Waypoint {
                            x_m: at[0],
                            y_m: at[1],
                            heading_rad: Some(heading),
                        }],
                        mode: FollowMode::PointToPoint,
                    };
                }
                if inputs.plan.refreshed && !inputs.plan.path_safe && inputs.path_id > 0 {
                    // The map moved under the path (SLAM): plan the leg again.
                    return self.ask(index, &tag, now_s);
                }
                let timeout_s = inputs.planner.replan.progress_timeout_s;
                let straight = (tag.x - at[0]).hypot(tag.y - at[1]);
                let to_go = inputs.remaining_path_m.unwrap_or(straight);
                let meter = self
                    .progress
                    .get_or_insert_with(|| ProgressMeter::new(now_s));
                meter.observe(to_go, inputs.path_id, now_s);
                if meter.stalled_for_s(now_s) > timeout_s {
                    return MissionStep::Failed(format!(
                        "tag {}: no progress towards it for {timeout_s:.0} s ({to_go:.2} m to go)",
                        tag.id
                    ));
                }
                MissionStep::Continue
            }
            Phase::Facing(index, centre) => {
                if !inputs.path_finished() {
                    return MissionStep::Continue;
                }
                let tag = tags[index];
                let range_m = (tag.x - at[0]).hypot(tag.y - at[1]);
                let facing_error_deg =
                    wrap_angle(bearing_to(at, &tag) - inputs.estimate.theta_rad).to_degrees();
                if range_m > self.params.max_range_m {
                    return MissionStep::Failed(format!(
                        "tag {}: the robot stopped {range_m:.2} m from it (at most {:.2} m): \
                         no safe place nearer",
                        tag.id, self.params.max_range_m
                    ));
                }
                self.report.visits.push(PatrolVisit {
                    tag: tag.id,
                    arrived_s: now_s,
                    leg_time_s: now_s - self.leg_started_s,
                    leg_distance_m: self.leg_distance_m,
                    range_m,
                    facing_error_deg,
                    circled_s: None,
                });
                tracing::info!(
                    "patrol: tag {} visited at {now_s:.1} s ({:.1} s and {:.2} m since the last), \
                     {range_m:.2} m from it",
                    tag.id,
                    now_s - self.leg_started_s,
                    self.leg_distance_m
                );
                let heading = inputs.estimate.theta_rad;
                self.last_stop = Some(Waypoint {
                    x_m: centre[0],
                    y_m: centre[1],
                    heading_rad: Some(heading),
                });
                self.phase = Phase::Circling(index, centre, heading);
                // Four quarter turns the same way round: each is the short way to the next.
                let waypoints = (1..=4)
                    .map(|k| Waypoint {
                        x_m: centre[0],
                        y_m: centre[1],
                        heading_rad: Some(wrap_angle(heading + k as f64 * FRAC_PI_2)),
                    })
                    .collect();
                MissionStep::Follow {
                    waypoints,
                    mode: FollowMode::PointToPoint,
                }
            }
            Phase::Circling(index, _, _) => {
                if !inputs.path_finished() {
                    return MissionStep::Continue;
                }
                if let Some(visit) = self.report.visits.last_mut() {
                    visit.circled_s = Some(now_s);
                }
                self.leg_started_s = now_s;
                self.leg_distance_m = 0.0;
                self.phase = Phase::Ask(index + 1);
                // Asked on the next update, so that one tick has no request at all.
                MissionStep::Continue
            }
            Phase::Done => MissionStep::Succeeded,
        }
    }

    fn answer(&mut self, answer: &PlanAnswer, _now_s: f64) -> MissionStep {
        let Phase::Driving(index) = self.phase else {
            return MissionStep::Continue;
        };
        let id = self
            .tags
            .as_ref()
            .and_then(|t| t.get(index))
            .map_or(0, |t| t.id);
        match &answer.outcome {
            PlanOutcome::Planned { otherwise, .. } if !otherwise => MissionStep::Continue,
            PlanOutcome::Planned { .. } => MissionStep::Failed(format!(
                "tag {id}: no safe place within {:.2} m of it that sees it",
                self.params.max_range_m
            )),
            PlanOutcome::Failed { error, .. } => MissionStep::Failed(format!(
                "tag {id}: no path to a safe place within {:.2} m of it that sees it: {error}",
                self.params.max_range_m
            )),
        }
    }

    fn goal(&self) -> Option<Waypoint> {
        // The circle ends where it started, facing the tag again.
        self.last_stop
    }

    fn report(&self) -> Option<serde_json::Value> {
        serde_json::to_value(&self.report).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::PathStatus;
    use crate::config::{ConfigFile, PlannerConfig};
    use crate::map::OccupancyGrid;
    use std::f64::consts::PI;

    fn tag(id: u32, x: f64, y: f64, yaw: f64) -> TagPlacement {
        TagPlacement {
            id,
            x,
            y,
            yaw,
            size_m: 0.08,
        }
    }

    struct Bench {
        planner: PlannerConfig,
        map: OccupancyGrid,
        tags: Vec<TagPlacement>,
    }

    impl Bench {
        fn new(tags: Vec<TagPlacement>) -> Self {
            Self {
                planner: PlannerConfig::embedded().expect("embedded planner.ron"),
                map: OccupancyGrid::new(-2.0, -2.0, 80, 80, 0.05),
                tags,
            }
        }

        fn inputs(&self, now_s: f64, at: Pose2, status: Option<PathStatus>) -> MissionInputs<'_> {
            MissionInputs {
                now_s,
                estimate: at,
                path_status: status,
                path_waypoint: 0,
                map: Some(&self.map),
                planner: &self.planner,
                plan: Default::default(),
                remaining_path_m: None,
                path_id: 1,
                safe_radius_m: 0.18,
                started_after_localizing: false,
                tags: &self.tags,
                warehouse: None,
            }
        }
    }

    #[test]
    fn stops_lie_in_front_of_the_tag_within_reach_the_square_on_one_worth_most() {
        let m = PatrolMission::new(PatrolParams::default());
        let t = tag(1, 1.0, 0.0, PI);
        let stops = m.stops(&t);
        for stop in &stops {
            let range = (stop.point_m[0] - t.x).hypot(stop.point_m[1] - t.y);
            assert!(range + m.params.goal_reach_m <= 0.45 + 1e-9, "{stop:?}");
            // In front: on the side the tag faces (-x).
            assert!(stop.point_m[0] < t.x, "{stop:?}");
        }
        let best = stops
            .iter()
            .max_by(|a, b| a.bonus_m.total_cmp(&b.bonus_m))
            .expect("stops");
        assert!((best.point_m[0] - (1.0 - 0.33)).abs() < 1e-12 && best.point_m[1].abs() < 1e-12);
    }

    #[test]
    fn visits_in_id_order_facing_each_tag_then_turns_a_full_circle() {
        let bench = Bench::new(vec![tag(7, 1.0, 0.0, PI), tag(2, 0.0, 1.0, -FRAC_PI_2)]);
        let mut m = PatrolMission::new(PatrolParams::default());
        assert_eq!(m.start(Pose2::default()), MissionStep::Hold);
        // Tag 2 first: the stops are below it.
        let MissionStep::Plan(PlanGoal::Choice(choice)) =
            m.update(&bench.inputs(1.0, Pose2::default(), None))
        else {
            panic!("asks the planner");
        };
        assert!(choice.candidates.iter().all(|c| c.point_m[1] < 1.0));
        let planned = PlanAnswer {
            request_id: 1,
            outcome: PlanOutcome::Planned {
                goal_m: [0.0, 0.67],
                candidate_m: Some([0.0, 0.67]),
                otherwise: false,
                reason: crate::missions::PlanReason::NewRequest,
            },
            unreachable_m: Vec::new(),
        };
        assert_eq!(m.answer(&planned, 1.0), MissionStep::Continue);
        let there = Pose2::new(0.0, 0.67, 0.3);
        assert_eq!(
            m.update(&bench.inputs(2.0, there, Some(PathStatus::Following))),
            MissionStep::Continue
        );
        // Arrived: turn to face the tag (straight up).
        let MissionStep::Follow { waypoints, .. } =
            m.update(&bench.inputs(5.0, there, Some(PathStatus::Finished)))
        else {
            panic!("turns to face it");
        };
        assert_eq!(waypoints.len(), 1);
        let facing = waypoints[0].heading_rad.expect("a heading");
        assert!((facing - FRAC_PI_2).abs() < 1e-9);
        let faced = Pose2::new(0.0, 0.67, FRAC_PI_2);
        let MissionStep::Follow { waypoints, .. } =
            m.update(&bench.inputs(6.0, faced, Some(PathStatus::Finished)))
        else {
            panic!("turns a full circle");
        };
        let headings: Vec<f64> = waypoints.iter().filter_map(|w| w.heading_rad).collect();
        assert_eq!(headings.len(), 4);
        assert!(
            (wrap_angle(headings[3] - FRAC_PI_2)).abs() < 1e-9,
            "{headings:?}"
        );
        assert_eq!(m.report.visits.len(), 1);
        assert_eq!(m.report.visits[0].tag, 2);
        assert!((m.report.visits[0].range_m - 0.33).abs() < 1e-9);
        assert_eq!(
            m.update(&bench.inputs(9.0, faced, Some(PathStatus::Finished))),
            MissionStep::Continue
        );
        assert_eq!(m.report.visits[0].circled_s, Some(9.0));
        // Then tag 7.
        let MissionStep::Plan(PlanGoal::Choice(choice)) = m.update(&bench.inputs(9.1, faced, None))
        else {
            panic!("asks for the next tag");
        };
        assert!(choice.candidates.iter().all(|c| c.point_m[0] < 1.0));
        assert_eq!(m.report.order, vec![2, 7]);
    }

    #[test]
    fn without_tags_or_a_map_it_fails_saying_what_is_missing() {
        let bench = Bench::new(Vec::new());
        let mut m = PatrolMission::new(PatrolParams::default());
        m.start(Pose2::default());
        let MissionStep::Failed(reason) = m.update(&bench.inputs(1.0, Pose2::default(), None))
        else {
            panic!("fails");
        };
        assert!(reason.contains("--world"), "{reason}");
    }

    #[test]
    fn a_stop_too_far_from_the_tag_fails_the_visit() {
        let bench = Bench::new(vec![tag(1, 1.0, 0.0, PI)]);
        let mut m = PatrolMission::new(PatrolParams::default());
        m.start(Pose2::default());
        m.update(&bench.inputs(1.0, Pose2::default(), None));
        let far = Pose2::new(0.3, 0.0, 0.0);
        m.update(&bench.inputs(2.0, far, Some(PathStatus::Finished)));
        let MissionStep::Failed(reason) =
            m.update(&bench.inputs(3.0, far, Some(PathStatus::Finished)))
        else {
            panic!("fails");
        };
        assert!(reason.contains("tag 1"), "{reason}");
    }
}
