//! The warehouse mission's steps: each phase's update, and the picks and places they start.

use super::{ForkWait, Phase, WarehouseMission};
use crate::algorithms::forklift::{ForkliftCommand, ForkliftState};
use crate::algorithms::warehouse::{faces_towards, free_share, pose_facing};
use crate::components::{FollowMode, Waypoint};
use crate::geometry::Pose2;
use crate::missions::plan_request::{Candidate, Choice, PlanGoal};
use crate::missions::{MissionBehaviour, MissionInputs, MissionStep, WarehouseView};

impl WarehouseMission {
    pub(super) fn update_phase(
        &mut self,
        inputs: &MissionInputs,
        view: &WarehouseView,
    ) -> MissionStep {
        let now_s = inputs.now_s;
        let at = inputs.estimate;
        let p = self.params;
        let timed_out = now_s - self.phase_since_s > p.step_timeout_s;
        self.note_found(view, now_s);
        // A leg is judged by its progress along the path, not by its length in time.
        let stalled = {
            let to_go = inputs.remaining_path_m.unwrap_or(f64::INFINITY);
            if to_go.is_finite() {
                self.progress.observe(to_go, inputs.path_id, now_s);
            }
            self.progress.stalled_for_s(now_s) > inputs.planner.replan.progress_timeout_s
        };
        match self.phase {
            Phase::TareRaise(wait) => {
                if wait == ForkWait::Moving && now_s == self.phase_since_s {
                    return MissionStep::Fork(ForkliftCommand::Raise);
                }
                match Self::fork_wait(wait, view, &ForkliftState::Raised, p.settle_s, now_s) {
                    Err(e) => MissionStep::Failed(e),
                    Ok(Some((_, Some(load)))) => {
                        self.empty_load = Some(load);
                        self.report.empty_load_permille = Some(load);
                        self.enter(
                            Phase::TareLower(ForkWait::Moving),
                            now_s,
                            format!("empty fork weighed: load {load} per-mille"),
                        );
                        MissionStep::Fork(ForkliftCommand::Lower)
                    }
                    Ok(Some((w, None))) => {
                        self.phase = Phase::TareRaise(w);
                        MissionStep::Continue
                    }
                    Ok(None) if timed_out => MissionStep::Failed("the fork never rose".into()),
                    Ok(None) => MissionStep::Continue,
                }
            }
            Phase::TareLower(wait) => {
                match Self::fork_wait(wait, view, &ForkliftState::Lowered, 0.0, now_s) {
                    Err(e) => MissionStep::Failed(e),
                    Ok(Some((_, Some(_)))) => {
                        self.enter(Phase::Exploring, now_s, "exploring for the crates");
                        self.explore.start(at)
                    }
                    Ok(Some((w, None))) => {
                        self.phase = Phase::TareLower(w);
                        MissionStep::Continue
                    }
                    Ok(None) => MissionStep::Continue,
                }
            }
            Phase::Exploring => {
                let Some(map) = inputs.map else {
                    return MissionStep::Failed(
                        "warehouse needs the map SLAM builds (--estimator slam)".into(),
                    );
                };
                // Done when every crate is found and the map knows the goal zone (the
                // planner plans only through known cells).
                let zone_known = view
                    .task
                    .goal_zone
                    .is_some_and(|z| free_share(map, [z.x, z.y], z.size_m) >= p.zone_free_share);
                if self.all_found(view) && zone_known {
                    self.report.all_found_s = Some(now_s);
                    self.enter(
                        Phase::Next,
                        now_s,
                        "every crate found, the goal zone mapped",
                    );
                    return Self::stop();
                }
                if self.explored && !zone_known && self.all_found(view) {
                    return MissionStep::Failed(
                        "explored the whole map without seeing the goal zone free".into(),
                    );
                }
                // Something crate-sized nearby that no tag has named yet: look at it now.
                let radius = if self.explored {
                    f64::INFINITY
                } else {
                    p.inspect_radius_m
                };
                // Looked for twice a second: a flood fill of the map.
                if now_s - self.candidates_looked_for_s >= 0.5 || self.explored {
                    self.candidates_looked_for_s = now_s;
                    if let Some(point) = self.candidate_to_inspect(map, view, inputs, radius) {
                        return self.inspect(point, at, now_s);
                    }
                }
                if self.explored {
                    return MissionStep::Failed(format!(
                        "explored the whole map and looked at {} crate-sized things without \
                         finding crates {}",
                        self.looked_at.len(),
                        self.missing(view)
                    ));
                }
                let step = self.explore.update(inputs);
                let done =
                    matches!(step, MissionStep::Succeeded) || self.explore.is_returning_home();
                match step {
                    MissionStep::Failed(reason) => MissionStep::Failed(format!(
                        "exploring for crates {}: {reason}",
                        self.missing(view)
                    )),
                    _ if done => {
                        // No frontier left: the crate-sized things further away next.
                        self.explored = true;
                        self.enter(Phase::Exploring, now_s, "explored: looking at what is left");
                        Self::stop()
                    }
                    step => step,
                }
            }
            Phase::Inspect { point } => {
                if inputs.path_finished() {
                    let heading = (point[1] - at.y_m).atan2(point[0] - at.x_m);
                    self.enter(Phase::InspectFace { point }, now_s, "");
                    return Self::turn_to(at, heading);
                }
                if self.retry.take().is_some() || stalled {
                    return self.end_inspection(point, now_s);
                }
                MissionStep::Continue
            }
            Phase::InspectFace { point } => {
                if inputs.path_finished() {
                    self.enter(
                        Phase::InspectLook {
                            point,
                            since_s: now_s,
                        },
                        now_s,
                        "",
                    );
                    return Self::stop();
                }
                if timed_out {
                    return self.end_inspection(point, now_s);
                }
                MissionStep::Continue
            }
            Phase::InspectLook { point, since_s } => {
                if now_s - since_s >= p.inspect_time_s || self.all_found(view) {
                    return self.end_inspection(point, now_s);
                }
                MissionStep::Continue
            }
            Phase::Next => {
                // The nearest crate not yet placed.
                let next = self
                    .crates
                    .iter()
                    .enumerate()
                    .filter(|(k, _)| !self.placed[*k])
                    .filter_map(|(k, c)| {
                        Self::latest(view, c.id).map(|pose| (k, pose.distance_to(&at)))
                    })
                    .min_by(|a, b| a.1.total_cmp(&b.1));
                let Some((index, _)) = next else {
                    self.enter(Phase::Done, now_s, "every crate stacked");
                    return MissionStep::Succeeded;
                };
                self.faces_tried = 0;
                self.begin_pick(index, view, at, now_s)
            }
            Phase::ToCrate { index } => {
                if let Some(why) = self.retry.take() {
                    return self.retry_pick(index, view, at, now_s, &why);
                }
                if inputs.path_finished() {
                    let Some(centre) = Self::latest(view, self.crates[index].id) else {
                        return MissionStep::Failed("lost the crate".into());
                    };
                    let heading = (centre.y_m - at.y_m).atan2(centre.x_m - at.x_m);
                    self.enter(Phase::FaceCrate { index }, now_s, "");
                    return Self::turn_to(at, heading);
                }
                if inputs.plan.refreshed && !inputs.plan.path_safe && inputs.path_id > 0 {
                    return self.begin_pick(index, view, at, now_s);
                }
                if stalled {
                    return self.retry_pick(index, view, at, now_s, "no progress towards it");
                }
                MissionStep::Continue
            }
            Phase::FaceCrate { index } => {
                if inputs.path_finished() {
                    self.enter(
                        Phase::LookAtCrate {
                            index,
                            since_s: now_s,
                            lined_up: false,
                        },
                        now_s,
                        "",
                    );
                    return Self::stop();
                }
                MissionStep::Continue
            }
            Phase::LookAtCrate {
                index,
                since_s,
                lined_up,
            } => {
                let spec = self.crates[index];
                let (pose, n) = Self::measured(view, spec.id, since_s);
                if now_s - since_s < p.look_time_s || n < p.min_look_sightings {
                    if now_s - since_s > 5.0 {
                        return self.retry_pick(index, view, at, now_s, "its tag was not seen");
                    }
                    return MissionStep::Continue;
                }
                let Some(pose) = pose else {
                    return MissionStep::Continue;
                };
                self.target = Some(pose);
                self.report.crates[index].measured = Some([pose.x_m, pose.y_m, pose.theta_rad]);
                let centre = [pose.x_m, pose.y_m];
                let face = faces_towards(&pose, [at.x_m, at.y_m])[0];
                if lined_up {
                    // The fork in, square to the face seen now.
                    let dock =
                        pose_facing(centre, face, self.dock_distance_m(&view.fork, spec.side_m));
                    self.enter(
                        Phase::ForkIn { index, centre },
                        now_s,
                        format!(
                            "fork in under crate {} at ({:.2}, {:.2})",
                            spec.id, centre[0], centre[1]
                        ),
                    );
                    return Self::drive_to(dock, FollowMode::ForkMove);
                }
                let line_up = pose_facing(centre, face, self.look_distance_m(spec.side_m));
                self.enter(Phase::LineUpCrate { index, centre }, now_s, "");
                Self::drive_to(line_up, FollowMode::PointToPoint)
            }
            Phase::LineUpCrate { index, .. } => {
                if inputs.path_finished() {
                    self.enter(
                        Phase::LookAtCrate {
                            index,
                            since_s: now_s,
                            lined_up: true,
                        },
                        now_s,
                        "",
                    );
                    return Self::stop();
                }
                if timed_out {
                    return self.retry_pick(index, view, at, now_s, "could not line up");
                }
                MissionStep::Continue
            }
            Phase::ForkIn { index, centre } => {
                if inputs.path_finished() {
                    self.report.crates[index].attempts += 1;
                    let local = at.to_local(centre[0], centre[1]);
                    self.carried_offset = Some(local);
                    self.enter(
                        Phase::Lift {
                            index,
                            wait: ForkWait::Moving,
                        },
                        now_s,
                        "",
                    );
                    return MissionStep::Fork(ForkliftCommand::Raise);
                }
                if timed_out {
                    return self.retry_pick(index, view, at, now_s, "the fork did not get in");
                }
                MissionStep::Continue
            }
            Phase::Lift { index, wait } => {
                match Self::fork_wait(wait, view, &ForkliftState::Raised, p.settle_s, now_s) {
                    Err(e) => MissionStep::Failed(e),
                    Ok(Some((_, Some(load)))) => {
                        let empty = self.empty_load.unwrap_or(0);
                        let id = self.crates[index].id;
                        if load >= empty.saturating_add(p.min_payload_permille) {
                            self.report.crates[index].picked_s = Some(now_s);
                            self.report.crates[index].load_permille = Some(load);
                            self.enter(
                                Phase::BackOutLoaded { index },
                                now_s,
                                format!("crate {id} on the fork (load {load} per-mille)"),
                            );
                            // Straight back out first: where the crate stood is still in the
                            // guard's memory (the lidar cannot see that close).
                            return Self::back_out(at, p.back_out_m);
                        }
                        self.report.failed_picks += 1;
                        self.enter(
                            Phase::Release {
                                index,
                                wait: ForkWait::Moving,
                            },
                            now_s,
                            format!(
                                "crate {id} not on the fork (load {load}, empty {empty} \
                                 per-mille): lowering, backing out"
                            ),
                        );
                        MissionStep::Fork(ForkliftCommand::Lower)
                    }
                    Ok(Some((w, None))) => {
                        self.phase = Phase::Lift { index, wait: w };
                        MissionStep::Continue
                    }
                    Ok(None) => MissionStep::Continue,
                }
            }
            Phase::Release { index, wait } => {
                match Self::fork_wait(wait, view, &ForkliftState::Lowered, 0.0, now_s) {
                    Err(e) => MissionStep::Failed(e),
                    Ok(Some((_, Some(_)))) => {
                        self.enter(Phase::BackOutEmpty { index }, now_s, "");
                        Self::back_out(at, p.back_out_m)
                    }
                    Ok(Some((w, None))) => {
                        self.phase = Phase::Release { index, wait: w };
                        MissionStep::Continue
                    }
                    Ok(None) => MissionStep::Continue,
                }
            }
            Phase::BackOutEmpty { index } => {
                if inputs.path_finished() || timed_out {
                    return self.retry_pick(index, view, at, now_s, "the crate was not lifted");
                }
                MissionStep::Continue
            }
            Phase::BackOutLoaded { index } => {
                if inputs.path_finished() || timed_out {
                    self.enter(Phase::ToSlot { index }, now_s, "");
                    return self.plan_to_slot(index, at);
                }
                MissionStep::Continue
            }
            Phase::ToSlot { index } => {
                if let Some(why) = self.retry.take() {
                    tracing::info!("warehouse: {why}: the row of stacks turned to run along y");
                    return self.plan_to_slot(index, at);
                }
                if inputs.path_finished() {
                    let Some((slot, _)) = self.slot_of(index) else {
                        return MissionStep::Failed("no slot left in the goal zone".into());
                    };
                    let heading = (slot[1] - at.y_m).atan2(slot[0] - at.x_m);
                    self.enter(Phase::FaceSlot { index }, now_s, "");
                    return Self::turn_to(at, heading);
                }
                if inputs.plan.refreshed && !inputs.plan.path_safe && inputs.path_id > 0 {
                    return self.plan_to_slot(index, at);
                }
                if stalled {
                    return MissionStep::Failed(format!(
                        "crate {}: no progress towards the goal zone for {:.0} s",
                        self.crates[index].id, inputs.planner.replan.progress_timeout_s
                    ));
                }
                MissionStep::Continue
            }
            Phase::FaceSlot { index } => {
                if !inputs.path_finished() {
                    return MissionStep::Continue;
                }
                let Some((slot, _)) = self.slot_of(index) else {
                    return MissionStep::Failed("no slot left in the goal zone".into());
                };
                // Line up so that the carried crate's centre comes over the slot: the robot
                // on the line from the slot through where it stands, the crate's offset back.
                let heading = (slot[1] - at.y_m).atan2(slot[0] - at.x_m);
                let oy = self.carried_offset.map_or(0.0, |o| o.1);
                let side = self.crates[index].side_m;
                let standoff = self.look_distance_m(side);
                let (s, c) = heading.sin_cos();
                let line_up = Pose2::new(
                    slot[0] - standoff * c + oy * s,
                    slot[1] - standoff * s - oy * c,
                    heading,
                );
                self.enter(Phase::LineUpSlot { index }, now_s, "");
                Self::drive_to(line_up, FollowMode::PointToPoint)
            }
            Phase::LineUpSlot { index } => {
                if !inputs.path_finished() {
                    if timed_out {
                        return MissionStep::Failed("could not line up on the slot".into());
                    }
                    return MissionStep::Continue;
                }
                let Some((slot, level)) = self.slot_of(index) else {
                    return MissionStep::Failed("no slot left in the goal zone".into());
                };
                let (ox, oy) = self.carried_offset.unwrap_or((0.2, 0.0));
                let heading = at.theta_rad;
                let (s, c) = heading.sin_cos();
                let put = Pose2::new(
                    slot[0] - ox * c + oy * s,
                    slot[1] - ox * s - oy * c,
                    heading,
                );
                self.report.crates[index].slot = Some((slot, level));
                self.enter(
                    Phase::SlotIn { index },
                    now_s,
                    format!(
                        "crate {} in over its slot ({:.2}, {:.2}), level {level}",
                        self.crates[index].id, slot[0], slot[1]
                    ),
                );
                Self::drive_to(put, FollowMode::ForkMove)
            }
            Phase::SlotIn { index } => {
                if inputs.path_finished() {
                    self.enter(
                        Phase::PutDown {
                            index,
                            wait: ForkWait::Moving,
                        },
                        now_s,
                        "",
                    );
                    return MissionStep::Fork(ForkliftCommand::Lower);
                }
                if timed_out {
                    return MissionStep::Failed("the crate did not get over its slot".into());
                }
                MissionStep::Continue
            }
            Phase::PutDown { index, wait } => {
                match Self::fork_wait(wait, view, &ForkliftState::Lowered, p.settle_s, now_s) {
                    Err(e) => MissionStep::Failed(e),
                    Ok(Some((_, Some(load)))) => {
                        let id = self.crates[index].id;
                        let empty = self.empty_load.unwrap_or(0);
                        let still = load >= empty.saturating_add(p.min_payload_permille);
                        if still {
                            return MissionStep::Failed(format!(
                                "crate {id}: the fork still carries a load ({load} per-mille) \
                                 lowered"
                            ));
                        }
                        self.placed[index] = true;
                        self.report.crates[index].placed_s = Some(now_s);
                        self.enter(
                            Phase::BackOutPlaced { index },
                            now_s,
                            format!("crate {id} put down"),
                        );
                        Self::back_out(at, p.back_out_m)
                    }
                    Ok(Some((w, None))) => {
                        self.phase = Phase::PutDown { index, wait: w };
                        MissionStep::Continue
                    }
                    Ok(None) => MissionStep::Continue,
                }
            }
            Phase::BackOutPlaced { .. } => {
                if inputs.path_finished() || timed_out {
                    self.last_goal = Some(Waypoint {
                        x_m: at.x_m,
                        y_m: at.y_m,
                        heading_rad: Some(at.theta_rad),
                    });
                    self.enter(Phase::Next, now_s, "");
                    return Self::stop();
                }
                MissionStep::Continue
            }
            Phase::Done => MissionStep::Succeeded,
        }
    }

    /// Plan to the crate from the face towards the robot, skipping faces already tried.
    pub(super) fn begin_pick(
        &mut self,
        index: usize,
        view: &WarehouseView,
        at: Pose2,
        now_s: f64,
    ) -> MissionStep {
        let spec = self.crates[index];
        let Some(centre) = Self::latest(view, spec.id) else {
            return MissionStep::Failed(format!("crate {}: never seen", spec.id));
        };
        self.enter(
            Phase::ToCrate { index },
            now_s,
            format!(
                "to crate {} at ({:.2}, {:.2})",
                spec.id, centre.x_m, centre.y_m
            ),
        );
        let look = self.look_distance_m(spec.side_m);
        if self.faces_tried == 0 {
            // Standing in front of a face already (a crate found from where it stands): no
            // leg to plan, only the turn to face it.
            let face = faces_towards(&centre, [at.x_m, at.y_m])[0];
            let stand = pose_facing([centre.x_m, centre.y_m], face, look);
            if stand.distance_to(&at) <= self.params.goal_reach_m {
                let heading = (centre.y_m - at.y_m).atan2(centre.x_m - at.x_m);
                self.enter(Phase::FaceCrate { index }, now_s, "");
                return Self::turn_to(at, heading);
            }
        }
        self.approach(centre, [at.x_m, at.y_m], look, self.faces_tried)
    }

    pub(super) fn retry_pick(
        &mut self,
        index: usize,
        view: &WarehouseView,
        at: Pose2,
        now_s: f64,
        why: &str,
    ) -> MissionStep {
        let spec = self.crates[index];
        self.faces_tried += 1;
        if self.faces_tried as u32 >= self.params.max_pick_attempts {
            return MissionStep::Failed(format!(
                "crate {}: {why}, {} approaches tried",
                spec.id, self.faces_tried
            ));
        }
        let what = format!("crate {}: {why}; trying a new approach", spec.id);
        tracing::info!("warehouse: {what} at {now_s:.1} s");
        self.report.steps.push((now_s, what));
        self.begin_pick(index, view, at, now_s)
    }

    /// A plan to a place in front of the crate's slot, across the row of stacks (±y while
    /// the stacks stand side by side along x, ±x once the row is turned), so that the crate
    /// on the fork never passes over a neighbouring stack.
    pub(super) fn plan_to_slot(&mut self, index: usize, at: Pose2) -> MissionStep {
        let Some((slot, _)) = self.slot_of(index) else {
            return MissionStep::Failed("no slot left in the goal zone".into());
        };
        let distance = self.look_distance_m(self.crates[index].side_m) + 0.04;
        let across = if self.row_turned {
            [1.0, 0.0]
        } else {
            [0.0, 1.0]
        };
        let candidates: Vec<Candidate> = [1.0, -1.0]
            .iter()
            .map(|side| {
                let point_m = [
                    slot[0] + side * distance * across[0],
                    slot[1] + side * distance * across[1],
                ];
                // The robot's own side of the row a little first.
                let near = (point_m[0] - at.x_m).hypot(point_m[1] - at.y_m)
                    < (slot[0] - at.x_m).hypot(slot[1] - at.y_m);
                Candidate {
                    point_m,
                    bonus_m: if near { 0.3 } else { 0.0 },
                }
            })
            .collect();
        MissionStep::Plan(PlanGoal::Choice(Choice::among(
            candidates,
            self.params.goal_reach_m,
        )))
    }
}
