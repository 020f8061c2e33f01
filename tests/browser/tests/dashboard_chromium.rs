//! The dashboard in a real browser: the cloud (authenticated) and a small fleet run, headless
//! Chromium opens the page, a viewer token is typed in, and the test checks that the fleet
//! table lists the running buses with their current trip's cost so far, that every view's
//! charts draw data, that a live event arrives and changes the page, that the page fits a
//! phone held sideways, and that the browser saw no console error. Screenshots of each view are saved (in `EMS_SCREENSHOT_DIR`
//! when set, e.g. `docs/dashboard`, else under the target directory).
//!
//! `EMS_BROWSER_WARMUP_S` (default 0) lets the fleet run that long before the browser opens,
//! so the screenshots for the README show some history.
//!
//! Needs `chromium` and `chromedriver` (`tests/browser/run.sh` installs the Debian packages
//! and runs this test); every wait is a poll with a generous bound, never a fixed sleep.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::Duration;

use ems_browser::{Chromedriver, Session};
use ems_bus::{run_fleet, FleetConfig, Token};
use ems_e2e::{short_route, small_config, TestCloud};

const FLEET_TOKEN: &str = "browser-fleet-token";
const VIEWER_TOKEN: &str = "browser-viewer-token-7f3a";
const BUSES: usize = 4;

/// Bound of every wait in the browser (a loaded machine can be slow; nothing here is timed).
const WAIT: Duration = Duration::from_secs(180);

/// Collects errors before the page's own scripts run.
const ERROR_HOOK: &str = r#"
window.__errors = [];
const origError = console.error.bind(console);
console.error = (...a) => { window.__errors.push("console.error: " + a.join(" ")); origError(...a); };
window.addEventListener("error", (e) => window.__errors.push("error: " + (e.message || e.type)));
window.addEventListener("unhandledrejection", (e) => window.__errors.push("unhandled rejection: " + e.reason));
"#;

fn screenshot_dir() -> PathBuf {
    std::env::var_os("EMS_SCREENSHOT_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("dashboard"))
}

/// A script true once the first series path matching `css` is drawn with `n` points or more.
fn points(css: &str, n: u32) -> String {
    format!(
        "const p = document.querySelector({css:?}); return !!p && Number(p.dataset.points) >= {n};"
    )
}

async fn drive(s: &Session, url: &str, expected: &BTreeSet<String>) -> anyhow::Result<()> {
    let shots = screenshot_dir();
    s.on_new_document(ERROR_HOOK).await?;
    s.goto(url).await?;
    let field = s.find("#token").await?;
    s.type_into(&field, VIEWER_TOKEN).await?;
    s.click(&s.find("#login").await?).await?;

    // The fleet table lists every running bus, one row each with its data-bus-id.
    let listed = s
        .wait_for(
            "every bus in the fleet table",
            &format!(
                "const ids = [...document.querySelectorAll('#fleet-table tbody tr[data-bus-id]')].map(r => r.dataset.busId);
                 return ids.length >= {BUSES} ? ids : null;"
            ),
            WAIT,
        )
        .await?;
    let listed: BTreeSet<String> = serde_json::from_value(listed)?;
    assert_eq!(
        &listed, expected,
        "the table lists exactly the running buses"
    );

    // The current trip's columns: a running bus's cost so far is filled in from the progress
    // its polls carry (a dollar amount, not the dash of a bus without progress), and grows
    // past zero once it has driven between two polls.
    let header = s
        .eval("return [...document.querySelectorAll('#fleet-table th')].map(th => th.dataset.key)")
        .await?;
    let header: Vec<String> = serde_json::from_value(header)?;
    for key in ["fallback", "rejected", "cost_so_far"] {
        assert!(
            header.iter().any(|k| k == key),
            "no {key} column: {header:?}"
        );
    }
    let filled = s
        .wait_for(
            "a running bus's current-trip cost above zero",
            r"const cells = [...document.querySelectorAll('#fleet-table tbody tr[data-bus-id] td.cost-so-far')]
                 .map(td => td.textContent).filter(t => /^\$\d+\.\d{3}$/.test(t) && Number(t.slice(1)) > 0);
             return cells.length > 0 ? cells : null;",
            WAIT,
        )
        .await?;
    assert!(filled.as_array().is_some_and(|c| !c.is_empty()), "{filled}");

    // The token is kept for the session and never put in the address.
    let href = s.eval("return location.href").await?;
    assert!(!href.to_string().contains(VIEWER_TOKEN), "{href}");
    let kept = s
        .eval("return sessionStorage.getItem('ems-dashboard-token')")
        .await?;
    assert_eq!(kept.as_str(), Some(VIEWER_TOKEN));

    // A live event arrives: the counter moves after a new plan, and the page says what it was.
    s.wait_for(
        "the event stream to connect",
        "return !document.querySelector('#live-dot').classList.contains('off')",
        WAIT,
    )
    .await?;
    let before = s
        .eval("return Number(document.querySelector('#event-count').textContent)")
        .await?
        .as_f64()
        .unwrap_or(0.0);
    s.wait_for(
        "a plan_issued event after the first reading",
        &format!(
            "return Number(document.querySelector('#event-count').textContent) > {before}
                && document.querySelector('#last-event').textContent.includes('plan_issued');"
        ),
        WAIT,
    )
    .await?;
    s.screenshot(&shots.join("fleet.png")).await?;

    // A bus's detail: SOC_sc sent and the planned reference over the trip, its rule.
    s.click(
        &s.find("#fleet-table tbody tr[data-bus-id='bus-00000']")
            .await?,
    )
    .await?;
    s.wait_for(
        "SOC_sc sent at two plans or more",
        &points("#chart-bus-soc path.series.s0", 2),
        WAIT,
    )
    .await?;
    s.wait_for(
        "the planned reference",
        &points("#chart-bus-soc path.series.s1", 2),
        WAIT,
    )
    .await?;
    s.wait_for(
        "the rule's slope",
        &points("#chart-bus-slope path.series", 1),
        WAIT,
    )
    .await?;
    s.screenshot(&shots.join("bus.png")).await?;

    // PLF by hour: predicted at once, observed once a trip has been reported.
    s.click(&s.find("#nav button[data-view='plf']").await?)
        .await?;
    s.wait_for(
        "predicted PLF",
        &points(".plf-chart path.series.s0", 1),
        WAIT,
    )
    .await?;
    s.wait_for(
        "observed PLF (from a trip report)",
        &points(".plf-chart path.series.s1", 1),
        WAIT,
    )
    .await?;
    s.screenshot(&shots.join("plf.png")).await?;

    // Service health: one sample per 10 s, so two points after the first window closes.
    s.click(&s.find("#nav button[data-view='service']").await?)
        .await?;
    for chart in ["#chart-plans", "#chart-queue", "#chart-p99", "#chart-hits"] {
        s.wait_for(
            &format!("two samples in {chart}"),
            &points(&format!("{chart} path.series"), 2),
            WAIT,
        )
        .await?;
    }
    let rate = s
        .eval("return document.querySelector('#chart-plans path.series').getAttribute('d')")
        .await?;
    assert!(rate.as_str().is_some_and(|d| d.contains('L')), "{rate}");
    s.screenshot(&shots.join("service.png")).await?;

    // Routes with their speed profiles and versions.
    s.click(&s.find("#nav button[data-view='routes']").await?)
        .await?;
    s.wait_for(
        "the fleet's routes' speed profiles",
        "const ids = [...document.querySelectorAll('.route')]
             .filter(r => Number(r.querySelector('path.series')?.dataset.points) > 10)
             .map(r => r.dataset.routeId);
         return ids.includes('short-9') && ids.includes('short-5');",
        WAIT,
    )
    .await?;
    let versions = s
        .eval("return document.querySelectorAll('.route li').length")
        .await?;
    assert!(versions.as_u64().unwrap_or(0) >= 2, "{versions}");
    s.screenshot(&shots.join("routes.png")).await?;

    // A phone held sideways: the page fits its width (the table scrolls in its own box).
    s.set_window(844, 390).await?;
    s.click(&s.find("#nav button[data-view='fleet']").await?)
        .await?;
    s.wait_for(
        "the fleet table on a phone",
        "return document.querySelectorAll('#fleet-table tbody tr').length > 0",
        WAIT,
    )
    .await?;
    let overflow = s
        .eval("return document.documentElement.scrollWidth - document.documentElement.clientWidth")
        .await?;
    assert!(
        overflow.as_f64().unwrap_or(1.0) <= 1.0,
        "page wider than the phone by {overflow}px"
    );
    s.screenshot(&shots.join("fleet-phone.png")).await?;

    // No error in the page (hooked before its scripts) nor in the browser's console.
    let errors = s.eval("return window.__errors").await?;
    assert_eq!(errors, serde_json::json!([]), "errors in the page");
    let severe: Vec<_> = s
        .console_log()
        .await?
        .into_iter()
        .filter(|(level, _)| level == "SEVERE")
        .collect();
    assert!(severe.is_empty(), "console errors: {severe:?}");
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs chromium and chromedriver (tests/browser/run.sh installs them)"]
async fn dashboard_in_headless_chromium() {
    #[allow(deprecated)]
    let _ = rustls::crypto::ring::default_provider().install_default();
    let mut tokens = ems_cloud::Tokens::default();
    tokens.add(ems_cloud::Role::Fleet, FLEET_TOKEN);
    tokens.add(ems_cloud::Role::Viewer, VIEWER_TOKEN);
    let config = ems_cloud::Config {
        tokens,
        ..small_config()
    };
    let routes = vec![
        ("short-9".to_string(), short_route(9, 400.0)),
        ("short-5".to_string(), short_route(5, 300.0)),
    ];
    let mut cloud = TestCloud::start(config, routes).await.unwrap();
    // Long enough to outlast the test; aborted at its end.
    let fleet = tokio::spawn(run_fleet(FleetConfig {
        server: cloud.url(),
        buses: BUSES,
        routes: vec!["short-9".into(), "short-5".into()],
        time_scale: 20.0,
        duration_s: 20_000.0,
        progress: false,
        token: Token::new(FLEET_TOKEN),
        ..FleetConfig::default()
    }));
    let expected: BTreeSet<String> = (0..BUSES).map(|i| format!("bus-{i:05}")).collect();

    let warmup_s: u64 = std::env::var("EMS_BROWSER_WARMUP_S")
        .ok()
        .map(|v| v.parse().expect("EMS_BROWSER_WARMUP_S: whole seconds"))
        .unwrap_or(0);
    tokio::time::sleep(Duration::from_secs(warmup_s)).await;
    let driver = Chromedriver::start(Duration::from_secs(60)).await.unwrap();
    let session = Session::headless_chromium(&driver, 1280, 860)
        .await
        .unwrap();
    let outcome = drive(&session, &format!("{}/", cloud.url()), &expected).await;
    // Whatever the outcome: close the browser, stop chromedriver, the fleet and the cloud.
    session.quit().await;
    drop(driver);
    fleet.abort();
    let _ = fleet.await;
    cloud.stop().await.unwrap();
    outcome.unwrap();
}
