//! `warehouse`: explore until the camera has found every crate of the task by its tag, then
//! pick each with the forklift and stack them in the goal zone.
//!
//! A pick: plan to a place in front of one of the crate's faces (the planner chooses among
//! the four), face the crate, look at it a moment (its pose is the mean of the sightings), drive
//! to the exact line-up pose, look again, move the fork in straight, raise, and read the
//! servo's load: above the empty fork's (weighed at the start) by a crate's share, the crate is
//! on. Otherwise lower, back out and try again from a new approach. A place: plan to a place
//! in front of the crate's slot in the goal zone (a stack's top while the fork can lift that
//! high, else the floor beside it), line up so that the carried crate's centre comes over the
//! slot, move in, lower, read the load again (the crate is off), back out.
//!
//! The mission sees the crates only through the camera (`CrateSightings`, in the estimator's
//! frame) and the task (`WarehouseTask`: which crates, and the goal zone), never the truth.

use super::explore::ExploreMission;
use super::plan_request::{Candidate, Choice, PlanAnswer, PlanGoal, PlanOutcome};
use super::{MissionBehaviour, MissionInputs, MissionStep, ProgressMeter, WarehouseView};
use crate::algorithms::forklift::ForkliftState;
use crate::algorithms::warehouse::{
    faces_towards, mean_crate_pose, pose_facing, stack_levels, stack_slots,
};
use crate::components::{CrateSpec, FollowMode, Waypoint};
use crate::geometry::Pose2;

mod phases;
mod search;

/// How the warehouse mission picks and places.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WarehouseParams {
    /// The robot looks at a crate (and at a slot) from this far from its centre before the
    /// fork moves in, beyond the crate's half side, m: the camera must see the whole tag.
    pub look_standoff_m: f64,
    /// The fork moves in until the crate's near face is this far past the tines' start, m.
    pub dock_depth_m: f64,
    /// Backing out from under a crate (lifted, put down or missed) goes this far back, m:
    /// the tines clear of it and the robot free to turn.
    pub back_out_m: f64,
    /// Looking lasts at least this long, s.
    pub look_time_s: f64,
    /// Sightings a look needs (taken after the robot stopped).
    pub min_look_sightings: usize,
    /// A crate counts as found after this many sightings.
    pub found_sightings: usize,
    /// The fork's load is read this long after it stopped, s.
    pub settle_s: f64,
    /// A crate on the fork adds at least this to the empty fork's load, per-mille.
    pub min_payload_permille: u16,
    /// Picks tried per crate before the mission fails.
    pub max_pick_attempts: u32,
    /// Between stacks in the goal zone, m.
    pub stack_gap_m: f64,
    /// The raised fork's load clears a stack's top by this to stack on it, m.
    pub stack_clearance_m: f64,
    /// The planner may end a leg this far from the point asked for, m.
    pub goal_reach_m: f64,
    /// A leg, look or fork move without an end this long fails the step, s.
    pub step_timeout_s: f64,
    /// Occupied blobs of the map at most this wide either way may be crates: the robot
    /// goes to look at them, m.
    pub candidate_max_extent_m: f64,
    /// While exploring, blobs this near (straight) are looked at at once, m; the others
    /// once the exploration is done, if crates are still missing.
    pub inspect_radius_m: f64,
    /// A blob is looked at from this far from its centre, m.
    pub inspect_distance_m: f64,
    /// And for this long, s.
    pub inspect_time_s: f64,
    /// The goal zone is mapped once this share of its cells is known free.
    pub zone_free_share: f64,
}

impl Default for WarehouseParams {
    fn default() -> Self {
        Self {
            look_standoff_m: 0.34,
            dock_depth_m: 0.025,
            back_out_m: 0.12,
            look_time_s: 0.6,
            min_look_sightings: 3,
            found_sightings: 2,
            settle_s: 0.3,
            min_payload_permille: 50,
            max_pick_attempts: 3,
            stack_gap_m: 0.1,
            stack_clearance_m: 0.01,
            goal_reach_m: 0.05,
            step_timeout_s: 60.0,
            candidate_max_extent_m: 0.25,
            inspect_radius_m: 3.0,
            inspect_distance_m: 0.6,
            inspect_time_s: 1.0,
            zone_free_share: 0.8,
        }
    }
}

/// One crate's story, for `summary.json`.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct CrateRecord {
    /// The crate's id.
    pub id: u32,
    /// When it was found, s.
    pub found_s: Option<f64>,
    /// Where it was measured before the last pick (estimator's frame), m and rad.
    pub measured: Option<[f64; 3]>,
    /// Picks tried.
    pub attempts: u32,
    /// When it was on the fork, s.
    pub picked_s: Option<f64>,
    /// When it was put down in its slot, s.
    pub placed_s: Option<f64>,
    /// The slot: centre (m) and level (0: the floor).
    pub slot: Option<([f64; 2], usize)>,
    /// The servo's load read with it on the fork, per-mille.
    pub load_permille: Option<u16>,
}

/// What `summary.json` says of a warehouse run.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct WarehouseReport {
    /// The empty fork's load, raised, per-mille.
    pub empty_load_permille: Option<u16>,
    /// When every crate had been found, s.
    pub all_found_s: Option<f64>,
    /// Each crate.
    pub crates: Vec<CrateRecord>,
    /// Picks that found no crate on the fork.
    pub failed_picks: u32,
    /// The steps, in order: time (s) and what began.
    pub steps: Vec<(f64, String)>,
}

/// The fork's wait: asked for a command, waiting for its state, then settling.
#[derive(Clone, Copy, Debug, PartialEq)]
enum ForkWait {
    /// Asked; waiting for the state (raised or lowered).
    Moving,
    /// There since `since_s`, at reading `reading`; the load is read after `settle_s` and a
    /// newer reading.
    Settling { since_s: f64, reading: u64 },
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// Weigh the empty fork: raise, read, lower.
    TareRaise(ForkWait),
    TareLower(ForkWait),
    /// Exploring until every crate is found.
    Exploring,
    /// Going to look at something in the map that may be a crate: driving, turning to it,
    /// looking since `since_s`.
    Inspect {
        point: [f64; 2],
    },
    InspectFace {
        point: [f64; 2],
    },
    InspectLook {
        point: [f64; 2],
        since_s: f64,
    },
    /// Choose the next crate.
    Next,
    /// Planning and driving to a place in front of crate `index` (task order).
    ToCrate {
        index: usize,
    },
    /// Turning to face the crate's centre.
    FaceCrate {
        index: usize,
    },
    /// Looking at it from `since_s`; `lined_up`: the second look, from the line-up pose.
    LookAtCrate {
        index: usize,
        since_s: f64,
        lined_up: bool,
    },
    /// Driving to the line-up pose in front of face `face_rad` of the crate at `centre`.
    LineUpCrate {
        index: usize,
        centre: [f64; 2],
    },
    /// The fork moving in under the crate.
    ForkIn {
        index: usize,
        centre: [f64; 2],
    },
    /// Raising; the load tells whether the crate is on.
    Lift {
        index: usize,
        wait: ForkWait,
    },
    /// The pick failed: lowering, then backing out.
    Release {
        index: usize,
        wait: ForkWait,
    },
    BackOutEmpty {
        index: usize,
    },
    /// The crate on the fork: backing out straight.
    BackOutLoaded {
        index: usize,
    },
    /// Carrying crate `index` to its slot.
    ToSlot {
        index: usize,
    },
    FaceSlot {
        index: usize,
    },
    LineUpSlot {
        index: usize,
    },
    SlotIn {
        index: usize,
    },
    /// Lowering onto the slot.
    PutDown {
        index: usize,
        wait: ForkWait,
    },
    BackOutPlaced {
        index: usize,
    },
    Done,
}

/// Explores, then picks and stacks the task's crates.
#[derive(Clone, Debug)]
pub struct WarehouseMission {
    params: WarehouseParams,
    explore: ExploreMission,
    phase: Phase,
    phase_since_s: f64,
    /// The empty fork's load, raised.
    empty_load: Option<u16>,
    /// The crates of the task (read at the first update).
    crates: Vec<CrateSpec>,
    /// Which have been put in their slot.
    placed: Vec<bool>,
    /// Slots in the goal zone, in the order they are filled.
    slots: Vec<([f64; 2], usize)>,
    /// The other row: the slots turned to run along the other axis.
    slots_along_y: Vec<([f64; 2], usize)>,
    /// The row has been turned (the robot could not reach the zone across the first).
    row_turned: bool,
    /// The crate's pose measured for the current pick.
    target: Option<Pose2>,
    /// Faces tried for the current crate.
    faces_tried: usize,
    /// The carried crate's centre in the robot's frame, as measured at the pick.
    carried_offset: Option<(f64, f64)>,
    last_goal: Option<Waypoint>,
    /// Crate-like blobs looked at (or given up on).
    looked_at: Vec<[f64; 2]>,
    /// The exploration has no frontier left.
    explored: bool,
    /// When the map was last searched for crate-sized things, s.
    candidates_looked_for_s: f64,
    /// Progress along the current leg (to a crate, to a slot).
    progress: ProgressMeter,
    /// The planner found no way to the crate: try another approach at the next update.
    retry: Option<String>,
    report: WarehouseReport,
}

impl WarehouseMission {
    /// A warehouse mission; the task comes with the inputs.
    pub fn new(params: WarehouseParams) -> Self {
        Self {
            params,
            explore: ExploreMission::new(),
            phase: Phase::TareRaise(ForkWait::Moving),
            phase_since_s: 0.0,
            empty_load: None,
            crates: Vec::new(),
            placed: Vec::new(),
            slots: Vec::new(),
            slots_along_y: Vec::new(),
            row_turned: false,
            target: None,
            faces_tried: 0,
            carried_offset: None,
            last_goal: None,
            retry: None,
            looked_at: Vec::new(),
            explored: false,
            candidates_looked_for_s: f64::NEG_INFINITY,
            progress: ProgressMeter::new(0.0),
            report: WarehouseReport::default(),
        }
    }

    fn enter(&mut self, phase: Phase, now_s: f64, what: impl Into<String>) {
        self.phase = phase;
        self.phase_since_s = now_s;
        self.progress = ProgressMeter::new(now_s);
        let what = what.into();
        if !what.is_empty() {
            tracing::info!("warehouse: {what} at {now_s:.1} s");
            self.report.steps.push((now_s, what));
        }
    }

    /// The robot's distance from its centre to a crate's centre when the fork is in.
    fn dock_distance_m(&self, fork: &crate::config::ForkGeometry, side_m: f64) -> f64 {
        fork.tines_start_m + self.params.dock_depth_m + 0.5 * side_m
    }

    fn look_distance_m(&self, side_m: f64) -> f64 {
        0.5 * side_m + self.params.look_standoff_m
    }

    /// The crate's pose from the sightings since `since_s` no further than 1.5 m.
    fn measured(view: &WarehouseView, id: u32, since_s: f64) -> (Option<Pose2>, usize) {
        let poses: Vec<Pose2> = view
            .sightings
            .of(id)
            .iter()
            .filter(|s| s.time_s >= since_s && s.range_m <= 1.5)
            .map(|s| s.pose)
            .collect();
        (mean_crate_pose(&poses), poses.len())
    }

    /// The latest estimate of where crate `id` is: the mean of its last few sightings.
    fn latest(view: &WarehouseView, id: u32) -> Option<Pose2> {
        let all = view.sightings.of(id);
        let recent: Vec<Pose2> = all.iter().rev().take(8).map(|s| s.pose).collect();
        mean_crate_pose(&recent)
    }

    /// A plan to one of the places in front of the crate's faces (or the slot's), the face
    /// towards the robot first.
    fn approach(&self, centre: Pose2, from: [f64; 2], distance_m: f64, skip: usize) -> MissionStep {
        let faces = faces_towards(&centre, from);
        let candidates: Vec<Candidate> = faces
            .iter()
            .enumerate()
            .map(|(k, &face)| {
                let p = pose_facing([centre.x_m, centre.y_m], face, distance_m);
                Candidate {
                    point_m: [p.x_m, p.y_m],
                    // The nearer faces first; a face already tried last.
                    bonus_m: if k < skip { -5.0 } else { 0.3 * (3 - k) as f64 },
                }
            })
            .collect();
        MissionStep::Plan(PlanGoal::Choice(Choice::among(
            candidates,
            self.params.goal_reach_m,
        )))
    }

    fn fork_wait(
        wait: ForkWait,
        view: &WarehouseView,
        want: &ForkliftState,
        settle_s: f64,
        now_s: f64,
    ) -> Result<Option<(ForkWait, Option<u16>)>, String> {
        if let ForkliftState::Fault(fault) = view.fork_state {
            return Err(format!("the forklift faulted: {fault:?}"));
        }
        match wait {
            ForkWait::Moving if view.fork_state == want => Ok(Some((
                ForkWait::Settling {
                    since_s: now_s,
                    reading: view.fork_reading,
                },
                None,
            ))),
            ForkWait::Moving => Ok(None),
            ForkWait::Settling { since_s, reading } => {
                if now_s - since_s >= settle_s && view.fork_reading > reading {
                    Ok(Some((wait, Some(view.fork_load_permille.unwrap_or(0)))))
                } else {
                    Ok(None)
                }
            }
        }
    }

    fn turn_to(at: Pose2, heading: f64) -> MissionStep {
        MissionStep::Follow {
            waypoints: vec![Waypoint {
                x_m: at.x_m,
                y_m: at.y_m,
                heading_rad: Some(heading),
            }],
            mode: FollowMode::PointToPoint,
        }
    }

    fn drive_to(pose: Pose2, mode: FollowMode) -> MissionStep {
        MissionStep::Follow {
            waypoints: vec![Waypoint {
                x_m: pose.x_m,
                y_m: pose.y_m,
                heading_rad: (mode == FollowMode::PointToPoint).then_some(pose.theta_rad),
            }],
            mode,
        }
    }

    /// Straight back `distance_m` from `at`.
    fn back_out(at: Pose2, distance_m: f64) -> MissionStep {
        let (s, c) = at.theta_rad.sin_cos();
        let back = Pose2::new(
            at.x_m - distance_m * c,
            at.y_m - distance_m * s,
            at.theta_rad,
        );
        Self::drive_to(back, FollowMode::ForkMove)
    }

    fn stop() -> MissionStep {
        MissionStep::Follow {
            waypoints: Vec::new(),
            mode: FollowMode::PointToPoint,
        }
    }

    /// The slot the crate on the fork goes to: the next one not filled.
    fn slot_of(&self, _index: usize) -> Option<([f64; 2], usize)> {
        let k = self.placed.iter().filter(|p| **p).count();
        self.slots.get(k).copied()
    }

    fn all_found(&self, view: &WarehouseView) -> bool {
        self.crates
            .iter()
            .all(|c| view.sightings.of(c.id).len() >= self.params.found_sightings)
    }
}

impl MissionBehaviour for WarehouseMission {
    fn start(&mut self, start: Pose2) -> MissionStep {
        self.last_goal = Some(Waypoint {
            x_m: start.x_m,
            y_m: start.y_m,
            heading_rad: Some(start.theta_rad),
        });
        MissionStep::Hold
    }

    fn update(&mut self, inputs: &MissionInputs) -> MissionStep {
        let Some(view) = inputs.warehouse else {
            return MissionStep::Failed(
                "warehouse needs a world file with crates and a goal zone (--world FILE.ron) \
                 and a robot with a forklift"
                    .into(),
            );
        };
        if self.crates.is_empty() {
            let Some(zone) = view.task.goal_zone else {
                return MissionStep::Failed(
                    "warehouse needs the world file's goal_zone: where to stack".into(),
                );
            };
            if view.task.crates.is_empty() {
                return MissionStep::Failed("warehouse needs crates in the world file".into());
            }
            self.crates = view.task.crates.clone();
            self.placed = vec![false; self.crates.len()];
            self.report.crates = self
                .crates
                .iter()
                .map(|c| CrateRecord {
                    id: c.id,
                    ..CrateRecord::default()
                })
                .collect();
            let side = self.crates.iter().map(|c| c.side_m).fold(0.0, f64::max);
            let levels = stack_levels(view.fork.lift_height_m, side, self.params.stack_clearance_m);
            match stack_slots(
                [zone.x, zone.y],
                zone.size_m,
                side,
                self.params.stack_gap_m,
                levels,
                self.crates.len(),
            ) {
                Some(slots) => {
                    self.slots = slots;
                    // The same slots turned a quarter about the zone's centre: the row along
                    // y, for a zone the robot cannot reach across a row along x.
                    self.slots_along_y = self
                        .slots
                        .iter()
                        .map(|&(c, level)| {
                            ([zone.x - (c[1] - zone.y), zone.y + (c[0] - zone.x)], level)
                        })
                        .collect();
                }
                None => {
                    return MissionStep::Failed(format!(
                        "{} crates of {side:.2} m do not fit in the {:.2} m goal zone, {levels} \
                         high",
                        self.crates.len(),
                        zone.size_m
                    ));
                }
            }
            self.phase_since_s = inputs.now_s;
        }
        self.update_phase(inputs, &view)
    }

    fn answer(&mut self, answer: &PlanAnswer, now_s: f64) -> MissionStep {
        match self.phase {
            Phase::Exploring if !self.explored => self.explore.answer(answer, now_s),
            Phase::Inspect { .. } => {
                let planned = matches!(
                    answer.outcome,
                    PlanOutcome::Planned {
                        otherwise: false,
                        ..
                    }
                );
                if !planned {
                    self.retry = Some("no way to look at it".into());
                }
                MissionStep::Continue
            }
            Phase::ToCrate { .. } => match &answer.outcome {
                PlanOutcome::Planned { otherwise, .. } if !otherwise => MissionStep::Continue,
                PlanOutcome::Planned { .. } => {
                    self.retry = Some("no safe place in front of it".into());
                    MissionStep::Continue
                }
                PlanOutcome::Failed { error, .. } => {
                    self.retry = Some(format!("no path to a place in front of it: {error}"));
                    MissionStep::Continue
                }
            },
            Phase::ToSlot { index } => match &answer.outcome {
                PlanOutcome::Planned { otherwise, .. } if !otherwise => MissionStep::Continue,
                // Nothing placed yet: the row may still turn to run along y.
                _ if !self.row_turned && !self.placed.iter().any(|p| *p) => {
                    self.row_turned = true;
                    std::mem::swap(&mut self.slots, &mut self.slots_along_y);
                    self.retry = Some("the goal zone cannot be reached across x".into());
                    MissionStep::Continue
                }
                PlanOutcome::Planned { .. } | PlanOutcome::Failed { .. } => {
                    let id = self.crates.get(index).map_or(0, |c| c.id);
                    let to = "its slot in the goal zone";
                    let error = match &answer.outcome {
                        PlanOutcome::Failed { error, .. } => format!(": {error}"),
                        _ => String::new(),
                    };
                    MissionStep::Failed(format!("crate {id}: no path to {to}{error}"))
                }
            },
            _ => MissionStep::Continue,
        }
    }

    fn backed_off(&mut self, now_s: f64) -> Option<MissionStep> {
        match self.phase {
            Phase::Exploring if !self.explored => self.explore.backed_off(now_s),
            _ => None,
        }
    }

    fn goal(&self) -> Option<Waypoint> {
        self.last_goal
    }

    fn report(&self) -> Option<serde_json::Value> {
        serde_json::to_value(&self.report).ok()
    }
}
