//! Rule extraction (§3.2.2, Fig. 11): the least-squares line `P_sc = a·P_demand + b` through a
//! DP trajectory, with its coefficient of determination.

use ems_onboard::Rule;
use serde::{Deserialize, Serialize};

/// A fitted rule and how well it fits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RuleFit {
    /// The rule (slope a in W/W, intercept b in W), inline in serialised form.
    #[serde(flatten)]
    pub rule: Rule,
    /// Coefficient of determination R² of the fit (1 = every point on the line).
    pub r2: f64,
    /// Number of points fitted.
    pub points: usize,
}

/// Fits `p_sc_w ≈ slope·p_demand_w + intercept_w` by least squares.
///
/// Returns `None` when the fit is singular: fewer than two points, or a demand that barely
/// varies (its standard deviation below `min_demand_std_w`, e.g. a bus standing at a
/// terminus). Callers then keep the previous rule.
pub fn fit_rule(p_demand_w: &[f64], p_sc_w: &[f64], min_demand_std_w: f64) -> Option<RuleFit> {
    let n = p_demand_w.len().min(p_sc_w.len());
    if n < 2 {
        return None;
    }
    let nf = n as f64;
    let mx = p_demand_w[..n].iter().sum::<f64>() / nf;
    let my = p_sc_w[..n].iter().sum::<f64>() / nf;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for (&x, &y) in p_demand_w[..n].iter().zip(&p_sc_w[..n]) {
        let (dx, dy) = (x - mx, y - my);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    if !sxx.is_finite() || (sxx / nf).sqrt() < min_demand_std_w.max(f64::MIN_POSITIVE) {
        return None;
    }
    let slope = sxy / sxx;
    let intercept_w = my - slope * mx;
    // R² = 1 − SS_res/SS_tot; a constant P_sc that the line fits exactly has R² = 1.
    let ss_res = (syy - slope * sxy).max(0.0);
    let r2 = if syy > 0.0 { 1.0 - ss_res / syy } else { 1.0 };
    Some(RuleFit {
        rule: Rule { slope, intercept_w },
        r2,
        points: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_line_is_recovered() {
        let x: Vec<f64> = (0..50).map(|i| i as f64 * 1000.0 - 20_000.0).collect();
        let y: Vec<f64> = x.iter().map(|v| 0.8 * v - 15_000.0).collect();
        let f = fit_rule(&x, &y, 1.0).unwrap();
        assert!((f.rule.slope - 0.8).abs() < 1e-12);
        assert!((f.rule.intercept_w + 15_000.0).abs() < 1e-6);
        assert!((f.r2 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn hand_computed_three_points() {
        // x = 0, 1, 2; y = 1, 2, 4: mx = 1, my = 7/3; sxx = 2, sxy = 3 → a = 1.5,
        // b = 7/3 − 1.5 = 0.8333; syy = (16+1+25)/9 = 42/9; ss_res = 42/9 − 4.5 = 1/6
        // r2 = 1 − (1/6)/(42/9) = 1 − 9/252 = 0.964286
        let f = fit_rule(&[0.0, 1.0, 2.0], &[1.0, 2.0, 4.0], 0.0).unwrap();
        assert!((f.rule.slope - 1.5).abs() < 1e-12);
        assert!((f.rule.intercept_w - 0.833_333_333).abs() < 1e-6);
        assert!((f.r2 - 0.964_286).abs() < 1e-6);
        assert_eq!(f.points, 3);
    }

    #[test]
    fn constant_demand_is_singular() {
        assert!(fit_rule(&[5.0; 10], &[1.0; 10], 1.0).is_none());
        assert!(fit_rule(&[5.0], &[1.0], 1.0).is_none());
    }
}
