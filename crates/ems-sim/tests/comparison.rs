//! The §4.5 comparison and the closed-loop safety of the onboard controller.
//!
//! Each claim is checked on the synthetic route always, and on the real cycles by the tests
//! marked `#[ignore = "needs EMS_DATA_DIR"]` (`.ci/run` runs them with `--include-ignored`;
//! run by hand without the data they fail instead of passing silently).

use ems_sim::{run_strategy, PlannerConfig, PlanningMode, Scenario, SimConfig, Strategy};
use hess_model::{BusModel, DriveCycle, SyntheticCycleParams};

fn data_dir() -> std::path::PathBuf {
    std::env::var_os("EMS_DATA_DIR")
        .expect("this test reads the real data: set EMS_DATA_DIR (e.g. ../shared/data)")
        .into()
}

fn load(name: &str) -> DriveCycle {
    let p = data_dir().join(name);
    DriveCycle::load_csv(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn synthetic() -> DriveCycle {
    DriveCycle::synthetic(&SyntheticCycleParams::default()).unwrap()
}

const REAL_CYCLES: [&str; 7] = [
    "china_bus_cycle.csv",
    "manhattan_bus_cycle.csv",
    "new_york_bus_cycle.csv",
    "cbd_bus_cycle.csv",
    "denver_16th_street_mall_bus_cycle.csv",
    "nuremberg_r36_bus_cycle.csv",
    "london_ukbus6_cycle.csv",
];

fn shared_planning() -> SimConfig {
    SimConfig {
        planner: PlannerConfig {
            mode: PlanningMode::Shared,
            ..PlannerConfig::default()
        },
        ..SimConfig::default()
    }
}

fn compare(cycle: &DriveCycle, true_plf: f64, predicted_plf: f64) -> [f64; 4] {
    let model = BusModel::default();
    let cfg = SimConfig::default();
    let sc = Scenario::new(cycle.clone(), true_plf, predicted_plf);
    let mut out = [0.0; 4];
    for (i, s) in Strategy::ALL.iter().enumerate() {
        let r = run_strategy(*s, &model, &sc, &cfg).unwrap();
        let t = &r.trip;
        eprintln!(
            "{} plf {true_plf}/{predicted_plf} {:>12}: raw {:.4} (aging {:.4} el {:.4} pen {:.4}) settled {:.4} end_soc_sc {:.4} [{:.3},{:.3}] peak C {:.2} plans {}",
            cycle.name(), s.name(), t.cost.total_usd(), t.cost.aging_usd, t.cost.electric_usd, t.cost.penalty_usd, t.settled_usd, t.soc_sc_end, t.soc_sc_min, t.soc_sc_max, t.peak_c_rate, r.plans
        );
        out[i] = t.settled_usd;
    }
    out
}

fn proposed_is_near_optimal_and_beats_the_fixed_rule(cycle: &DriveCycle) {
    for (t, pr) in [(0.92, 0.98), (0.32, 0.24)] {
        let [proposed, rule, optimal, battery] = compare(cycle, t, pr);
        assert!(
            optimal <= battery && optimal <= rule && optimal <= proposed,
            "optimal DP must be the cheapest"
        );
        assert!(
            (proposed - optimal) / optimal < 0.01,
            "proposed {proposed} vs optimal {optimal}"
        );
        assert!(
            rule > proposed,
            "rule-based {rule} should cost more than proposed {proposed}"
        );
    }
}

#[test]
fn proposed_is_near_optimal_and_beats_the_fixed_rule_on_the_synthetic_route() {
    proposed_is_near_optimal_and_beats_the_fixed_rule(&synthetic());
}

#[test]
#[ignore = "needs EMS_DATA_DIR"]
fn proposed_is_near_optimal_and_beats_the_fixed_rule_on_the_china_cycle() {
    proposed_is_near_optimal_and_beats_the_fixed_rule(&load("china_bus_cycle.csv"));
}

#[test]
#[ignore = "needs EMS_DATA_DIR"]
fn dp_is_never_beaten_by_battery_only_or_the_fixed_rule_on_real_cycles() {
    for name in REAL_CYCLES {
        let cycle = load(name);
        let model = BusModel::default();
        let cfg = SimConfig::default();
        let sc = Scenario::new(cycle, 0.8, 0.8);
        let settled = |s| run_strategy(s, &model, &sc, &cfg).unwrap().trip.settled_usd;
        let opt = settled(Strategy::OptimalDp);
        let bat = settled(Strategy::BatteryOnly);
        let rule = settled(Strategy::RuleBased);
        eprintln!("{name}: optimal {opt:.4} rule {rule:.4} battery-only {bat:.4}");
        assert!(opt <= bat, "{name}: optimal {opt} > battery-only {bat}");
        assert!(opt <= rule, "{name}: optimal {opt} > rule-based {rule}");
    }
}

fn onboard_control_keeps_the_supercapacitor_in_its_window(cycles: &[DriveCycle]) {
    let model = BusModel::default();
    // The shared-table planner keeps this test fast: one DP per trip.
    let cfg = shared_planning();
    for cycle in cycles {
        for plf in [0.0, 0.5, 1.0] {
            // The cloud's prediction is off by 0.3 the wrong way, to stress the correction.
            let predicted = if plf > 0.5 { plf - 0.3 } else { plf + 0.3 };
            let sc = Scenario::new(cycle.clone(), plf, predicted);
            for s in [Strategy::Proposed, Strategy::RuleBased] {
                let r = run_strategy(s, &model, &sc, &cfg).unwrap();
                let t = &r.trip;
                assert!(
                    t.soc_sc_min >= 0.50 - 1e-9 && t.soc_sc_max <= 1.00 + 1e-9,
                    "{} PLF {plf} {}: SOC_sc in [{}, {}]",
                    cycle.name(),
                    s.name(),
                    t.soc_sc_min,
                    t.soc_sc_max
                );
                for k in 0..r.series.p_bat_w.len() {
                    let sum = r.series.p_bat_w[k] + r.series.p_sc_w[k];
                    assert!(
                        (sum - r.series.p_demand_w[k]).abs()
                            <= 1e-6 * r.series.p_demand_w[k].abs().max(1.0)
                    );
                }
                assert!(t.unserved_j < 1e-3, "unserved {} J", t.unserved_j);
            }
        }
    }
}

#[test]
fn onboard_control_keeps_the_supercapacitor_in_its_window_on_the_synthetic_route() {
    onboard_control_keeps_the_supercapacitor_in_its_window(&[synthetic()]);
}

#[test]
#[ignore = "needs EMS_DATA_DIR"]
fn onboard_control_keeps_the_supercapacitor_in_its_window_on_every_real_cycle() {
    let cycles: Vec<DriveCycle> = REAL_CYCLES.iter().map(|n| load(n)).collect();
    onboard_control_keeps_the_supercapacitor_in_its_window(&cycles);
}

fn shared_table_and_receding_planning_agree_within_one_percent(cycle: DriveCycle) {
    let model = BusModel::default();
    let sc = Scenario::new(cycle, 0.92, 0.98);
    let rec = run_strategy(Strategy::Proposed, &model, &sc, &SimConfig::default())
        .unwrap()
        .trip
        .settled_usd;
    let shared = run_strategy(Strategy::Proposed, &model, &sc, &shared_planning())
        .unwrap()
        .trip
        .settled_usd;
    eprintln!("proposed, settled: receding {rec:.4} USD, shared table {shared:.4} USD");
    assert!(
        (rec - shared).abs() / rec < 0.01,
        "receding {rec} vs shared {shared}"
    );
}

#[test]
fn shared_table_and_receding_planning_agree_within_one_percent_on_the_synthetic_route() {
    shared_table_and_receding_planning_agree_within_one_percent(synthetic());
}

#[test]
#[ignore = "needs EMS_DATA_DIR"]
fn shared_table_and_receding_planning_agree_within_one_percent_on_the_china_cycle() {
    shared_table_and_receding_planning_agree_within_one_percent(load("china_bus_cycle.csv"));
}

fn paper_effects_hold(cycle: &DriveCycle) {
    let model = BusModel::default();
    let cfg = SimConfig::default();
    let report = ems_sim::experiments::reproduce(&model, cycle, &[], &cfg, &|_| {}).unwrap();
    eprintln!("rules: {:?}", report.rules);
    eprintln!(
        "loading +{:.2} %, aging +{:.2} %",
        report.loading_effect.extra_cost_pct, report.aging_effect.extra_cost_pct
    );
    // Table 4's trend: slope falls and intercept grows more negative as PLF rises.
    let first = report.rules.first().unwrap().fit.rule;
    let last = report.rules.last().unwrap().fit.rule;
    assert!(last.slope < first.slope, "{:?}", report.rules);
    for w in report.rules.windows(2) {
        assert!(
            w[1].fit.rule.intercept_w < w[0].fit.rule.intercept_w,
            "{:?}",
            report.rules
        );
    }
    assert!(report.loading_effect.extra_cost_pct > 3.0);
    assert!(report.aging_effect.extra_cost_pct < 2.0);
}

#[test]
fn paper_effects_hold_on_the_synthetic_route() {
    paper_effects_hold(&synthetic());
}

#[test]
#[ignore = "needs EMS_DATA_DIR"]
fn paper_effects_hold_on_the_china_cycle() {
    paper_effects_hold(&load("china_bus_cycle.csv"));
}
