//! The progress a trip sends with every poll (`PlanRequest::trip_progress`) is its running
//! trip report: never decreasing from poll to poll, and at the last poll what the report says
//! at the end minus what happened after that poll.

use std::sync::Arc;

use ems_api::{
    CostSplit, PlanRequest, PlanResponse, PlanRule, PlanningMode, PlfSource, RuleSource,
    SolverInfo, StageCost, TripProgress,
};
use ems_onboard::{ControllerConfig, Rule, SocGuards};
use ems_plant::{Plant, PlantState};
use ems_trip::{LogicalTime, PlanSource, TripProbe, TripSpec};
use hess_model::BusModel;

/// Seconds a plan of [`Scripted`] may be followed: half the poll period, so the bus falls back
/// between plans.
const VALID_FOR_S: f64 = 30.0;

/// What [`Scripted`] answers to one poll.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Answer {
    /// A plan the bus installs.
    Good,
    /// A plan the bus refuses (a NaN in its SC power reference).
    Spoiled,
    /// Nothing.
    Silent,
}

/// Answers the `i`-th poll with `script[i % len]`, at once (the answer is taken in the same
/// tick), and keeps every request it was sent with what it answered.
struct Scripted {
    script: Vec<Answer>,
    demand_w: f64,
    pending: Option<Arc<PlanResponse>>,
    polls: Vec<(PlanRequest, Answer)>,
}

fn plan(position_s: f64, demand_w: f64, spoiled: bool) -> PlanResponse {
    let n = VALID_FOR_S as usize;
    let mut p_sc = vec![0.0; n];
    if spoiled {
        p_sc[n / 2] = f64::NAN;
    }
    PlanResponse {
        plan_id: format!("p-{position_s}"),
        issued_at: "2014-11-03T00:00:00Z".into(),
        route_version: 1,
        valid_for_s: VALID_FOR_S,
        dt_s: 1.0,
        start_position_s: position_s,
        predicted_plf: 0.5,
        plf_model: "test".into(),
        plf_source: PlfSource::Predicted,
        model_version: 1,
        p_demand_ref_w: vec![demand_w; n],
        p_bat_ref_w: vec![demand_w; n],
        p_sc_ref_w: p_sc,
        soc_sc_ref: Vec::new(),
        rule: Some(PlanRule {
            rule: Rule::DEFAULT,
            r2: 0.9,
            guards: SocGuards::DEFAULT,
        }),
        rule_source: RuleSource::Fitted,
        cost: CostSplit {
            split: StageCost {
                aging_usd: 0.0,
                electric_usd: 0.0,
                penalty_usd: 0.0,
            },
            total_usd: 0.0,
            value_at_start_usd: 0.0,
        },
        solver: SolverInfo {
            mode: PlanningMode::Shared,
            soc_sc_points: 1,
            control_levels: 1,
            horizon_steps: n,
            solve_ms: 0.0,
            rollout_ms: 0.0,
            table_reused: false,
            plf_planned: 0.5,
            soh_planned: 1.0,
            soc_bat_planned: 0.6,
            soc_sc_target: 0.8,
        },
    }
}

impl PlanSource for Scripted {
    type Error = std::convert::Infallible;

    fn request(
        &mut self,
        request: &PlanRequest,
    ) -> impl std::future::Future<Output = Result<(), Self::Error>> + Send {
        let answer = self.script[self.polls.len() % self.script.len()];
        self.pending = match answer {
            Answer::Silent => None,
            a => Some(Arc::new(plan(
                request.position_s,
                self.demand_w,
                a == Answer::Spoiled,
            ))),
        };
        self.polls.push((request.clone(), answer));
        std::future::ready(Ok(()))
    }

    fn take(&mut self) -> Option<Arc<PlanResponse>> {
        self.pending.take()
    }
}

fn spec(first_step: usize, last_step: usize) -> TripSpec {
    TripSpec {
        bus_id: "bus-1".into(),
        route_id: "flat".into(),
        trip_start: "2014-11-03T08:00:00+08:00".into(),
        soh: 1.0,
        observed_plf: None,
        soc_sc_target: 0.8,
        first_step,
        last_step,
        dt_s: 1.0,
        poll_every_steps: 60,
        controller: ControllerConfig::default(),
        route_version: None,
        route_steps: None,
    }
}

/// Seconds of `spans` (`[start, end)`, s) from `from_s` on.
fn seconds_from(spans: &[[f64; 2]], from_s: f64) -> f64 {
    spans
        .iter()
        .map(|[a, b]| (b - a.max(from_s)).max(0.0))
        .sum()
}

#[test]
fn progress_grows_poll_by_poll_and_the_last_poll_agrees_with_the_report() {
    let demand_w = 20_000.0;
    // A trip joined under way (first step 100), long enough for every answer to come up twice.
    let (first, last) = (100, 100 + 60 * 8 + 20);
    let actual = vec![demand_w; last];
    let model = BusModel::default();
    let q_loss = model.cost.aging().q_loss_from_soh(1.0);
    let mut plant = Plant::new(model, PlantState::TRIP_START, q_loss, 1.0).recording();
    let mut source = Scripted {
        script: vec![Answer::Good, Answer::Spoiled, Answer::Silent, Answer::Good],
        demand_w,
        pending: None,
        polls: Vec::new(),
    };
    let spec = spec(first, last);
    let log = ems_trip::run_ready(ems_trip::drive(
        &spec,
        &actual,
        &mut plant,
        &mut source,
        &mut LogicalTime,
        &TripProbe::default(),
    ))
    .unwrap();

    let polls = &source.polls;
    assert_eq!(polls.len(), 9);
    let progress: Vec<TripProgress> = polls
        .iter()
        .map(|(r, _)| r.trip_progress.expect("every poll carries its progress"))
        .collect();
    assert_eq!(
        progress[0],
        TripProgress {
            fallback_s: 0.0,
            rejected_plans: 0,
            plans_installed: 0,
            cost_usd: 0.0
        },
        "nothing has happened before the first poll"
    );
    // The trip did fall back, refuse and install plans, and cost something: the counters moved.
    assert!(log.fallback_s > 0.0 && log.rejected_plans.total() > 0 && log.plans_installed > 0);
    let series = plant.series().unwrap();
    for (i, ((req, _), p)) in polls.iter().zip(&progress).enumerate() {
        let driven_s = req.position_s - first as f64;
        assert!(
            p.fallback_s <= driven_s,
            "poll {i}: {p:?} after {driven_s} s"
        );
        // The cost so far is the plant's cumulative cost after the step before the poll.
        let steps_driven = driven_s as usize;
        let plant_cost = match steps_driven {
            0 => 0.0,
            n => series.cumulative_cost_usd[n - 1],
        };
        assert_eq!(p.cost_usd, plant_cost, "poll {i}");
        if i > 0 {
            let q = &progress[i - 1];
            assert!(
                p.fallback_s >= q.fallback_s
                    && p.rejected_plans >= q.rejected_plans
                    && p.plans_installed >= q.plans_installed
                    && p.cost_usd > q.cost_usd,
                "poll {i} went back: {q:?} then {p:?}"
            );
        }
    }
    // Every answer given before a poll shows in its progress (each is taken in its poll's tick).
    for (i, p) in progress.iter().enumerate() {
        let before = &polls[..i];
        let good = before.iter().filter(|(_, a)| *a == Answer::Good).count() as u64;
        let spoiled = before.iter().filter(|(_, a)| *a == Answer::Spoiled).count() as u64;
        assert_eq!(
            (p.plans_installed, p.rejected_plans),
            (good, spoiled),
            "poll {i}"
        );
    }

    // The report at the end: the last poll's progress plus what happened after it.
    let report_cost = plant.trip_cost(0.8, hess_model::SETTLEMENT_POWER_W).cost;
    let (last_req, last_answer) = polls.last().unwrap();
    let at = last_req.position_s;
    let p = progress.last().unwrap();
    let installed_after = log
        .plans_installed_at_s
        .iter()
        .filter(|t| **t >= at)
        .count() as u64;
    assert_eq!(installed_after, u64::from(*last_answer == Answer::Good));
    assert_eq!(log.plans_installed, p.plans_installed + installed_after);
    let rejected_after = u64::from(*last_answer == Answer::Spoiled);
    assert_eq!(
        log.rejected_plans.total(),
        p.rejected_plans + rejected_after
    );
    let fallback_after = seconds_from(&log.fallback_spans_s, at);
    assert!((log.fallback_s - (p.fallback_s + fallback_after)).abs() < 1e-9);
    assert!(p.fallback_s <= log.fallback_s);
    assert!(p.cost_usd < report_cost.total_usd());
    assert_eq!(
        report_cost.total_usd(),
        *series.cumulative_cost_usd.last().unwrap()
    );
    // The last poll's plan is followed to the end (20 s < 30 s valid): no fallback after it.
    assert_eq!(*last_answer, Answer::Good);
    assert_eq!(fallback_after, 0.0);
    assert_eq!(
        log.fallback_s, p.fallback_s,
        "nothing fell back after the last poll"
    );
}
