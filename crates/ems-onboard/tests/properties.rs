//! Property tests over arbitrary finite inputs: the power balance always closes, the hard
//! limits are never exceeded, nothing is unserved when the stores can serve the demand, the SC
//! leaves its guard range only when the battery is at its own limit, and a balanced reference
//! is reproduced exactly when the demand matches the prediction.

use ems_onboard::{
    follow_reference, pure_rule, ControllerConfig, Mode, OnboardController, PowerLimits, Reference,
    ReferencePoint, Rule, Split,
};
use proptest::prelude::*;

/// Powers up to ±2 MW: several times anything a city bus does, small enough that sums stay
/// far from overflow.
fn power() -> impl Strategy<Value = f64> {
    -2.0e6..2.0e6
}

fn soc() -> impl Strategy<Value = f64> {
    0.0..1.0
}

fn rule() -> impl Strategy<Value = Rule> {
    (-2.0..2.0, -1.0e5..1.0e5).prop_map(|(slope, intercept_w)| Rule { slope, intercept_w })
}

/// Any valid limits, including windows that do not contain zero.
fn limits() -> impl Strategy<Value = PowerLimits> {
    (power(), power(), power(), power())
        .prop_map(|(a, b, c, d)| PowerLimits::new(a.min(b), a.max(b), c.min(d), c.max(d)).unwrap())
}

/// A reference sample, balanced or not.
fn point() -> impl Strategy<Value = ReferencePoint> {
    (power(), power(), power()).prop_map(|(p_demand_ref_w, p_bat_ref_w, p_sc_ref_w)| {
        ReferencePoint {
            p_demand_ref_w,
            p_bat_ref_w,
            p_sc_ref_w,
        }
    })
}

/// The balance and limit invariants every split must satisfy.
fn check_invariants(p_demand_w: f64, limits: &PowerLimits, s: &Split) -> Result<(), TestCaseError> {
    let sum = s.p_bat_w + s.p_sc_w + s.p_unserved_w;
    let scale = p_demand_w.abs() + s.p_bat_w.abs() + s.p_sc_w.abs() + s.p_unserved_w.abs();
    prop_assert!(
        (sum - p_demand_w).abs() <= 1e-9 * scale.max(1.0),
        "balance: {} + {} + {} = {sum} != {p_demand_w}",
        s.p_bat_w,
        s.p_sc_w,
        s.p_unserved_w
    );
    prop_assert!(
        limits.p_bat_min_w <= s.p_bat_w && s.p_bat_w <= limits.p_bat_max_w,
        "{s:?}"
    );
    prop_assert!(
        limits.p_sc_min_w <= s.p_sc_w && s.p_sc_w <= limits.p_sc_max_w,
        "{s:?}"
    );
    let (lo, hi) = limits.combined_range_w();
    if lo <= p_demand_w && p_demand_w <= hi {
        prop_assert!(
            s.p_unserved_w.abs() <= 1e-9 * scale.max(1.0),
            "unserved {} with demand {p_demand_w} inside [{lo}, {hi}]",
            s.p_unserved_w
        );
    }
    Ok(())
}

/// A demand inside the combined range of `limits`, at fraction `u` of it.
fn inside(limits: &PowerLimits, u: f64) -> f64 {
    let (lo, hi) = limits.combined_range_w();
    (lo + u * (hi - lo)).clamp(lo, hi)
}

proptest! {
    #[test]
    fn follow_reference_keeps_balance_and_limits(
        p_demand_w in power(), p in point(), r in rule(), s in soc(), l in limits()
    ) {
        let split = follow_reference(p_demand_w, &p, r, s, &ControllerConfig::default(), &l);
        prop_assert_eq!(split.mode, Mode::FollowReference);
        check_invariants(p_demand_w, &l, &split)?;
    }

    #[test]
    fn pure_rule_keeps_balance_and_limits(
        p_demand_w in power(), r in rule(), s in soc(), l in limits()
    ) {
        let split = pure_rule(p_demand_w, r, s, &ControllerConfig::default(), &l);
        check_invariants(p_demand_w, &l, &split)?;
    }

    #[test]
    fn demand_inside_combined_limits_is_fully_served(
        u in 0.0..=1.0f64, p in point(), r in rule(), s in soc(), l in limits()
    ) {
        let p_demand_w = inside(&l, u);
        let cfg = ControllerConfig::default();
        for split in [
            follow_reference(p_demand_w, &p, r, s, &cfg, &l),
            pure_rule(p_demand_w, r, s, &cfg, &l),
        ] {
            check_invariants(p_demand_w, &l, &split)?;
        }
    }

    #[test]
    fn the_sc_leaves_its_guard_range_only_when_the_battery_is_at_its_limit(
        now_s in -10.0..100.0f64,
        p_demand_w in power(),
        s in soc(),
        l in limits(),
        (u, v) in (0.0..=1.0f64, 0.0..=1.0f64),
        r in rule(),
        sc_ref in power(),
        install in any::<bool>(),
    ) {
        // A guard range inside the hard SC range, as `ems_plant::Plant::guarded_limits` gives.
        let at = |x: f64| l.p_sc_min_w + x * (l.p_sc_max_w - l.p_sc_min_w);
        let (g_min, g_max) = (at(u.min(v)), at(u.max(v)));
        let l = l.with_sc_guard(g_min, g_max).unwrap();
        let mut ctl = OnboardController::new(ControllerConfig::default()).unwrap();
        ctl.set_soc_sc_target(0.8).unwrap();
        if install {
            ctl.install_reference(Reference {
                start_s: 0.0,
                dt_s: 1.0,
                valid_for_s: 30.0,
                p_demand_ref_w: vec![1e5; 40],
                p_bat_ref_w: vec![1e5 - sc_ref; 40],
                p_sc_ref_w: vec![sc_ref; 40],
                rule: Some(r),
            }).unwrap();
        }
        let split = ctl.step(now_s, p_demand_w, s, &l);
        check_invariants(p_demand_w, &l, &split)?;
        if split.p_sc_w < g_min || split.p_sc_w > g_max {
            prop_assert!(
                split.p_bat_w == l.p_bat_min_w || split.p_bat_w == l.p_bat_max_w,
                "SC {} outside its guard range [{g_min}, {g_max}] with the battery at {} in [{}, {}]",
                split.p_sc_w, split.p_bat_w, l.p_bat_min_w, l.p_bat_max_w
            );
        }
    }

    #[test]
    fn zero_demand_error_reproduces_a_balanced_reference_exactly(
        p_bat_ref_w in power(), p_sc_ref_w in power(), r in rule(), s in soc()
    ) {
        // Balanced the way a DP builds it, and limits that do not bind.
        let p = ReferencePoint { p_demand_ref_w: p_bat_ref_w + p_sc_ref_w, p_bat_ref_w, p_sc_ref_w };
        let l = PowerLimits::new(-1e7, 1e7, -1e7, 1e7).unwrap();
        let split = follow_reference(p.p_demand_ref_w, &p, r, s, &ControllerConfig::default(), &l);
        prop_assert!(!split.limited);
        prop_assert_eq!(split.p_bat_w, p_bat_ref_w);
        prop_assert_eq!(split.p_sc_w, p_sc_ref_w);
        prop_assert_eq!(split.p_unserved_w, 0.0);
    }

    #[test]
    fn controller_keeps_balance_and_limits_in_every_mode(
        now_s in -10.0..100.0f64,
        p_demand_w in power(),
        s in soc(),
        l in limits(),
        r in rule(),
        demand_ref in prop::collection::vec(power(), 1..40),
        sc_ref in power(),
        install in any::<bool>(),
    ) {
        let mut ctl = OnboardController::new(ControllerConfig::default()).unwrap();
        if install {
            let n = demand_ref.len();
            ctl.install_reference(Reference {
                start_s: 0.0,
                dt_s: 1.0,
                valid_for_s: 30.0,
                p_bat_ref_w: demand_ref.iter().map(|d| d - sc_ref).collect(),
                p_demand_ref_w: demand_ref,
                p_sc_ref_w: vec![sc_ref; n],
                rule: Some(r),
            }).unwrap();
        }
        let split = ctl.step(now_s, p_demand_w, s, &l);
        let follows = ctl.has_valid_reference(now_s);
        prop_assert_eq!(follows, split.mode == Mode::FollowReference);
        check_invariants(p_demand_w, &l, &split)?;
    }

    #[test]
    fn outputs_are_never_nan_even_for_non_finite_inputs(
        p_demand_w in prop_oneof![power(), Just(f64::NAN), Just(f64::INFINITY), Just(f64::MAX)],
        s in prop_oneof![soc(), Just(f64::NAN), Just(f64::NEG_INFINITY)],
        now_s in prop_oneof![0.0..10.0f64, Just(f64::NAN)],
        bad_limit in prop_oneof![Just(None), Just(Some(f64::NAN)), Just(Some(-3e6))],
        l in limits(),
    ) {
        let mut l = l;
        if let Some(v) = bad_limit {
            l.p_bat_max_w = v;
        }
        let mut ctl = OnboardController::new(ControllerConfig::default()).unwrap();
        ctl.install_reference(Reference {
            start_s: 0.0,
            dt_s: 1.0,
            valid_for_s: 5.0,
            p_demand_ref_w: vec![1e5; 10],
            p_bat_ref_w: vec![4e4; 10],
            p_sc_ref_w: vec![6e4; 10],
            rule: Some(Rule { slope: 0.6, intercept_w: 0.0 }),
        }).unwrap();
        let split = ctl.step(now_s, p_demand_w, s, &l);
        prop_assert!(!split.p_bat_w.is_nan() && !split.p_sc_w.is_nan() && !split.p_unserved_w.is_nan(), "{:?}", split);
        if p_demand_w.is_finite() && l.validate().is_ok() {
            check_invariants(p_demand_w, &l, &split)?;
        }
    }
}
