//! `ems-lab predictors`: evaluation of the four PLF predictors (Table 5, Fig. 19-21), the
//! time-ordered CV search (`--tune`), and the `--predict` form that answers a PLF from a
//! saved model.
//!
//! Without `--data-dir` it runs on the embedded synthetic history (its last 8 days are the
//! test range). With `--json`, stdout carries exactly one JSON object; progress and notes go
//! to stderr.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use chrono::{Datelike, NaiveDate};
use indicatif::{ProgressBar, ProgressStyle};
use plf::eval::Evaluation;
use plf::{Dataset, EvalConfig, Predictor, FEATURE_NAMES};

/// Arguments of `ems-lab predictors`.
#[derive(clap::Args)]
pub struct PredictorsArgs {
    /// Data directory laid out like ../shared/data (passenger_line{N}_hourly.csv,
    /// weather_guangdong_2014.csv, calendar_2014.csv). Default: the synthetic history.
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// Bus line.
    #[arg(long, default_value_t = 11)]
    line: u32,
    /// Last training date (inclusive), YYYY-MM-DD. Default: 2014-12-07 with --data-dir, the day
    /// before the test range otherwise (or the day before --test-from).
    #[arg(long)]
    train_to: Option<NaiveDate>,
    /// First test date. Default: the day after --train-to.
    #[arg(long)]
    test_from: Option<NaiveDate>,
    /// Last test date. Default: 6 days after --test-from (capped at the data's last date).
    #[arg(long)]
    test_to: Option<NaiveDate>,
    /// Print one JSON object on stdout instead of tables.
    #[arg(long)]
    json: bool,
    /// Write SVGs of Fig. 19, 20 and 21 into this directory.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Save the trained GBDT predictor (JSON) to this file.
    #[arg(long)]
    save_model: Option<PathBuf>,
    /// Run the time-ordered CV search over the training range and report it.
    #[arg(long)]
    tune: bool,
    /// Answer a PLF from a saved model: needs --model, --date and --hour (weather and
    /// calendar of the date come from --data-dir or the synthetic history).
    #[arg(long, requires_all = ["model", "date", "hour"])]
    predict: bool,
    /// Saved predictor (for --predict).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Date to predict (for --predict).
    #[arg(long)]
    date: Option<NaiveDate>,
    /// Hour to predict, 0..=23 (for --predict).
    #[arg(long)]
    hour: Option<u8>,
}

/// Runs the subcommand.
pub fn run(args: PredictorsArgs) -> anyhow::Result<()> {
    let data = load_data(&args)?;
    if args.predict {
        return predict(&args, &data);
    }
    let cfg = config(&args, &data)?;
    if args.tune {
        return tune(&args, &data, &cfg);
    }
    let bar = progress_bar(cfg.steps() as u64);
    let eval = plf::evaluate(&data, &cfg, &mut |msg| {
        bar.set_message(msg.to_string());
        bar.inc(1);
    })
    .context("evaluating the PLF predictors")?;
    bar.finish_and_clear();
    if let Some(path) = &args.save_model {
        let gbdt = eval.gbdt.as_ref().context("no GBDT was trained")?;
        gbdt.save(path)
            .with_context(|| format!("saving the GBDT predictor to {}", path.display()))?;
        eprintln!("saved the GBDT predictor to {}", path.display());
    }
    if let Some(dir) = &args.plot {
        plots::write_all(dir, &eval)
            .with_context(|| format!("writing plots to {}", dir.display()))?;
        eprintln!("wrote fig19_predictions.svg, fig20_learning_curve.svg, fig21_feature_importance.svg to {}", dir.display());
    }
    if args.json {
        println!("{}", serde_json::to_string(&eval)?);
    } else {
        print_tables(&eval);
    }
    Ok(())
}

fn load_data(args: &PredictorsArgs) -> anyhow::Result<Dataset> {
    match &args.data_dir {
        Some(dir) => Dataset::load_dir(dir, args.line)
            .with_context(|| format!("loading line {} from {}", args.line, dir.display())),
        None => {
            let p = plf::SynthParams {
                line: args.line,
                ..plf::SynthParams::default()
            };
            Ok(plf::synth::generate(&p))
        }
    }
}

fn config(args: &PredictorsArgs, data: &Dataset) -> anyhow::Result<EvalConfig> {
    let mut cfg = EvalConfig::default_for(data, args.data_dir.is_none())?;
    let last = data
        .boardings()
        .date_span()
        .map(|(_, l)| l)
        .context("the dataset has no rows")?;
    match (args.train_to, args.test_from) {
        (Some(t), from) => {
            cfg.train_to = t;
            cfg.test_from = from.unwrap_or(t + chrono::Days::new(1));
        }
        (None, Some(from)) => {
            cfg.test_from = from;
            cfg.train_to = from
                .pred_opt()
                .context("--test-from has no day before it")?;
        }
        (None, None) => {}
    }
    cfg.test_to = match args.test_to {
        Some(t) => t,
        None if args.train_to.is_some() || args.test_from.is_some() => {
            (cfg.test_from + chrono::Days::new(6)).min(last)
        }
        None => cfg.test_to,
    };
    if cfg.test_to < cfg.test_from {
        bail!(
            "test range {}..{} is empty (the data ends {last})",
            cfg.test_from,
            cfg.test_to
        );
    }
    Ok(cfg)
}

fn progress_bar(len: u64) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    if let Ok(style) = ProgressStyle::with_template("{bar:30} {pos}/{len} {msg}") {
        bar.set_style(style);
    }
    bar
}

fn predict(args: &PredictorsArgs, data: &Dataset) -> anyhow::Result<()> {
    let (Some(model), Some(date), Some(hour)) = (&args.model, args.date, args.hour) else {
        bail!("--predict needs --model FILE --date YYYY-MM-DD --hour H");
    };
    let p = Predictor::load(model).with_context(|| format!("loading {}", model.display()))?;
    if p.line != data.line {
        eprintln!(
            "note: the model was trained for line {}, conditions come from line {} data",
            p.line, data.line
        );
    }
    let plf = p
        .predict_in(data, date, hour)
        .with_context(|| format!("predicting {date} hour {hour}"))?;
    let passengers = p.scale.to_passengers(plf);
    if args.json {
        let out = serde_json::json!({
            "date": date.to_string(),
            "hour": hour,
            "model": plf::Regressor::name(&p.model),
            "plf": plf,
            "plf_pp": plf * 100.0,
            "passengers_per_hour": passengers,
            "p_ref": p.scale.p_ref_passengers_per_hour,
        });
        println!("{out}");
    } else {
        println!(
            "{date} {hour:02}:00  predicted PLF {:.2} % ({passengers:.0} boardings/h, {} model, P_ref {:.0})",
            plf * 100.0,
            plf::Regressor::name(&p.model),
            p.scale.p_ref_passengers_per_hour
        );
    }
    Ok(())
}

fn tune(args: &PredictorsArgs, data: &Dataset, cfg: &EvalConfig) -> anyhow::Result<()> {
    let prep = plf::Prepared::new(data, cfg.train_to, None, &cfg.cleaning)?;
    let grid = plf::tune::Grid::default();
    let cv = plf::tune::CvConfig::default();
    let bar = progress_bar((grid.tree.len() + grid.gbdt.len() + grid.nn.len()) as u64);
    let (results, best) = plf::tune::tune(&prep.train, &cv, &grid, &mut |msg| {
        bar.set_message(msg.to_string());
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    if args.json {
        let out = serde_json::json!({
            "train_to": cfg.train_to.to_string(),
            "cv": cv,
            "results": results,
            "best": best,
        });
        println!("{out}");
        return Ok(());
    }
    println!(
        "Time-ordered CV inside the training range (..={}): {} folds of {} days, each trained on all earlier days",
        cfg.train_to, cv.n_folds, cv.fold_days
    );
    for r in &results {
        let mut order: Vec<usize> = (0..r.candidates.len()).collect();
        order.sort_by(|&a, &b| r.candidates[a].cv_rmse.total_cmp(&r.candidates[b].cv_rmse));
        println!(
            "\n{} ({} candidates), best five:",
            r.model,
            r.candidates.len()
        );
        for &i in order.iter().take(5) {
            println!(
                "  CV RMSE {:7.3} pp  {}",
                r.candidates[i].cv_rmse, r.candidates[i].params
            );
        }
    }
    println!("\nbest parameters: {}", serde_json::to_string(&best)?);
    Ok(())
}

fn print_tables(e: &Evaluation) {
    println!(
        "PLF predictors: line {}, {} | train ..={} ({} rows, P_ref {:.0} boardings/h) | test {}..{} ({} rows)",
        e.line, e.source, e.train_to, e.train_rows, e.p_ref, e.test_from, e.test_to, e.test_rows
    );
    if e.dropped_detail.is_empty() {
        println!("dropped days: none");
    } else {
        let list: Vec<String> = e
            .dropped_detail
            .iter()
            .map(|d| format!("{} ({})", d.date, d.reason))
            .collect();
        println!("dropped days: {}", list.join(", "));
    }
    println!("\nTable 5: RMSE of PLF (percentage points) per test day, total, variance of daily RMSEs (pp^2)");
    let days: Vec<String> = e
        .models
        .first()
        .map(|m| m.rmse_by_day.keys().cloned().collect())
        .unwrap_or_default();
    let mut header = format!("{:<8}", "model");
    for d in &days {
        let label = NaiveDate::parse_from_str(d, "%Y-%m-%d")
            .map(|nd| format!("{} {}", nd.weekday(), nd.format("%m-%d")))
            .unwrap_or_else(|_| d.clone());
        header.push_str(&format!(" {label:>9}"));
    }
    header.push_str(&format!(
        " {:>9} {:>9} {:>9}",
        "Total", "Variance", "fit ms"
    ));
    println!("{header}");
    for m in &e.models {
        let mut line = format!("{:<8}", m.name);
        for d in &days {
            line.push_str(&format!(
                " {:>9.4}",
                m.rmse_by_day.get(d).copied().unwrap_or(f64::NAN)
            ));
        }
        line.push_str(&format!(
            " {:>9.4} {:>9.4} {:>9.1}",
            m.rmse_total, m.rmse_variance, m.fit_ms
        ));
        println!("{line}");
    }
    println!("\nFig. 21: GBDT feature importance (ranked), cumulative");
    let mut cum = 0.0;
    for f in e.ranked_features() {
        cum += f.importance;
        let idx = FEATURE_NAMES
            .iter()
            .position(|n| *n == f.feature)
            .unwrap_or(0);
        println!(
            "  {idx}. {:<16} {:>7.4}  {:>7.4}",
            f.feature, f.importance, cum
        );
    }
    if !e.permutation_importance.is_empty() {
        println!("\nGBDT permutation importance on time-ordered CV folds inside the training range (CV RMSE increase, pp)");
        for f in e.ranked_permutation() {
            println!("  {:<16} {:>+8.3}", f.feature, f.rmse_increase_pp);
        }
    }
    println!("\nFig. 20: GBDT learning curve (validation = last 14 clean training days; RMSE pp)");
    println!("  {:>10} {:>10} {:>10}", "train rows", "train", "CV");
    for p in &e.learning_curve {
        println!(
            "  {:>10} {:>10.3} {:>10.3}",
            p.train_size, p.train_rmse, p.cv_rmse
        );
    }
}

mod plots {
    //! SVG figures with plotters (no system fonts needed for SVG).

    use super::*;
    use plotters::prelude::*;

    const COLORS: [RGBColor; 4] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
    ];

    pub fn write_all(dir: &Path, e: &Evaluation) -> anyhow::Result<()> {
        std::fs::create_dir_all(dir)?;
        fig19(&dir.join("fig19_predictions.svg"), e)?;
        fig20(&dir.join("fig20_learning_curve.svg"), e)?;
        fig21(&dir.join("fig21_feature_importance.svg"), e)?;
        Ok(())
    }

    fn err<E: std::fmt::Display>(x: E) -> anyhow::Error {
        anyhow::anyhow!("{x}")
    }

    fn fig19(path: &Path, e: &Evaluation) -> anyhow::Result<()> {
        let root = SVGBackend::new(path, (1000, 1100)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let panels = root.split_evenly((e.models.len().max(1), 1));
        let truth: Vec<f64> = e.test.samples.iter().map(|s| s.plf * 100.0).collect();
        let n = truth.len().max(1) as f64;
        for (i, (m, area)) in e.models.iter().zip(panels.iter()).enumerate() {
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!(
                        "Fig. 19: {} vs true PLF, {}..{} (total RMSE {:.2} pp)",
                        m.name, e.test_from, e.test_to, m.rmse_total
                    ),
                    ("sans-serif", 16),
                )
                .margin(8)
                .x_label_area_size(28)
                .y_label_area_size(44)
                .build_cartesian_2d(0f64..n, 0f64..100f64)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("test hour index (hours 6-21 of each day)")
                .y_desc("PLF %")
                .draw()
                .map_err(err)?;
            chart
                .draw_series(LineSeries::new(
                    truth.iter().enumerate().map(|(k, v)| (k as f64, *v)),
                    &BLACK,
                ))
                .map_err(err)?
                .label("true")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK));
            let c = COLORS[i % COLORS.len()];
            chart
                .draw_series(LineSeries::new(
                    m.predictions
                        .iter()
                        .enumerate()
                        .map(|(k, v)| (k as f64, v * 100.0)),
                    &c,
                ))
                .map_err(err)?
                .label(m.name.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c));
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(err)?;
        }
        root.present().map_err(err)?;
        Ok(())
    }

    fn fig20(path: &Path, e: &Evaluation) -> anyhow::Result<()> {
        let root = SVGBackend::new(path, (800, 500)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let max_x = e
            .learning_curve
            .iter()
            .map(|p| p.train_size)
            .max()
            .unwrap_or(1) as f64;
        let max_y = e
            .learning_curve
            .iter()
            .flat_map(|p| [p.train_rmse, p.cv_rmse])
            .fold(1.0f64, f64::max)
            * 1.1;
        let mut chart = ChartBuilder::on(&root)
            .caption("Fig. 20: GBDT learning curve", ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..max_x * 1.05, 0f64..max_y)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("training set size (rows)")
            .y_desc("RMSE (PLF pp)")
            .draw()
            .map_err(err)?;
        let series = [
            ("training", COLORS[0], true),
            ("cross-validation", COLORS[1], false),
        ];
        for (label, c, train) in series {
            let pts: Vec<(f64, f64)> = e
                .learning_curve
                .iter()
                .map(|p| {
                    (
                        p.train_size as f64,
                        if train { p.train_rmse } else { p.cv_rmse },
                    )
                })
                .collect();
            chart
                .draw_series(LineSeries::new(pts.clone(), &c))
                .map_err(err)?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c));
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 3, c.filled())))
                .map_err(err)?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
        root.present().map_err(err)?;
        Ok(())
    }

    fn fig21(path: &Path, e: &Evaluation) -> anyhow::Result<()> {
        let root = SVGBackend::new(path, (900, 500)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let ranked = e.ranked_features();
        let idx_of = |name: &str| FEATURE_NAMES.iter().position(|n| *n == name).unwrap_or(0);
        let labels: Vec<String> = ranked
            .iter()
            .map(|f| format!("{}. {}", idx_of(&f.feature), f.feature))
            .collect();
        let n = ranked.len().max(1);
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Fig. 21: GBDT feature importance (bars) and cumulative importance (line)",
                ("sans-serif", 18),
            )
            .margin(10)
            .x_label_area_size(60)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..n as f64, 0f64..1.05f64)
            .map_err(err)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n)
            .x_label_formatter(&|x| {
                let i = x.floor() as usize;
                labels.get(i).cloned().unwrap_or_default()
            })
            .y_desc("importance")
            .draw()
            .map_err(err)?;
        chart
            .draw_series(ranked.iter().enumerate().map(|(i, f)| {
                Rectangle::new(
                    [(i as f64 + 0.15, 0.0), (i as f64 + 0.85, f.importance)],
                    COLORS[0].filled(),
                )
            }))
            .map_err(err)?;
        let mut cum = 0.0;
        let pts: Vec<(f64, f64)> = ranked
            .iter()
            .enumerate()
            .map(|(i, f)| {
                cum += f.importance;
                (i as f64 + 0.5, cum)
            })
            .collect();
        chart
            .draw_series(LineSeries::new(pts.clone(), &COLORS[1]))
            .map_err(err)?;
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 3, COLORS[1].filled())))
            .map_err(err)?;
        root.present().map_err(err)?;
        Ok(())
    }
}
