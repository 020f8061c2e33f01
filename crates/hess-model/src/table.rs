//! Piecewise-linear lookup tables (OCV and resistance against SOC).

use serde::{Deserialize, Serialize};

/// A piecewise-linear function given by sorted breakpoints; constant beyond the ends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table1d {
    /// Breakpoints (strictly increasing).
    pub x: Vec<f64>,
    /// Values at the breakpoints.
    pub y: Vec<f64>,
}

/// Why a table is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TableError {
    #[error("table `{name}`: {reason}")]
    Invalid { name: &'static str, reason: String },
}

impl Table1d {
    /// Builds a table, checking it once so evaluation never fails.
    pub fn new(name: &'static str, x: Vec<f64>, y: Vec<f64>) -> Result<Self, TableError> {
        let t = Self { x, y };
        t.validate(name)?;
        Ok(t)
    }

    /// Checks lengths, finiteness and strict monotonicity of the breakpoints.
    pub fn validate(&self, name: &'static str) -> Result<(), TableError> {
        let bad = |reason: String| Err(TableError::Invalid { name, reason });
        if self.x.len() != self.y.len() {
            return bad(format!(
                "{} breakpoints but {} values",
                self.x.len(),
                self.y.len()
            ));
        }
        if self.x.is_empty() {
            return bad("no breakpoints".into());
        }
        if self.x.iter().chain(&self.y).any(|v| !v.is_finite()) {
            return bad("non-finite entry".into());
        }
        if self.x.windows(2).any(|w| w[1] <= w[0]) {
            return bad("breakpoints must be strictly increasing".into());
        }
        Ok(())
    }

    /// Linear interpolation; clamps to the end values outside the breakpoints.
    pub fn eval(&self, x: f64) -> f64 {
        let n = self.x.len();
        if x <= self.x[0] {
            return self.y[0];
        }
        if x >= self.x[n - 1] {
            return self.y[n - 1];
        }
        // Tables have ~12 points: a linear scan beats a binary search here.
        let mut i = 1;
        while self.x[i] < x {
            i += 1;
        }
        let (x0, x1, y0, y1) = (self.x[i - 1], self.x[i], self.y[i - 1], self.y[i]);
        y0 + (y1 - y0) * (x - x0) / (x1 - x0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_and_clamps() {
        let t = Table1d::new("t", vec![0.0, 1.0, 3.0], vec![10.0, 20.0, 0.0]).unwrap();
        assert_eq!(t.eval(-1.0), 10.0);
        assert_eq!(t.eval(0.5), 15.0);
        // between 1 and 3: 20 + (0-20)*(2-1)/2 = 10
        assert_eq!(t.eval(2.0), 10.0);
        assert_eq!(t.eval(9.0), 0.0);
    }

    #[test]
    fn rejects_unsorted_breakpoints() {
        assert!(Table1d::new("t", vec![0.0, 0.0], vec![1.0, 2.0]).is_err());
        assert!(Table1d::new("t", vec![0.0], vec![1.0, 2.0]).is_err());
    }
}
