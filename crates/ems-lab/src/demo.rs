//! `ems-lab demo`: the whole system in one command. Starts the cloud planning
//! service (the `ems-cloud` library) on a loopback port, drives a small virtual
//! fleet (the `ems-bus` library) against it over real HTTP through a peak and an
//! off-peak trip, then prints the fleet report and the paper-style comparison
//! (proposed vs pure rule-based vs optimal DP vs battery only) and writes plots.
//! While the fleet runs, the cloud's dashboard is at the printed URL (with a throwaway
//! viewer token); on a terminal it stays up after the fleet until Enter is pressed.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use chrono::{Datelike, NaiveDate, Weekday};
use ems_sim::experiments::ComparisonReport;
use ems_sim::{run_strategy, Scenario, SimConfig, Strategy};
use hess_model::{BusModel, DriveCycle, SyntheticCycleParams};
use serde_json::json;

/// Options of `ems-lab demo`. Without options everything runs on embedded
/// synthetic data: a synthetic route and a synthetic boardings history.
#[derive(clap::Args)]
pub struct DemoArgs {
    /// Real data directory (boardings, weather, calendar; and china_bus_cycle.csv if present).
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// Bus line of the boardings file in --data-dir.
    #[arg(long, default_value_t = 11)]
    line: u32,
    /// Drive cycle CSV for the route [default: the China cycle in --data-dir, else the synthetic route].
    #[arg(long)]
    cycle: Option<PathBuf>,
    /// Day of the trips, YYYY-MM-DD [default: the last workday in the data].
    #[arg(long)]
    date: Option<String>,
    /// Peak hour of the day (a trip starts then).
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u8).range(0..=23))]
    peak_hour: u8,
    /// Off-peak hour of the day (a trip starts then).
    #[arg(long, default_value_t = 12, value_parser = clap::value_parser!(u8).range(0..=23))]
    offpeak_hour: u8,
    /// Virtual buses in the fleet (half start at the peak hour, half off-peak).
    #[arg(long, default_value_t = 6, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    buses: u64,
    /// Simulated seconds per wall second for the fleet.
    #[arg(long, default_value_t = 100.0)]
    time_scale: f64,
    /// Folder for the SVG plots.
    #[arg(long, default_value = "ems-demo-output")]
    out: PathBuf,
    /// Print one JSON object on stdout instead of tables.
    #[arg(long)]
    json: bool,
}

fn last_workday(data: &plf::Dataset) -> Result<NaiveDate> {
    let mut dates = data.boardings().dates();
    dates.sort();
    dates
        .iter()
        .rev()
        .find(|d| !matches!(d.weekday(), Weekday::Sat | Weekday::Sun))
        .copied()
        .context("the boardings data has no workday")
}

/// A random bearer token for the demo's fleet (128 bits from the standard library's
/// per-process random hash keys: no extra dependency for a throwaway secret).
fn demo_token() -> String {
    use std::hash::{BuildHasher, Hasher};
    let part = || {
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u128(
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos()),
        );
        h.finish()
    };
    format!("demo-{:016x}{:016x}", part(), part())
}

pub fn run(args: DemoArgs) -> Result<()> {
    if !(args.time_scale.is_finite() && (0.1..=10_000.0).contains(&args.time_scale)) {
        bail!(
            "--time-scale {}: must be in [0.1, 10000] simulated seconds per wall second",
            args.time_scale
        );
    }
    if args.peak_hour == args.offpeak_hour {
        bail!("--peak-hour and --offpeak-hour must differ");
    }
    let t0 = Instant::now();
    let say = |msg: &str| {
        if !args.json {
            eprintln!("[{:>5.1} s] {msg}", t0.elapsed().as_secs_f64());
        }
    };

    // 1. Data: boardings history and the route.
    let data = match &args.data_dir {
        Some(dir) => plf::Dataset::load_dir(dir, args.line)
            .with_context(|| format!("--data-dir {}", dir.display()))?,
        None => plf::synthetic_dataset(),
    };
    let date = match &args.date {
        Some(d) => NaiveDate::parse_from_str(d, "%Y-%m-%d")
            .with_context(|| format!("--date `{d}`: expected YYYY-MM-DD"))?,
        None => last_workday(&data)?,
    };
    let china = args
        .data_dir
        .as_ref()
        .map(|d| d.join("china_bus_cycle.csv"))
        .filter(|p| p.exists());
    let cycle_path = args.cycle.clone().or(china);
    let cycle = match &cycle_path {
        Some(p) => DriveCycle::load_csv(p)?,
        None => DriveCycle::synthetic(&SyntheticCycleParams::default())?,
    };
    say(&format!(
        "data: {} (line {}), trips on {date}, route {} ({} s, {:.2} km)",
        data.source,
        data.line,
        cycle.name(),
        cycle.steps(),
        cycle.distance_m() / 1000.0
    ));

    // 2. True and GBDT-predicted PLF over the day (the model trains on the days before).
    let hours: Vec<u8> = (0..24u8)
        .filter(|h| data.boardings().get(date, *h).is_some())
        .collect();
    if !hours.contains(&args.peak_hour) || !hours.contains(&args.offpeak_hour) {
        bail!(
            "{date} has no boardings at hour {} or {} in the data",
            args.peak_hour,
            args.offpeak_hour
        );
    }
    say("training the PLF predictor on the days before the trips");
    let day = plf::peak_offpeak(&data, date, &hours).context("predicting the day's PLF")?;
    let at = |h: u8| {
        day.iter()
            .find(|x| x.hour == h)
            .map(|x| (x.true_plf, x.predicted_plf))
            .context("hour missing")
    };
    let (peak, offpeak) = (at(args.peak_hour)?, at(args.offpeak_hour)?);

    // 3. The cloud service on a loopback port, and the fleet over HTTP.
    // Removed when the demo ends, whatever the outcome.
    let routes_dir = tempfile::Builder::new()
        .prefix("ems-demo-routes-")
        .tempdir()
        .context("creating a temporary routes directory")?;
    let route_id = if let Some(p) = &cycle_path {
        let name = p
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "route".into());
        std::fs::copy(p, routes_dir.path().join(format!("{name}.csv")))
            .with_context(|| format!("copying {}", p.display()))?;
        name
    } else {
        ems_cloud::routes::DEFAULT_ROUTE_ID.to_string()
    };
    let store_dir = tempfile::Builder::new()
        .prefix("ems-demo-store-")
        .tempdir()
        .context("creating a temporary store directory")?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let fleet = rt.block_on(async {
        // The demo's own store and fleet token, both gone when it ends: the cloud runs as
        // it would in production (authenticated), and nothing is left in the working dir.
        let token = demo_token();
        let mut tokens = ems_cloud::Tokens::default();
        tokens.add(ems_cloud::Role::Fleet, &token);
        // The dashboard's: read-only, as throwaway as the fleet's.
        let viewer_token = demo_token();
        tokens.add(ems_cloud::Role::Viewer, &viewer_token);
        let config = ems_cloud::Config {
            bind: "127.0.0.1:0".parse()?,
            data_dir: args.data_dir.clone(),
            line: args.line,
            routes_dir: cycle_path.as_ref().map(|_| routes_dir.path().to_path_buf()),
            database_url: format!("sqlite://{}", store_dir.path().join("ems.db").display()),
            tokens,
            ..ems_cloud::Config::default()
        };
        let state = ems_cloud::AppState::new(config).await?;
        say("cloud: training its PLF model");
        state.train_predictor().await?;
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(ems_cloud::serve_state(state, listener, async move {
            let _ = stop_rx.await;
        }));
        say(&format!(
            "cloud: serving on http://{addr}; fleet of {} buses at {}x",
            args.buses, args.time_scale
        ));
        say(&format!(
            "dashboard: http://{addr}/ (sign in with the viewer token {viewer_token})"
        ));
        let fc = ems_bus::fleet::FleetConfig {
            server: format!("http://{addr}"),
            buses: args.buses as usize,
            routes: vec![route_id.clone()],
            time_scale: args.time_scale,
            duration_s: cycle.duration_s(),
            seed: 2014,
            variation: ems_bus::fleet::FleetVariation {
                trip_hours: vec![u32::from(args.peak_hour), u32::from(args.offpeak_hour)],
                trip_date: date,
                utc_offset_s: 8 * 3600,
                actual_plf: (peak.0.min(offpeak.0), peak.0.max(offpeak.0)),
                // Each trip carries the load counted at its hour.
                actual_plf_by_hour: vec![
                    (u32::from(args.peak_hour), peak.0),
                    (u32::from(args.offpeak_hour), offpeak.0),
                ],
                join_under_way: false,
                // New batteries, as in the comparison below, so the figures compare.
                soh_choices: vec![1.0],
                ..Default::default()
            },
            // Logical time: each poll is answered before its bus moves on, so the demo's
            // figures do not depend on how busy the machine is (a real bus never waits).
            bus: ems_bus::BusConfig {
                wait_for_plans: true,
                ..Default::default()
            },
            progress: !args.json,
            token: ems_bus::Token::new(&token),
            ..Default::default()
        };
        let report = ems_bus::fleet::run_fleet(fc).await;
        // On a terminal the user may still be looking at the dashboard: keep it up until
        // Enter. Never otherwise (a script or CI would hang).
        if !args.json && std::io::stdin().is_terminal() {
            say(&format!(
                "fleet done; the dashboard stays up at http://{addr}/: press Enter to go on"
            ));
            let _ = tokio::task::spawn_blocking(|| {
                let mut line = String::new();
                std::io::stdin().read_line(&mut line)
            })
            .await;
        }
        let _ = stop_tx.send(());
        server.await.context("cloud task")??;
        report
    });
    let fleet = fleet?;
    say("fleet done; running the strategy comparison");

    // 4. The paper's comparison on the same route, for the peak and off-peak trips.
    let model = BusModel::default();
    let cfg = SimConfig::default();
    let mut comparison = Vec::new();
    for (t, p) in [peak, offpeak] {
        let scenario = Scenario::new(cycle.clone(), t, p);
        let results = Strategy::ALL
            .iter()
            .map(|s| run_strategy(*s, &model, &scenario, &cfg))
            .collect::<Result<Vec<_>, _>>()?;
        comparison.push(ComparisonReport {
            true_plf: t,
            predicted_plf: p,
            results,
        });
    }

    // 5. Plots.
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut plots = Vec::new();
    for (c, label) in comparison.iter().zip(["peak", "offpeak"]) {
        let path = args.out.join(format!("strategies_{label}.svg"));
        let runs: Vec<(&str, &ems_sim::StrategyResult)> =
            c.results.iter().map(|r| (r.strategy.name(), r)).collect();
        let title = format!(
            "{} trip on {date}: true PLF {:.0} %, predicted {:.0} %",
            label,
            c.true_plf * 100.0,
            c.predicted_plf * 100.0
        );
        crate::plots::strategy_figure(&path, &title, &runs)?;
        plots.push(path);
    }
    let path = args.out.join("plf_true_vs_predicted.svg");
    let series: Vec<(u8, f64, f64)> = day
        .iter()
        .map(|h| (h.hour, h.true_plf, h.predicted_plf))
        .collect();
    crate::plots::plf_figure(
        &path,
        &format!(
            "PLF on {date}: true vs GBDT prediction (line {})",
            data.line
        ),
        &series,
    )?;
    plots.push(path);

    if args.json {
        let v = json!({
            "date": date.to_string(),
            "route": {"id": route_id, "steps": cycle.steps(), "distance_m": cycle.distance_m()},
            "fleet": fleet,
            "plf": day,
            "comparison": comparison.iter().map(|c| json!({
                "true_plf": c.true_plf, "predicted_plf": c.predicted_plf,
                "strategies": c.results.iter().map(|r| (r.strategy.name().to_string(), json!({
                    "cost_usd": r.trip.settled_usd, "vs_optimal_pct": c.vs_optimal_pct(r),
                    "end_soc_sc": r.trip.soc_sc_end, "peak_c_rate": r.trip.peak_c_rate,
                }))).collect::<serde_json::Map<_, _>>(),
            })).collect::<Vec<_>>(),
            "plots": plots.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string(&v)?);
        return Ok(());
    }
    println!(
        "\n== Virtual fleet against the cloud ({} buses, {} s trips, {:.1} s wall) ==",
        fleet.buses, fleet.duration_s, fleet.wall_s
    );
    println!("{fleet}");
    println!(
        "\n== PLF on {date} (line {}, {}) ==",
        data.line, data.source
    );
    println!("{:>5} {:>9} {:>12}", "hour", "true %", "predicted %");
    for h in &day {
        println!(
            "{:>5} {:>9.1} {:>12.1}",
            h.hour,
            h.true_plf * 100.0,
            h.predicted_plf * 100.0
        );
    }
    for (c, label) in comparison.iter().zip(["peak", "off-peak"]) {
        println!(
            "\n== {label} trip: true PLF {:.0} %, predicted {:.0} % (settled cost) ==",
            c.true_plf * 100.0,
            c.predicted_plf * 100.0
        );
        crate::reproduce::print_comparison(c);
    }
    println!("\nplots written to {}:", args.out.display());
    for p in &plots {
        println!("  {}", p.display());
    }
    Ok(())
}
