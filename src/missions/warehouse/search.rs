//! The warehouse mission's search: which crates are found, and the crate-sized things in the
//! map it goes to look at.

use super::{Phase, WarehouseMission};
use crate::algorithms::warehouse::crate_candidates;
use crate::geometry::Pose2;
use crate::missions::plan_request::{Candidate, Choice, PlanGoal};
use crate::missions::{MissionInputs, MissionStep, WarehouseView};

impl WarehouseMission {
    pub(super) fn note_found(&mut self, view: &WarehouseView, now_s: f64) {
        for (k, c) in self.crates.iter().enumerate() {
            if self.report.crates[k].found_s.is_none()
                && view.sightings.of(c.id).len() >= self.params.found_sightings
            {
                self.report.crates[k].found_s = Some(now_s);
                let what = format!("crate {} found", c.id);
                tracing::info!("warehouse: {what} at {now_s:.1} s");
                self.report.steps.push((now_s, what));
            }
        }
    }

    /// The ids of the crates not found yet.
    pub(super) fn missing(&self, view: &WarehouseView) -> String {
        self.crates
            .iter()
            .filter(|c| view.sightings.of(c.id).len() < self.params.found_sightings)
            .map(|c| c.id.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The nearest crate-sized blob of the map within `radius_m` that is not a found crate,
    /// not in the goal zone and not looked at yet.
    pub(super) fn candidate_to_inspect(
        &self,
        map: &crate::map::OccupancyGrid,
        view: &WarehouseView,
        inputs: &MissionInputs,
        radius_m: f64,
    ) -> Option<[f64; 2]> {
        const SAME_M: f64 = 0.3;
        let at = [inputs.estimate.x_m, inputs.estimate.y_m];
        let known: Vec<Pose2> = self
            .crates
            .iter()
            .filter_map(|c| Self::latest(view, c.id))
            .collect();
        let zone = view.task.goal_zone;
        crate_candidates(map, self.params.candidate_max_extent_m, 2)
            .into_iter()
            .filter(|c| {
                !known
                    .iter()
                    .any(|k| (k.x_m - c[0]).hypot(k.y_m - c[1]) < SAME_M)
                    && !self
                        .looked_at
                        .iter()
                        .any(|l| (l[0] - c[0]).hypot(l[1] - c[1]) < SAME_M)
                    && !zone.is_some_and(|z| {
                        (c[0] - z.x).abs() <= 0.5 * z.size_m && (c[1] - z.y).abs() <= 0.5 * z.size_m
                    })
            })
            .map(|c| (c, (c[0] - at[0]).hypot(c[1] - at[1])))
            .filter(|(_, d)| *d <= radius_m)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(c, _)| c)
    }

    /// Plan to a place `inspect_distance_m` from the blob at `point`, on the robot's side
    /// first (eight directions around it).
    pub(super) fn inspect(&mut self, point: [f64; 2], at: Pose2, now_s: f64) -> MissionStep {
        self.enter(
            Phase::Inspect { point },
            now_s,
            format!(
                "looking at something crate-sized at ({:.2}, {:.2})",
                point[0], point[1]
            ),
        );
        let towards = (at.y_m - point[1]).atan2(at.x_m - point[0]);
        let d = self.params.inspect_distance_m;
        let candidates: Vec<Candidate> = (0..8)
            .map(|k| {
                let a = towards + f64::from(k) * std::f64::consts::FRAC_PI_4;
                let off = crate::geometry::wrap_angle(a - towards).abs();
                Candidate {
                    point_m: [point[0] + d * a.cos(), point[1] + d * a.sin()],
                    bonus_m: 0.5 * (std::f64::consts::PI - off),
                }
            })
            .collect();
        MissionStep::Plan(PlanGoal::Choice(Choice::among(
            candidates,
            self.params.goal_reach_m,
        )))
    }

    /// Done looking at `point` (seen, or no way there): back to exploring.
    pub(super) fn end_inspection(&mut self, point: [f64; 2], now_s: f64) -> MissionStep {
        self.looked_at.push(point);
        self.explore.resume(now_s);
        self.enter(Phase::Exploring, now_s, "");
        Self::stop()
    }
}
