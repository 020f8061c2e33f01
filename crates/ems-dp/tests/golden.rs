//! Plans and value tables are the same, bit for bit, as those of the solver
//! before the certified kernel, the shared setup and the slimmer table.
//!
//! The digests were computed with the old code path (exhaustive loop on rayon,
//! the battery current stored in the table; commit `f2101d8`) and pasted here.
//! A change of any bit of any value, power, current, SOC or cost of these
//! plans changes its digest.

use ems_dp::{
    solve_with, DpConfig, DpGrid, DpProblem, Kernel, Plan, SolveOptions, TerminalCondition,
    ValueTable,
};
use hess_model::{BusModel, DriveCycle, SyntheticCycleParams};

/// FNV-1a over the bit patterns of a sequence of f64.
struct Digest(u64);

impl Digest {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn u64(&mut self, x: u64) {
        for b in x.to_le_bytes() {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    fn f(&mut self, x: f64) {
        self.u64(x.to_bits());
    }
}

fn plan_digest(p: &Plan) -> u64 {
    let mut d = Digest::new();
    d.u64(p.start_step as u64);
    for s in &p.steps {
        for x in [
            s.p_demand_w,
            s.p_bat_w,
            s.p_sc_w,
            s.i_bat_a,
            s.i_sc_a,
            s.cost.aging_usd,
            s.cost.electric_usd,
            s.cost.penalty_usd,
        ] {
            d.f(x);
        }
    }
    for &x in p.soc_sc.iter().chain(&p.soc_bat) {
        d.f(x);
    }
    for x in [
        p.cost.aging_usd,
        p.cost.electric_usd,
        p.cost.penalty_usd,
        p.terminal_penalty_usd,
        p.value_at_start_usd,
        p.value_at_end_usd,
    ] {
        d.f(x);
    }
    d.0
}

fn table_digest(t: &ValueTable) -> u64 {
    let mut d = Digest::new();
    for k in 0..=t.steps() {
        for &x in t.soc_grid() {
            d.f(t.value_usd(k, x).unwrap_or(f64::INFINITY));
        }
    }
    d.0
}

type Case = (
    f64,
    usize,
    bool,
    u64,
    &'static [(usize, f64, usize, u64, u64)],
);

/// (PLF, states, penalty terminal, table digest, [(start step, start SOC_sc,
/// steps, bracketed roll-out digest, full-search roll-out digest)]), from the
/// old code on the 1200 s synthetic route.
const OLD: &[Case] = &[
    (
        1.0,
        551,
        false,
        0x5d2e6ffcb3e6d87c,
        &[
            (0, 0.8, 1200, 0x4303de18e30fc5d8, 0x4303de18e30fc5d8),
            (0, 0.523, 1200, 0x92a980f59a22b22f, 0x92a980f59a22b22f),
            (400, 0.91, 1200, 0xcb671e171e63db79, 0xcb671e171e63db79),
            (900, 0.66, 300, 0xf36feb1b12ce6783, 0xf36feb1b12ce6783),
            (0, 0.95, 300, 0x54fc1688951f76b2, 0x54fc1688951f76b2),
        ],
    ),
    (
        0.0,
        551,
        false,
        0x691067e07ec56c33,
        &[
            (0, 0.8, 1200, 0xe34fc2fffda764f5, 0xe34fc2fffda764f5),
            (0, 0.523, 1200, 0x8821913fce9f6927, 0x8821913fce9f6927),
            (400, 0.91, 1200, 0xff73414cd5f03209, 0xff73414cd5f03209),
            (900, 0.66, 300, 0xf5f195425141f812, 0xf5f195425141f812),
            (0, 0.95, 300, 0xc1856529216c0949, 0xc1856529216c0949),
        ],
    ),
    (
        0.5,
        201,
        false,
        0xc2cec2f75a505fcb,
        &[
            (0, 0.8, 1200, 0xdc172817ea1550ca, 0xdc172817ea1550ca),
            (0, 0.523, 1200, 0xf662e611068b0344, 0xf662e611068b0344),
            (400, 0.91, 1200, 0xd04e7bb5fee6b085, 0xd04e7bb5fee6b085),
            (900, 0.66, 300, 0xeceeefe02c9f472b, 0xeceeefe02c9f472b),
            (0, 0.95, 300, 0xbcebce4c69e17405, 0xbcebce4c69e17405),
        ],
    ),
    (
        1.0,
        201,
        true,
        0x7491eaa491642c71,
        &[
            (0, 0.8, 1200, 0x1d10b6efde49ab7a, 0x1d10b6efde49ab7a),
            (0, 0.523, 1200, 0xd9867d09b898f9b0, 0xd9867d09b898f9b0),
            (400, 0.91, 1200, 0x8a7e81d64af4b37f, 0x8a7e81d64af4b37f),
            (900, 0.66, 300, 0xf84b471005ab924, 0xf84b471005ab924),
            (0, 0.95, 300, 0xa875dd63d6223253, 0xa875dd63d6223253),
        ],
    ),
];

#[test]
fn every_kernel_reproduces_the_old_tables_and_plans_bit_for_bit() {
    let model = BusModel::default();
    let cycle = DriveCycle::synthetic(&SyntheticCycleParams {
        duration_s: 1200.0,
        ..Default::default()
    })
    .unwrap();
    for &(plf, ns, penalty, table, plans) in OLD {
        let demand = model.vehicle.demand_profile_w(&cycle, plf);
        let p = DpProblem {
            model: &model,
            p_demand_w: &demand,
            soc_bat: 0.6,
            q_loss: 2e-5,
            soc_sc_target: 0.8,
        };
        let mut cfg = DpConfig {
            grid: DpGrid {
                soc_sc_points: ns,
                ..DpGrid::default()
            },
            ..Default::default()
        };
        if penalty {
            cfg.terminal = TerminalCondition::Penalty {
                weight_usd_per_soc: 1000.0,
            };
        }
        for kernel in Kernel::available() {
            let opts = SolveOptions {
                kernel,
                ..Default::default()
            };
            let t = solve_with(&p, &cfg, &opts).unwrap();
            let case = format!("{kernel:?}, PLF {plf}, {ns} states, penalty {penalty}");
            assert_eq!(table_digest(&t), table, "table: {case}");
            for &(k, x0, h, bracketed, full) in plans {
                let a = plan_digest(&t.roll_out(k, x0, h).unwrap());
                let b = plan_digest(&t.roll_out_full_search(k, x0, h).unwrap());
                assert_eq!(a, bracketed, "roll-out from ({k}, {x0}): {case}");
                assert_eq!(b, full, "full-search roll-out from ({k}, {x0}): {case}");
            }
        }
    }
}
