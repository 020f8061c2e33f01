//! SVG figures of strategy runs (like the paper's Fig. 15, 18, 24): battery
//! power, supercapacitor SOC and cumulative cost of each run on shared time axes.

use std::path::Path;

use anyhow::{Context, Result};
use ems_sim::StrategyResult;
use plotters::prelude::*;

const COLORS: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(127, 127, 127),
];

fn panel(
    area: &DrawingArea<SVGBackend<'_>, plotters::coord::Shift>,
    title: &str,
    y_label: &str,
    runs: &[(&str, &[f64])],
) -> Result<()> {
    let n = runs.iter().map(|r| r.1.len()).max().unwrap_or(1).max(2);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (_, ys) in runs {
        for &y in ys.iter() {
            lo = lo.min(y);
            hi = hi.max(y);
        }
    }
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        lo -= 1.0;
        hi += 1.0;
    }
    let pad = 0.05 * (hi - lo);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..n as f64, (lo - pad)..(hi + pad))
        .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc(y_label)
        .draw()
        .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    for (i, (name, ys)) in runs.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        chart
            .draw_series(LineSeries::new(
                ys.iter().enumerate().map(|(k, &y)| (k as f64, y)),
                color.stroke_width(1),
            ))
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?
            .label(name.to_string())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    Ok(())
}

fn view(v: &[(String, Vec<f64>)]) -> Vec<(&str, &[f64])> {
    v.iter().map(|(n, y)| (n.as_str(), y.as_slice())).collect()
}

/// Writes a four-panel figure of `runs` (demand, battery power, SOC_sc, cumulative cost).
pub fn strategy_figure(path: &Path, title: &str, runs: &[(&str, &StrategyResult)]) -> Result<()> {
    let root = SVGBackend::new(path, (1000, 1100)).into_drawing_area();
    root.fill(&WHITE)
        .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    let root = root
        .titled(title, ("sans-serif", 20))
        .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    let panels = root.split_evenly((4, 1));
    let kw = |v: &[f64]| v.iter().map(|p| p / 1000.0).collect::<Vec<_>>();
    let demand: Vec<(String, Vec<f64>)> = runs
        .first()
        .map(|(_, r)| vec![("demand".to_string(), kw(&r.series.p_demand_w))])
        .unwrap_or_default();
    let bat: Vec<(String, Vec<f64>)> = runs
        .iter()
        .map(|(n, r)| (n.to_string(), kw(&r.series.p_bat_w)))
        .collect();
    let soc: Vec<(String, Vec<f64>)> = runs
        .iter()
        .map(|(n, r)| {
            (
                n.to_string(),
                r.series.soc_sc.iter().map(|x| x * 100.0).collect(),
            )
        })
        .collect();
    let cost: Vec<(String, Vec<f64>)> = runs
        .iter()
        .map(|(n, r)| (n.to_string(), r.series.cumulative_cost_usd.clone()))
        .collect();
    panel(&panels[0], "power demand", "P_demand (kW)", &view(&demand))?;
    panel(&panels[1], "battery power", "P_bat (kW)", &view(&bat))?;
    panel(&panels[2], "supercapacitor SOC", "SOC_sc (%)", &view(&soc))?;
    panel(&panels[3], "cumulative cost", "cost (USD)", &view(&cost))?;
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Writes the PLF of one day, true and predicted, against the hour.
pub fn plf_figure(path: &Path, title: &str, hours: &[(u8, f64, f64)]) -> Result<()> {
    let root = SVGBackend::new(path, (900, 450)).into_drawing_area();
    root.fill(&WHITE)
        .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(0f64..24f64, 0f64..105f64)
        .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    chart
        .configure_mesh()
        .x_desc("hour of day")
        .y_desc("PLF (%)")
        .draw()
        .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    let series = [
        ("true", COLORS[0], 1usize),
        ("predicted (GBDT)", COLORS[1], 2usize),
    ];
    for (name, color, col) in series {
        let pts: Vec<(f64, f64)> = hours
            .iter()
            .map(|&(h, t, p)| (f64::from(h) + 0.5, 100.0 * if col == 1 { t } else { p }))
            .collect();
        chart
            .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
        chart
            .draw_series(pts.into_iter().map(|p| Circle::new(p, 3, color.filled())))
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
