//! The control step runs on the vehicle control unit every second: it must not allocate.
//! A counting global allocator (per thread, so the test harness does not interfere) proves
//! it for every mode of the controller — and for the plan acceptance check, which runs once
//! per received plan.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use ems_onboard::{
    ControllerConfig, OnboardController, PlanEnvelope, PlanOffer, PowerLimits, Reference, Rule,
    SocGuards,
};

struct CountingAllocator;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards every call unchanged to the system allocator; it only counts.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
        // SAFETY: same contract as our caller's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was allocated by `System` with `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
        // SAFETY: same contract as our caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

/// The default bus's envelope (what `ems_plant::Plant::envelope` derives), at 1 Hz.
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
        position_max_s: Some(3_600.0),
        tolerances: Default::default(),
    }
}

#[test]
fn step_allocates_nothing_in_any_mode() {
    let limits = PowerLimits::new(-134_400.0, 403_200.0, -453_600.0, 453_600.0).unwrap();
    // The trip loop's limits: with the range that keeps SOC_sc inside the guards.
    let guarded = limits.with_sc_guard(-453_600.0, 20_000.0).unwrap();
    let mut ctl = OnboardController::new(ControllerConfig::default()).unwrap();
    // The sustaining fallback needs a target.
    ctl.set_soc_sc_target(0.8).unwrap();
    let mut sink = 0.0;
    let before = allocations();
    // No plan yet: default rule; and the fault paths.
    for (now_s, p_demand_w, soc_sc) in [(0.0, 1e5, 0.8), (0.0, f64::NAN, 0.8), (0.0, 1e5, f64::NAN)]
    {
        sink += ctl.step(now_s, p_demand_w, soc_sc, &limits).p_bat_w;
        sink += ctl.step(now_s, p_demand_w, soc_sc, &guarded).p_bat_w;
    }
    assert_eq!(allocations(), before, "step allocated without a plan");

    let reference = Reference {
        start_s: 10.0,
        dt_s: 1.0,
        valid_for_s: 60.0,
        p_demand_ref_w: vec![1e5; 1200],
        p_bat_ref_w: vec![4e4; 1200],
        p_sc_ref_w: vec![6e4; 1200],
        rule: Some(Rule {
            slope: 0.6,
            intercept_w: -2e3,
        }),
    };
    let soc_sc_ref = vec![0.8; 1201];
    let offer = PlanOffer {
        reference,
        soc_sc_ref: Some(&soc_sc_ref),
        guards: Some(SocGuards::DEFAULT),
    };
    let envelope = envelope();
    let before = allocations();
    envelope.check(&offer, 10.0).unwrap();
    assert_eq!(allocations(), before, "the acceptance check allocated");
    ctl.offer(offer, &envelope, 10.0).unwrap();
    let before = allocations();
    // Before the plan, following it, after its validity, and at both SOC guards.
    for k in 0..100 {
        let now_s = f64::from(k);
        let soc_sc = 0.45 + 0.006 * f64::from(k);
        let l = if k % 2 == 0 { &limits } else { &guarded };
        sink += ctl
            .step(now_s, 5e4 * f64::from(k % 7) - 1e5, soc_sc, l)
            .p_sc_w;
    }
    assert_eq!(allocations(), before, "step allocated with a plan");
    assert!(sink.is_finite());
}
