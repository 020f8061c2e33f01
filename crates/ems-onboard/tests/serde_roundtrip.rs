//! The cloud sends plans as JSON and the bus loads its configuration from files: every wire
//! and configuration type survives a serde round trip unchanged.

use ems_onboard::{
    ControllerConfig, FallbackReason, Fault, Mode, PlanEnvelope, PowerLimits, Reference, Rule,
    SocGuards, Split,
};

fn round_trip<T>(value: &T) -> T
where
    T: serde::Serialize + serde::de::DeserializeOwned,
{
    let json = serde_json::to_string(value).unwrap();
    serde_json::from_str(&json).unwrap()
}

#[test]
fn rule_round_trips() {
    let rule = Rule {
        slope: 0.731_234_5,
        intercept_w: -12_345.678,
    };
    assert_eq!(round_trip(&rule), rule);
}

#[test]
fn reference_round_trips() {
    let reference = Reference {
        start_s: 3_600.0,
        dt_s: 1.0,
        valid_for_s: 60.0,
        p_demand_ref_w: vec![0.0, 51_234.5, -80_000.25],
        p_bat_ref_w: vec![-1.0e-3, 20_000.0, -30_000.0],
        p_sc_ref_w: vec![1.0e-3, 31_234.5, -50_000.25],
        rule: Some(Rule {
            slope: 0.6,
            intercept_w: -2_000.0,
        }),
    };
    assert_eq!(round_trip(&reference), reference);
}

#[test]
fn config_round_trips_and_missing_fields_take_the_defaults() {
    let cfg = ControllerConfig {
        guards: SocGuards {
            soc_sc_low: 0.55,
            soc_sc_high: 0.95,
        },
        default_rule: Rule {
            slope: 0.4,
            intercept_w: 500.0,
        },
        fallback_sustain_w_per_soc: 1e5,
    };
    assert_eq!(round_trip(&cfg), cfg);
    let partial: ControllerConfig = serde_json::from_str(r#"{"soc_sc_low": 0.6}"#).unwrap();
    assert_eq!(
        partial,
        ControllerConfig {
            guards: SocGuards {
                soc_sc_low: 0.6,
                ..SocGuards::DEFAULT
            },
            ..ControllerConfig::default()
        }
    );
}

#[test]
fn limits_and_split_round_trip() {
    let limits = PowerLimits::new(-134_400.0, 403_200.0, -453_600.0, 453_600.0).unwrap();
    assert_eq!(round_trip(&limits), limits);
    let guarded = limits.with_sc_guard(-400_000.0, 20_000.0).unwrap();
    assert_eq!(round_trip(&guarded), guarded);
    for mode in [
        Mode::FollowReference,
        Mode::PureRule(FallbackReason::Expired),
        Mode::BatteryOnly(Fault::NonFiniteSoc),
    ] {
        let split = Split {
            p_bat_w: 1.5,
            p_sc_w: -2.5,
            p_unserved_w: 0.0,
            mode,
            limited: true,
        };
        assert_eq!(round_trip(&split), split);
    }
}

#[test]
fn the_envelope_round_trips_and_missing_tolerances_take_the_defaults() {
    let envelope = PlanEnvelope {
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
    };
    assert_eq!(round_trip(&envelope), envelope);
    let mut v = serde_json::to_value(&envelope).unwrap();
    v.as_object_mut().unwrap().remove("tolerances");
    assert_eq!(serde_json::from_value::<PlanEnvelope>(v).unwrap(), envelope);
}
