//! The cloud in process: the planning pipeline (`ems-plan`) answering the trip loop's polls
//! directly, as the proposed strategy's plan source. The answers are the same wire values the
//! cloud sends ([`ems_plan::Planned::response`]), so a simulated trip and a trip driven over
//! HTTP install the same plans through the same check.

use std::sync::Arc;

use ems_api::{PlanRequest, PlanResponse, PlanRule, PlfSource, RuleSource};
use ems_plan::{
    BusState, PlanError, PlanInput, PlanMeta, Planner, PlanningMode, Route, SolvedTable,
    TableCondition, TableSource,
};
use ems_trip::PlanSource;

/// The planner of one simulated trip.
#[derive(Debug)]
pub struct InProcessCloud<'a> {
    planner: &'a Planner,
    route: &'a Route,
    predicted_plf: f64,
    /// The full-trip table of the predicted condition (shared mode), solved once.
    shared: Option<SolvedTable>,
    /// The last fitted rule, kept when a horizon's fit is singular (as the cloud does per bus).
    previous_rule: Option<PlanRule>,
    ready: Option<Arc<PlanResponse>>,
    plans: usize,
}

impl<'a> InProcessCloud<'a> {
    /// A cloud planning `route` for `predicted_plf`; in shared mode the full-trip table of
    /// `condition` is solved now (the condition's PLF is the predicted one).
    pub fn new(
        planner: &'a Planner,
        route: &'a Route,
        condition: TableCondition,
    ) -> Result<Self, PlanError> {
        let shared = match planner.config().mode {
            PlanningMode::Shared => Some(planner.solve_full_trip(route, condition)?),
            PlanningMode::Receding => None,
        };
        Ok(Self {
            planner,
            route,
            predicted_plf: condition.plf,
            shared,
            previous_rule: None,
            ready: None,
            plans: 0,
        })
    }

    /// Plans answered so far.
    pub fn plans(&self) -> usize {
        self.plans
    }

    fn answer(&mut self, req: &PlanRequest) -> Result<PlanResponse, PlanError> {
        let dt_s = self.planner.config().dp.dt_s;
        let (plf, plf_source) = match req.observed_plf {
            Some(p) => (p, PlfSource::Observed),
            None => (self.predicted_plf, PlfSource::Predicted),
        };
        let input = PlanInput {
            route: self.route,
            start_step: (req.position_s / dt_s).floor() as usize,
            state: BusState {
                soc_bat: req.soc_bat,
                soc_sc: req.soc_sc,
                soh: req.soh,
            },
            soc_sc_target: req.soc_sc_target.unwrap_or(ems_api::DEFAULT_SOC_SC_TARGET),
            plf,
            previous_rule: self.previous_rule,
        };
        let source = match &self.shared {
            Some(table) => TableSource::Table(table),
            None => TableSource::Receding,
        };
        let planned = self.planner.plan(&input, source)?;
        if planned.rule_source == RuleSource::Fitted {
            self.previous_rule = planned.rule;
        }
        self.plans += 1;
        Ok(planned.response(
            self.planner,
            PlanMeta {
                plan_id: format!("in-process-{}", self.plans),
                issued_at: String::new(),
                predicted_plf: self.predicted_plf,
                plf_model: "in-process".into(),
                plf_source,
                table_reused: self.shared.is_some(),
                full_horizon: req.full_horizon,
                // The in-process cloud has one fixed prediction, no model registry.
                model_version: 0,
            },
        ))
    }
}

impl PlanSource for InProcessCloud<'_> {
    type Error = PlanError;

    fn request(
        &mut self,
        request: &PlanRequest,
    ) -> impl std::future::Future<Output = Result<(), PlanError>> + Send {
        let answered = self
            .answer(request)
            .map(|plan| self.ready = Some(Arc::new(plan)));
        std::future::ready(answered)
    }

    fn take(&mut self) -> Option<Arc<PlanResponse>> {
        self.ready.take()
    }
}
