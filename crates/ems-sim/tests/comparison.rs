//! The §4.5 comparison and the closed-loop safety of the onboard controller.

use ems_sim::{run_strategy, PlanningMode, Scenario, SimConfig, Strategy};
use hess_model::{BusModel, DriveCycle, SyntheticCycleParams};

fn data_dir() -> Option<std::path::PathBuf> {
    match std::env::var("EMS_DATA_DIR") {
        Ok(d) => Some(d.into()),
        Err(_) => {
            eprintln!("skipped real-data part: EMS_DATA_DIR not set");
            None
        }
    }
}

fn load(name: &str) -> Option<DriveCycle> {
    let p = data_dir()?.join(name);
    Some(DriveCycle::load_csv(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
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

fn compare(cycle: &DriveCycle, true_plf: f64, predicted_plf: f64) -> [f64; 4] {
    let model = BusModel::default();
    let cfg = SimConfig::default();
    let sc = Scenario::new(cycle.clone(), true_plf, predicted_plf);
    let mut out = [0.0; 4];
    for (i, s) in Strategy::ALL.iter().enumerate() {
        let r = run_strategy(*s, &model, &sc, &cfg).unwrap();
        eprintln!(
            "{} plf {true_plf}/{predicted_plf} {:>12}: raw {:.4} (aging {:.4} el {:.4} pen {:.4}) settled {:.4} end_soc_sc {:.4} [{:.3},{:.3}] peak C {:.2} plans {}",
            cycle.name(), s.name(), r.raw.total_usd(), r.raw.aging_usd, r.raw.electric_usd, r.raw.penalty_usd, r.settled_usd, r.end_soc_sc, r.soc_sc_min, r.soc_sc_max, r.peak_c_rate, r.plans
        );
        out[i] = r.settled_usd;
    }
    out
}

#[test]
fn proposed_is_near_optimal_and_beats_the_fixed_rule_on_the_china_cycle() {
    let Some(cycle) = load("china_bus_cycle.csv") else {
        // Without the real data, the same claims on the synthetic route.
        let c = DriveCycle::synthetic(&SyntheticCycleParams::default()).unwrap();
        let [p, r, o, b] = compare(&c, 0.92, 0.98);
        assert!(o <= p && o <= r && o <= b);
        assert!((p - o) / o < 0.01);
        return;
    };
    for (t, pr) in [(0.92, 0.98), (0.32, 0.24)] {
        let [proposed, rule, optimal, battery] = compare(&cycle, t, pr);
        assert!(
            optimal <= battery && optimal <= rule,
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
fn dp_is_never_beaten_by_battery_only_or_the_fixed_rule_on_real_cycles() {
    if data_dir().is_none() {
        return;
    }
    for name in REAL_CYCLES {
        let cycle = load(name).unwrap();
        let model = BusModel::default();
        let cfg = SimConfig::default();
        let sc = Scenario::new(cycle, 0.8, 0.8);
        let opt = run_strategy(Strategy::OptimalDp, &model, &sc, &cfg)
            .unwrap()
            .settled_usd;
        let bat = run_strategy(Strategy::BatteryOnly, &model, &sc, &cfg)
            .unwrap()
            .settled_usd;
        let rule = run_strategy(Strategy::RuleBased, &model, &sc, &cfg)
            .unwrap()
            .settled_usd;
        eprintln!("{name}: optimal {opt:.4} rule {rule:.4} battery-only {bat:.4}");
        assert!(opt <= bat, "{name}: optimal {opt} > battery-only {bat}");
        assert!(opt <= rule, "{name}: optimal {opt} > rule-based {rule}");
    }
}

#[test]
fn onboard_control_keeps_the_supercapacitor_in_its_window_on_every_cycle() {
    let mut cycles = vec![DriveCycle::synthetic(&SyntheticCycleParams::default()).unwrap()];
    if data_dir().is_some() {
        cycles.extend(REAL_CYCLES.iter().map(|n| load(n).unwrap()));
    }
    let model = BusModel::default();
    // The shared-table planner keeps this test fast: one DP per trip.
    let cfg = SimConfig {
        planning: PlanningMode::SharedTable,
        ..Default::default()
    };
    for cycle in &cycles {
        for plf in [0.0, 0.5, 1.0] {
            // The cloud's prediction is off by 0.3 the wrong way, to stress the correction.
            let predicted = if plf > 0.5 { plf - 0.3 } else { plf + 0.3 };
            let sc = Scenario::new(cycle.clone(), plf, predicted);
            for s in [Strategy::Proposed, Strategy::RuleBased] {
                let r = run_strategy(s, &model, &sc, &cfg).unwrap();
                assert!(
                    r.soc_sc_min >= 0.50 - 1e-9 && r.soc_sc_max <= 1.00 + 1e-9,
                    "{} PLF {plf} {}: SOC_sc in [{}, {}]",
                    cycle.name(),
                    s.name(),
                    r.soc_sc_min,
                    r.soc_sc_max
                );
                for k in 0..r.series.p_bat_w.len() {
                    let sum = r.series.p_bat_w[k] + r.series.p_sc_w[k];
                    assert!(
                        (sum - r.series.p_demand_w[k]).abs()
                            <= 1e-6 * r.series.p_demand_w[k].abs().max(1.0)
                    );
                }
                assert!(r.unserved_j < 1e-3, "unserved {} J", r.unserved_j);
            }
        }
    }
}

#[test]
fn shared_table_and_receding_planning_agree_within_one_percent() {
    let cycle = load("china_bus_cycle.csv")
        .unwrap_or_else(|| DriveCycle::synthetic(&SyntheticCycleParams::default()).unwrap());
    let model = BusModel::default();
    let sc = Scenario::new(cycle, 0.92, 0.98);
    let rec = run_strategy(Strategy::Proposed, &model, &sc, &SimConfig::default())
        .unwrap()
        .settled_usd;
    let shared = run_strategy(
        Strategy::Proposed,
        &model,
        &sc,
        &SimConfig {
            planning: PlanningMode::SharedTable,
            ..Default::default()
        },
    )
    .unwrap()
    .settled_usd;
    eprintln!("proposed, settled: receding {rec:.4} USD, shared table {shared:.4} USD");
    assert!(
        (rec - shared).abs() / rec < 0.01,
        "receding {rec} vs shared {shared}"
    );
}

#[test]
fn paper_effects_hold_on_the_china_cycle() {
    let cycle = load("china_bus_cycle.csv")
        .unwrap_or_else(|| DriveCycle::synthetic(&SyntheticCycleParams::default()).unwrap());
    let model = BusModel::default();
    let cfg = SimConfig::default();
    let report = ems_sim::experiments::reproduce(&model, &cycle, &[], &cfg, &|_| {}).unwrap();
    eprintln!("rules: {:?}", report.rules);
    eprintln!(
        "loading +{:.2} %, aging +{:.2} %",
        report.loading_effect.extra_cost_pct, report.aging_effect.extra_cost_pct
    );
    // Table 4's trend: slope falls and intercept grows more negative as PLF rises.
    let first = report.rules.first().unwrap();
    let last = report.rules.last().unwrap();
    assert!(last.slope < first.slope, "{:?}", report.rules);
    for w in report.rules.windows(2) {
        assert!(w[1].intercept_w < w[0].intercept_w, "{:?}", report.rules);
    }
    assert!(report.loading_effect.extra_cost_pct > 3.0);
    assert!(report.aging_effect.extra_cost_pct < 2.0);
}
