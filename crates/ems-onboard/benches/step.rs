//! The controller's costs on the vehicle control unit: one 1 Hz step in each mode (it must stay
//! under 1 µs and allocation-free, `tests/step_does_not_allocate.rs`), and the plan acceptance
//! check, which runs once per received plan (a 1200-sample plan, every sample checked).

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use ems_onboard::{
    ControllerConfig, OnboardController, PlanEnvelope, PlanOffer, PowerLimits, Reference, Rule,
    SocGuards,
};

/// The default bus's envelope (`ems_plant::Plant::envelope`) for the 1314 s reference trip.
fn envelope() -> PlanEnvelope {
    PlanEnvelope {
        p_bat_min_w: -336_300.0,
        p_bat_max_w: 860_400.0,
        p_sc_min_w: -467_700.0,
        p_sc_max_w: 439_500.0,
        soc_sc_min: 0.50,
        soc_sc_max: 0.99,
        dt_s: 1.0,
        position_min_s: 0.0,
        position_max_s: Some(1_314.0),
        tolerances: Default::default(),
    }
}

/// A 1200 s plan from t = 0 with a varying demand.
fn reference() -> Reference {
    let demand: Vec<f64> = (0..1200)
        .map(|k| 150_000.0 * (f64::from(k) * 0.05).sin())
        .collect();
    let sc: Vec<f64> = demand.iter().map(|d| 0.9 * d - 20_000.0).collect();
    let bat = demand.iter().zip(&sc).map(|(d, s)| d - s).collect();
    Reference {
        start_s: 0.0,
        dt_s: 1.0,
        valid_for_s: 60.0,
        p_demand_ref_w: demand,
        p_bat_ref_w: bat,
        p_sc_ref_w: sc,
        rule: Some(Rule {
            slope: 0.95,
            intercept_w: -26_000.0,
        }),
    }
}

fn bench(c: &mut Criterion) {
    let limits = PowerLimits::new(-336_000.0, 860_000.0, -450_000.0, 430_000.0)
        .unwrap()
        .with_sc_guard(-450_000.0, 120_000.0)
        .unwrap();
    let soc_sc_ref = vec![0.8; 1201];
    let offer = PlanOffer {
        reference: reference(),
        soc_sc_ref: Some(&soc_sc_ref),
        guards: Some(SocGuards::DEFAULT),
    };
    let envelope = envelope();

    let mut following = OnboardController::new(ControllerConfig::default()).unwrap();
    following.offer(offer.clone(), &envelope, 0.0).unwrap();
    following.set_soc_sc_target(0.8).unwrap();
    let mut k = 0u32;
    c.bench_function("step following the reference", |b| {
        b.iter(|| {
            k = (k + 1) % 60;
            following.step(
                black_box(f64::from(k)),
                black_box(120_000.0),
                black_box(0.7),
                &limits,
            )
        })
    });
    let mut fallback = OnboardController::new(ControllerConfig::default()).unwrap();
    fallback.set_soc_sc_target(0.8).unwrap();
    c.bench_function("step on the sustaining fallback", |b| {
        b.iter(|| {
            fallback.step(
                black_box(10.0),
                black_box(120_000.0),
                black_box(0.7),
                &limits,
            )
        })
    });
    c.bench_function("acceptance check of a 1200 s plan", |b| {
        b.iter(|| envelope.check(black_box(&offer), black_box(30.0)))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
