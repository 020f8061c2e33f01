//! Optimality, consistency and refinement of the DP planner.

use ems_dp::{solve, DpConfig, DpGrid, DpProblem, TerminalCondition};
use hess_model::{BusModel, DriveCycle, StageCost, SyntheticCycleParams};

/// The China city-bus cycle from `EMS_DATA_DIR` (the tests that read it are ignored unless
/// run with the data, and fail without it).
fn china_cycle() -> DriveCycle {
    let dir = std::env::var("EMS_DATA_DIR")
        .expect("this test reads the real data: set EMS_DATA_DIR (e.g. ../shared/data)");
    let path = std::path::Path::new(&dir).join("china_bus_cycle.csv");
    DriveCycle::load_csv(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The tests' standard problem: battery at SOC 0.6, new, target SOC_sc 0.8.
fn problem<'a>(model: &'a BusModel, demand: &'a [f64]) -> DpProblem<'a> {
    DpProblem::standard(model, demand)
}

fn synthetic(duration_s: f64) -> DriveCycle {
    DriveCycle::synthetic(&SyntheticCycleParams {
        duration_s,
        ..Default::default()
    })
    .unwrap()
}

/// Cost of a fixed control sequence simulated with the DP's own model
/// (continuous SOC_sc, battery SOC held), or None if any step is infeasible.
fn simulate(
    model: &BusModel,
    demand: &[f64],
    controls_w: &[f64],
    x0: f64,
    cfg: &DpConfig,
) -> Option<f64> {
    let standard = DpProblem::standard(model, demand);
    let soc_bat = standard.soc_bat;
    let op = model.battery.operating_point(soc_bat);
    let af = model.cost.aging().age_factor(standard.q_loss);
    let mut x = x0;
    let mut total = StageCost::default();
    for (&p_dem, &p_sc) in demand.iter().zip(controls_w) {
        let i_sc = model.supercap.current_a(x, p_sc).ok()?;
        let p_bat = p_dem - p_sc;
        let i_bat = op.current_a(p_bat).ok()?;
        let xn = model.supercap.next_soc(x, i_sc, cfg.dt_s);
        if xn < cfg.grid.soc_sc_min - 1e-12 || xn > cfg.grid.soc_sc_max + 1e-12 {
            return None;
        }
        total += model.cost.stage(
            i_bat,
            op.resistance_for(p_bat),
            i_sc,
            model.supercap.resistance_ohm(),
            af,
            cfg.dt_s,
            xn,
            model.sc_soft_window(),
            soc_bat,
            model.bat_window(),
        );
        x = xn;
    }
    let TerminalCondition::Penalty { weight_usd_per_soc } = cfg.terminal else {
        panic!("test uses the penalty terminal")
    };
    Some(total.total_usd() + weight_usd_per_soc * (0.8 - x).max(0.0))
}

#[test]
fn no_control_sequence_beats_the_dp_on_a_short_horizon() {
    let model = BusModel::default();
    // Six steps with a traction peak, a coast and a braking: the SC is worth using.
    let demand = [
        150_000.0, 320_000.0, 60_000.0, -40_000.0, -180_000.0, 90_000.0,
    ];
    // Few controls (exhaustive search is 7^6 sequences); a fine state grid so
    // interpolation error is far below the cost gaps between sequences.
    let cfg = DpConfig {
        grid: DpGrid {
            soc_sc_min: 0.70,
            soc_sc_max: 0.90,
            soc_sc_points: 2001,
            control_levels: 7,
            p_sc_max_w: Some(300_000.0),
        },
        terminal: TerminalCondition::Penalty {
            weight_usd_per_soc: 1000.0,
        },
        ..Default::default()
    };
    let problem = problem(&model, &demand);
    let table = solve(&problem, &cfg).unwrap();
    let plan = table.roll_out(0, 0.8, demand.len()).unwrap();
    let dp_cost = plan.total_usd();
    let levels = table.p_sc_grid().to_vec();
    let mut best = f64::INFINITY;
    let mut seq = [0usize; 6];
    let mut feasible = 0usize;
    loop {
        let controls: Vec<f64> = seq.iter().map(|&j| levels[j]).collect();
        if let Some(c) = simulate(&model, &demand, &controls, 0.8, &cfg) {
            feasible += 1;
            best = best.min(c);
        }
        // odometer increment over 7^6 sequences
        let mut d = 0;
        loop {
            seq[d] += 1;
            if seq[d] < levels.len() {
                break;
            }
            seq[d] = 0;
            d += 1;
            if d == seq.len() {
                break;
            }
        }
        if d == seq.len() {
            break;
        }
    }
    assert!(feasible > 1000, "only {feasible} feasible sequences");
    // The DP roll-out is itself one of the sequences, so best <= dp_cost; the DP
    // must have found the best one (up to float rounding).
    assert!(best <= dp_cost + 1e-12);
    assert!(
        dp_cost <= best * (1.0 + 1e-9),
        "DP {dp_cost} vs exhaustive {best}"
    );
    // And the backward value predicted that cost.
    assert!(
        (plan.value_at_start_usd - dp_cost).abs() <= 1e-6 * dp_cost,
        "{} vs {dp_cost}",
        plan.value_at_start_usd
    );
}

#[test]
fn dp_uses_the_supercapacitor_and_beats_battery_only() {
    let model = BusModel::default();
    let cycle = synthetic(600.0);
    let demand = model.vehicle.demand_profile_w(&cycle, 1.0);
    let cfg = DpConfig {
        terminal: TerminalCondition::Penalty {
            weight_usd_per_soc: 1000.0,
        },
        ..Default::default()
    };
    let problem = problem(&model, &demand);
    let table = solve(&problem, &cfg).unwrap();
    let plan = table.roll_out(0, 0.8, usize::MAX).unwrap();
    let battery_only = simulate(&model, &demand, &vec![0.0; demand.len()], 0.8, &cfg).unwrap();
    assert!(
        plan.total_usd() < 0.95 * battery_only,
        "dp {} vs battery-only {battery_only}",
        plan.total_usd()
    );
    // power balance of the reference, SOC stays in the window
    for s in &plan.steps {
        assert!((s.p_bat_w + s.p_sc_w - s.p_demand_w).abs() < 1e-6);
    }
    assert!(
        plan.soc_sc
            .iter()
            .all(|&x| (0.50 - 1e-9..=0.99 + 1e-9).contains(&x)),
        "SOC_sc left the window"
    );
    assert!(
        *plan.soc_sc.last().unwrap() >= 0.8 - 1e-3,
        "terminal condition not met"
    );
}

fn check_consistency(cycle: &DriveCycle, plf: f64) {
    let model = BusModel::default();
    let demand = model.vehicle.demand_profile_w(cycle, plf);
    let problem = problem(&model, &demand);
    let table = solve(&problem, &DpConfig::default()).unwrap();
    for x0 in [0.8, 0.7234, 0.95] {
        let plan = table.roll_out(0, x0, usize::MAX).unwrap();
        let rel = (plan.total_usd() - plan.value_at_start_usd).abs() / plan.value_at_start_usd;
        assert!(
            rel < 5e-3,
            "{}: from {x0}: roll-out {} vs value {} ({rel})",
            cycle.name(),
            plan.total_usd(),
            plan.value_at_start_usd
        );
    }
    // A roll-out from the middle agrees with the table there too.
    let mid = table.steps() / 2;
    let plan = table.roll_out(mid, 0.75, usize::MAX).unwrap();
    let rel = (plan.total_usd() - plan.value_at_start_usd).abs() / plan.value_at_start_usd;
    assert!(rel < 5e-3, "mid: {rel}");
    // A truncated roll-out plus the table's value at its end tells the same story.
    let part = table.roll_out(0, 0.8, 300).unwrap();
    let whole = part.cost.total_usd() + part.value_at_end_usd;
    assert!((whole - part.value_at_start_usd).abs() / part.value_at_start_usd < 5e-3);
}

#[test]
fn roll_out_reproduces_the_backward_value() {
    check_consistency(&synthetic(1314.0), 1.0);
}

#[test]
#[ignore = "needs EMS_DATA_DIR"]
fn roll_out_reproduces_the_backward_value_on_the_china_cycle() {
    let c = china_cycle();
    check_consistency(&c, 1.0);
    check_consistency(&c, 0.3);
}

fn refinement(cycle: &DriveCycle) {
    let model = BusModel::default();
    let demand = model.vehicle.demand_profile_w(cycle, 1.0);
    let problem = problem(&model, &demand);
    let base = DpConfig::default();
    let coarse = solve(&problem, &base)
        .unwrap()
        .roll_out(0, 0.8, usize::MAX)
        .unwrap()
        .total_usd();
    let fine = solve(&problem, &base.refined(2))
        .unwrap()
        .roll_out(0, 0.8, usize::MAX)
        .unwrap()
        .total_usd();
    let rel = (coarse - fine).abs() / fine;
    eprintln!(
        "refinement on {}: default {coarse:.5} USD, 2x finer {fine:.5} USD, {:.3} %",
        cycle.name(),
        rel * 100.0
    );
    assert!(rel < 5e-3, "default {coarse} vs 2x finer {fine}");
}

#[test]
fn finer_grids_change_the_cost_by_less_than_half_a_percent() {
    refinement(&synthetic(1314.0));
}

#[test]
#[ignore = "needs EMS_DATA_DIR"]
fn finer_grids_change_the_cost_by_less_than_half_a_percent_on_the_china_cycle() {
    refinement(&china_cycle());
}

#[test]
fn bad_inputs_are_named() {
    let model = BusModel::default();
    let demand = [1.0, f64::NAN];
    let bad = problem(&model, &demand);
    let e = solve(&bad, &DpConfig::default()).unwrap_err().to_string();
    assert!(e.contains("p_demand_w") && e.contains("step 1"), "{e}");
    let demand = [1.0, 2.0];
    let bad_soc = DpProblem {
        soc_bat: 1.5,
        ..problem(&model, &demand)
    };
    assert!(solve(&bad_soc, &DpConfig::default())
        .unwrap_err()
        .to_string()
        .contains("soc_bat"));
    let cfg = DpConfig {
        grid: DpGrid {
            control_levels: 200,
            ..Default::default()
        },
        ..Default::default()
    };
    let good = problem(&model, &demand);
    assert!(solve(&good, &cfg)
        .unwrap_err()
        .to_string()
        .contains("control_levels"));
    let table = solve(&good, &DpConfig::default()).unwrap();
    assert!(table.roll_out(5, 0.8, 1).is_err());
    assert!(table
        .roll_out(0, 0.2, 1)
        .unwrap_err()
        .to_string()
        .contains("soc_sc"));
}

#[test]
fn bracketed_roll_out_agrees_with_the_full_search() {
    bracketed_roll_out_agrees_with_the_full_search_on(&synthetic(1314.0));
}

#[test]
#[ignore = "needs EMS_DATA_DIR"]
fn bracketed_roll_out_agrees_with_the_full_search_on_the_china_cycle() {
    bracketed_roll_out_agrees_with_the_full_search_on(&china_cycle());
}

fn bracketed_roll_out_agrees_with_the_full_search_on(cycle: &DriveCycle) {
    let model = BusModel::default();
    for plf in [0.0, 0.6, 1.0] {
        let demand = model.vehicle.demand_profile_w(cycle, plf);
        let problem = problem(&model, &demand);
        let table = solve(&problem, &DpConfig::default()).unwrap();
        for (k, x0) in [(0, 0.8), (0, 0.523), (400, 0.91), (900, 0.66)] {
            let fast = table.roll_out(k, x0, 1200).unwrap();
            let full = table.roll_out_full_search(k, x0, 1200).unwrap();
            let (a, b) = (
                fast.cost.total_usd() + fast.value_at_end_usd + fast.terminal_penalty_usd,
                full.cost.total_usd() + full.value_at_end_usd + full.terminal_penalty_usd,
            );
            assert!(
                (a - b).abs() <= 1e-4 * b,
                "PLF {plf} from ({k}, {x0}): bracketed {a} vs full {b}"
            );
        }
    }
}
