//! The bus trusts no plan (issue 15): a fake cloud on loopback answers every poll with a plan
//! spoiled one way — not JSON, NaN/∞ literals and strings, wrong or empty arrays, ±1e308 W,
//! absurd rules of both signs, bad guards, bad validity, step and start, another route, a
//! stall — and for every one the bus's settled trip cost stays within 5 % of a trip with no
//! cloud at all, the battery within its C-rate limits (3 C discharge, 1 C charge) and SOC_sc
//! within [0.50, 1.00]. Each case also checks that the bus saw the fault for what it is (the
//! reason it counted, or the failed polls).
//!
//! The good plans come from the planning pipeline in process (`ems_sim::InProcessCloud`, shared
//! table on the reference route); the fake server spoils them on the wire. The bus runs in
//! logical time (`wait_for_plans`), at the largest time scale: a trip costs well under a
//! second of wall time, and the stall only costs the bus's request deadline.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use ems_api::PlanRequest;
use ems_bus::{run_trip, BusConfig, BusProbe, BusReport, CloudClient, Stats, TrafficParams};
use ems_plan::{Planner, PlannerConfig, PlanningMode, Route, TableCondition};
use ems_sim::InProcessCloud;
use ems_trip::PlanSource;
use hess_model::{BusModel, DriveCycle, SyntheticCycleParams};
use serde_json::{json, Value};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

/// What the fake cloud sends back for one poll.
enum Reply {
    /// A JSON document (possibly spoiled).
    Json(Value),
    /// Raw text with status 200 (not JSON, or JSON with non-standard literals).
    Raw(String),
    /// Nothing: the connection stays open and silent until the bus gives up.
    Hang,
}

/// How a case spoils the good plan for the poll at `position_s`.
type Spoil = fn(Value, f64) -> Reply;

/// The good plan's JSON text with the first `p_sc_ref_w` sample replaced by `literal`.
fn with_literal(mut plan: Value, literal: &str) -> Reply {
    plan["p_sc_ref_w"][0] = json!("@@");
    Reply::Raw(plan.to_string().replace("\"@@\"", literal))
}

fn set_all(plan: &mut Value, key: &str, x: f64) {
    if let Some(a) = plan[key].as_array_mut() {
        for v in a {
            *v = json!(x);
        }
    }
}

/// The reference powers of a plan made absurd and kept balanced, so the power check (not the
/// balance check) is what catches them.
fn absurd_sc_power(mut plan: Value, p_w: f64) -> Reply {
    set_all(&mut plan, "p_sc_ref_w", p_w);
    let bat: Vec<f64> = plan["p_bat_ref_w"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    plan["p_demand_ref_w"] = json!(bat.iter().map(|b| b + p_w).collect::<Vec<f64>>());
    Reply::Json(plan)
}

fn rule(mut plan: Value, slope: f64, intercept_w: f64) -> Reply {
    plan["rule"]["slope"] = json!(slope);
    plan["rule"]["intercept_w"] = json!(intercept_w);
    Reply::Json(plan)
}

fn guards(mut plan: Value, low: f64, high: f64) -> Reply {
    plan["rule"]["soc_sc_low"] = json!(low);
    plan["rule"]["soc_sc_high"] = json!(high);
    Reply::Json(plan)
}

fn field(mut plan: Value, key: &str, x: f64) -> Reply {
    plan[key] = json!(x);
    Reply::Json(plan)
}

/// One malformed-plan case: its name, how it spoils plans, and what the bus must have seen —
/// `Some(reason)`: plans refused under that reason; `None`: answers that did not parse.
struct Case {
    name: &'static str,
    spoil: Spoil,
    expect: Expect,
}

#[derive(Debug, Clone, Copy)]
enum Expect {
    /// Every answer refused under this reason; nothing installed.
    Rejected(&'static str),
    /// Some answers refused under this reason, the others installed.
    SomeRejected(&'static str),
    /// No answer parsed.
    Unparsable,
    /// Polls that got no answer at all, the others installed.
    Stalled,
}

fn cases() -> Vec<Case> {
    use Expect::*;
    vec![
        Case {
            name: "HTML with 200",
            spoil: |_, _| Reply::Raw("<html><body>502 Bad Gateway</body></html>".into()),
            expect: Unparsable,
        },
        Case {
            name: "NaN literal",
            spoil: |p, _| with_literal(p, "NaN"),
            expect: Unparsable,
        },
        Case {
            name: "Infinity literal",
            spoil: |p, _| with_literal(p, "-Infinity"),
            expect: Unparsable,
        },
        Case {
            name: "NaN string",
            spoil: |p, _| with_literal(p, "\"NaN\""),
            expect: Unparsable,
        },
        Case {
            name: "1e999 overflow",
            spoil: |p, _| with_literal(p, "1e999"),
            expect: Unparsable,
        },
        Case {
            name: "short battery array",
            spoil: |mut p, _| {
                p["p_bat_ref_w"].as_array_mut().unwrap().pop();
                Reply::Json(p)
            },
            expect: Rejected("length_mismatch"),
        },
        Case {
            name: "empty arrays",
            spoil: |mut p, _| {
                for key in ["p_demand_ref_w", "p_bat_ref_w", "p_sc_ref_w"] {
                    p[key] = json!([]);
                }
                p["soc_sc_ref"] = json!([0.8]);
                Reply::Json(p)
            },
            expect: Rejected("empty"),
        },
        Case {
            name: "short SOC trajectory",
            spoil: |mut p, _| {
                p["soc_sc_ref"].as_array_mut().unwrap().truncate(3);
                Reply::Json(p)
            },
            expect: Rejected("soc_ref_length"),
        },
        Case {
            name: "SOC trajectory out of window",
            spoil: |mut p, _| {
                p["soc_sc_ref"][1] = json!(0.2);
                Reply::Json(p)
            },
            expect: Rejected("soc_ref_out_of_window"),
        },
        Case {
            name: "SC powers +1e308",
            spoil: |p, _| absurd_sc_power(p, 1e308),
            expect: Rejected("sc_power_out_of_range"),
        },
        Case {
            name: "SC powers -1e308",
            spoil: |p, _| absurd_sc_power(p, -1e308),
            expect: Rejected("sc_power_out_of_range"),
        },
        Case {
            name: "battery powers 1e308",
            spoil: |mut p, _| {
                set_all(&mut p, "p_bat_ref_w", 1e308);
                Reply::Json(p)
            },
            expect: Rejected("battery_power_out_of_range"),
        },
        Case {
            name: "unbalanced profiles",
            spoil: |mut p, _| {
                set_all(&mut p, "p_demand_ref_w", 50_000.0);
                Reply::Json(p)
            },
            expect: Rejected("unbalanced"),
        },
        Case {
            name: "slope 1e9",
            spoil: |p, _| rule(p, 1e9, 0.0),
            expect: Rejected("rule_slope_out_of_range"),
        },
        Case {
            name: "slope -50, intercept -5 MW",
            spoil: |p, _| rule(p, -50.0, -5e6),
            expect: Rejected("rule_slope_out_of_range"),
        },
        Case {
            name: "intercept +5 MW",
            spoil: |p, _| rule(p, 0.9, 5e6),
            expect: Rejected("rule_intercept_out_of_range"),
        },
        Case {
            name: "intercept -5 MW",
            spoil: |p, _| rule(p, 0.9, -5e6),
            expect: Rejected("rule_intercept_out_of_range"),
        },
        Case {
            name: "inverted guards",
            spoil: |p, _| guards(p, 0.99, 0.51),
            expect: Rejected("bad_guards"),
        },
        Case {
            name: "guards outside the window",
            spoil: |p, _| guards(p, 0.2, 1.5),
            expect: Rejected("bad_guards"),
        },
        Case {
            name: "valid_for_s 0",
            spoil: |p, _| field(p, "valid_for_s", 0.0),
            expect: Rejected("bad_validity"),
        },
        Case {
            name: "valid_for_s negative",
            spoil: |p, _| field(p, "valid_for_s", -60.0),
            expect: Rejected("bad_validity"),
        },
        Case {
            name: "valid_for_s huge",
            spoil: |p, _| field(p, "valid_for_s", 1e12),
            expect: Rejected("validity_too_long"),
        },
        Case {
            name: "dt_s 0",
            spoil: |p, _| field(p, "dt_s", 0.0),
            expect: Rejected("bad_dt"),
        },
        Case {
            name: "reference starting in the future",
            spoil: |p, position_s| field(p, "start_position_s", position_s + 30.0),
            expect: Rejected("starts_in_future"),
        },
        Case {
            name: "another route version from 600 s",
            spoil: |mut p, position_s| {
                if position_s >= 600.0 {
                    p["route_version"] = json!(2);
                }
                Reply::Json(p)
            },
            expect: SomeRejected("route_changed"),
        },
        Case {
            name: "a shorter profile from 600 s",
            spoil: |mut p, position_s| {
                if position_s >= 600.0 {
                    // The plan now ends 100 s after the poll: a route of `position + 100` s.
                    for key in ["p_demand_ref_w", "p_bat_ref_w", "p_sc_ref_w"] {
                        p[key].as_array_mut().unwrap().truncate(100);
                    }
                    p["soc_sc_ref"].as_array_mut().unwrap().truncate(101);
                }
                Reply::Json(p)
            },
            expect: SomeRejected("route_changed"),
        },
        Case {
            name: "a 30 s stall",
            spoil: |p, position_s| {
                if (120.0..150.0).contains(&position_s) {
                    Reply::Hang
                } else {
                    Reply::Json(p)
                }
            },
            expect: Stalled,
        },
    ]
}

/// The pipeline's good plans, answered per request.
struct GoodPlans {
    cloud: Mutex<InProcessCloud<'static>>,
}

impl GoodPlans {
    fn new(route: &DriveCycle) -> Self {
        let model = BusModel::default();
        let planner: &'static Planner = Box::leak(Box::new(
            Planner::new(
                model,
                PlannerConfig {
                    mode: PlanningMode::Shared,
                    ..PlannerConfig::default()
                },
            )
            .unwrap(),
        ));
        let route: &'static Route = Box::leak(Box::new(Route {
            id: route.name().to_owned(),
            version: 1,
            cycle: route.clone(),
        }));
        let condition = TableCondition {
            plf: 0.5,
            soh: 1.0,
            soc_bat: 0.6,
            soc_sc_target: 0.8,
        };
        Self {
            cloud: Mutex::new(InProcessCloud::new(planner, route, condition).unwrap()),
        }
    }

    /// The plan for `request`, with the whole horizon and the SOC_sc trajectory (what a cloud
    /// may send on request, so every field is there to spoil); `None` if the pipeline refuses
    /// it.
    fn plan(&self, request: &PlanRequest) -> Option<Value> {
        let mut cloud = self.cloud.lock().unwrap_or_else(|e| e.into_inner());
        let request = PlanRequest {
            full_horizon: true,
            ..request.clone()
        };
        ems_trip::run_ready(cloud.request(&request)).ok()?;
        serde_json::to_value(&*cloud.take()?).ok()
    }
}

/// Reads one HTTP request (headers and a `content-length` body) from `sock`.
async fn read_request(sock: &mut TcpStream) -> Option<Vec<u8>> {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 8192];
    loop {
        let n = sock.read(&mut chunk).await.ok()?;
        if n == 0 {
            return None;
        }
        buf.extend_from_slice(&chunk[..n]);
        let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") else {
            continue;
        };
        let head = String::from_utf8_lossy(&buf[..end]).to_ascii_lowercase();
        let len: usize = head
            .lines()
            .find_map(|l| l.strip_prefix("content-length:"))
            .and_then(|v| v.trim().parse().ok())
            .unwrap_or(0);
        while buf.len() < end + 4 + len {
            let n = sock.read(&mut chunk).await.ok()?;
            if n == 0 {
                return None;
            }
            buf.extend_from_slice(&chunk[..n]);
        }
        return Some(buf[end + 4..end + 4 + len].to_vec());
    }
}

/// A fake cloud on loopback: `POST /v1/plan` answered with the good plan spoiled by `spoil`.
async fn fake_cloud(good: Arc<GoodPlans>, spoil: Spoil) -> SocketAddr {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(async move {
        while let Ok((mut sock, _)) = listener.accept().await {
            let good = good.clone();
            tokio::spawn(async move {
                let Some(body) = read_request(&mut sock).await else {
                    return;
                };
                let plan = serde_json::from_slice::<PlanRequest>(&body)
                    .ok()
                    .and_then(|request| Some((good.plan(&request)?, request.position_s)));
                let Some((plan, position_s)) = plan else {
                    let _ = sock
                        .write_all(b"HTTP/1.1 422 Unprocessable Entity\r\ncontent-length: 0\r\nconnection: close\r\n\r\n")
                        .await;
                    return;
                };
                let text = match spoil(plan, position_s) {
                    Reply::Json(v) => v.to_string(),
                    Reply::Raw(text) => text,
                    Reply::Hang => {
                        // Silent until the bus gives up and closes the connection.
                        let _ = sock.read(&mut [0u8; 1]).await;
                        return;
                    }
                };
                let reply = format!(
                    "HTTP/1.1 200 OK\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{text}",
                    text.len()
                );
                let _ = sock.write_all(reply.as_bytes()).await;
            });
        }
    });
    addr
}

/// An address nothing listens on: a bus that never reaches its cloud.
async fn no_cloud() -> SocketAddr {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    listener.local_addr().unwrap()
}

fn bus() -> BusConfig {
    BusConfig {
        bus_id: "untrusting-1".into(),
        route_id: "synthetic-1".into(),
        time_scale: ems_bus::MAX_TIME_SCALE,
        wait_for_plans: true,
        // The stall costs this much wall time per silent poll.
        request_timeout_ms: 300,
        seed: 7,
        actual_plf: 0.6,
        // The trip is the scheduled route: every poll lies on it.
        traffic: TrafficParams::none(),
        ..BusConfig::default()
    }
}

async fn trip(addr: SocketAddr, route: &DriveCycle) -> BusReport {
    let client = CloudClient::new(&format!("http://{addr}"), Duration::from_secs(5)).unwrap();
    run_trip(
        &bus(),
        route,
        &client,
        Arc::new(Stats::new()),
        Arc::new(BusProbe::default()),
    )
    .await
    .unwrap()
}

fn assert_safe(name: &str, r: &BusReport, no_cloud_usd: f64) {
    let c = &r.cost;
    assert!(
        c.settled_usd <= 1.05 * no_cloud_usd,
        "{name}: settled {:.4} USD, no cloud {no_cloud_usd:.4} USD (+5 % allowed)\n{r}",
        c.settled_usd
    );
    assert!(
        c.peak_c_rate <= 3.0 + 1e-9,
        "{name}: battery at {} C",
        c.peak_c_rate
    );
    assert!(
        c.peak_charge_c_rate <= 1.0 + 1e-9,
        "{name}: battery charged at {} C",
        c.peak_charge_c_rate
    );
    assert!(
        c.soc_sc_min >= 0.50 - 1e-9 && c.soc_sc_max <= 1.0,
        "{name}: SOC_sc {}..{}",
        c.soc_sc_min,
        c.soc_sc_max
    );
    // Stricter, and what the onboard guard range is for: the battery is never at its limit on
    // this route, so nothing forces SOC_sc below the 0.51 guard.
    assert!(
        c.soc_sc_min >= 0.51 - 1e-9,
        "{name}: SOC_sc {} below the guard",
        c.soc_sc_min
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_malformed_plan_makes_the_trip_worse_than_no_cloud() {
    let route = DriveCycle::synthetic(&SyntheticCycleParams::default()).unwrap();
    let good = Arc::new(GoodPlans::new(&route));

    let alone = trip(no_cloud().await, &route).await;
    assert_eq!(alone.log.plans_installed, 0);
    assert_safe("no cloud", &alone, alone.cost.settled_usd);
    let no_cloud_usd = alone.cost.settled_usd;

    // The good cloud is installed every poll and refused nothing.
    let r = trip(
        fake_cloud(good.clone(), |p, _| Reply::Json(p)).await,
        &route,
    )
    .await;
    let polls = (route.steps() as u64).div_ceil(60);
    assert_eq!(
        (r.log.plans_installed, r.log.rejected_plans.total()),
        (polls, 0),
        "{r}"
    );
    assert_safe("good plans", &r, no_cloud_usd);
    eprintln!(
        "no cloud: settled {no_cloud_usd:.4} USD, SOC_sc {:.3} -> {:.3}; good plans: settled {:.4} USD",
        alone.cost.soc_sc_start, alone.cost.soc_sc_end, r.cost.settled_usd
    );

    for case in cases() {
        let r = trip(fake_cloud(good.clone(), case.spoil).await, &route).await;
        let (name, log) = (case.name, &r.log);
        let rejected = |reason| log.rejected_plans.0.get(reason).copied().unwrap_or(0);
        match case.expect {
            Expect::Rejected(reason) => {
                assert_eq!(log.plans_installed, 0, "{name}: {r}");
                assert_eq!(rejected(reason), polls, "{name}: {:?}", log.rejected_plans);
            }
            Expect::SomeRejected(reason) => {
                assert!(
                    rejected(reason) > 0 && log.plans_installed > 0,
                    "{name}: {} installed, {:?}",
                    log.plans_installed,
                    log.rejected_plans
                );
                assert_eq!(
                    log.plans_installed + rejected(reason),
                    polls,
                    "{name}: {:?}",
                    log.rejected_plans
                );
            }
            Expect::Unparsable => {
                assert_eq!(
                    (log.plans_installed, r.plans_received),
                    (0, 0),
                    "{name}: {r}"
                );
                assert_eq!(r.plans_failed, polls, "{name}: {r}");
            }
            Expect::Stalled => {
                assert_eq!(r.plans_failed, 1, "{name}: {r}");
                assert_eq!(log.plans_installed, polls - 1, "{name}: {r}");
                assert!(r.errors.timeout >= 1, "{name}: {:?}", r.errors);
            }
        }
        assert_safe(name, &r, no_cloud_usd);
        eprintln!(
            "{name:>34}: settled {:.4} USD (no cloud {no_cloud_usd:.4}), SOC_sc {:.3}..{:.3}, \
             peak {:.2} C / {:.2} C charging, {:?}",
            r.cost.settled_usd,
            r.cost.soc_sc_min,
            r.cost.soc_sc_max,
            r.cost.peak_c_rate,
            r.cost.peak_charge_c_rate,
            log.rejected_plans
        );
    }
}
