//! Drive cycles: 1 Hz speed (and grade) profiles, loaded from CSV or generated.

use rand::{Rng, SeedableRng};
use rand_xoshiro::SplitMix64;
use serde::{Deserialize, Serialize};

/// Why a drive-cycle file was rejected. Every variant names the line (1-based,
/// counting the header as line 1) or the column.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CycleError {
    #[error("drive cycle: header must name columns time_s and speed_mps (optional grade_rad); missing `{column}`")]
    MissingColumn { column: &'static str },
    #[error("drive cycle line {line}: {reason}")]
    BadLine { line: usize, reason: String },
    #[error("drive cycle: {rows} data row(s); at least 2 are needed")]
    TooFewRows { rows: usize },
    #[error("drive cycle `{path}`: {reason}")]
    Io { path: String, reason: String },
    #[error("synthetic cycle parameter `{field}`: {reason}")]
    BadParameter { field: &'static str, reason: String },
}

/// Longest drive cycle accepted, samples at 1 Hz (about 11.6 days): a bound
/// that keeps a hostile file from asking for gigabytes when it is resampled.
pub const MAX_CYCLE_SAMPLES: usize = 1_000_000;

/// A speed profile sampled at a fixed step. Speed `v[k]` holds over `[k, k+1)`;
/// N speeds give N−1 steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriveCycle {
    name: String,
    dt_s: f64,
    speed_mps: Vec<f64>,
    grade_rad: Vec<f64>,
}

impl DriveCycle {
    /// A cycle from 1 Hz speeds (flat road). At least two samples, all finite and ≥ 0.
    pub fn from_speeds(name: impl Into<String>, speed_mps: Vec<f64>) -> Result<Self, CycleError> {
        let n = speed_mps.len();
        Self::new(name, speed_mps, vec![0.0; n])
    }

    /// A cycle from 1 Hz speeds and grades.
    pub fn new(
        name: impl Into<String>,
        speed_mps: Vec<f64>,
        grade_rad: Vec<f64>,
    ) -> Result<Self, CycleError> {
        if speed_mps.len() < 2 {
            return Err(CycleError::TooFewRows {
                rows: speed_mps.len(),
            });
        }
        if grade_rad.len() != speed_mps.len() {
            return Err(CycleError::BadParameter {
                field: "grade_rad",
                reason: format!("{} grades for {} speeds", grade_rad.len(), speed_mps.len()),
            });
        }
        for (k, (&v, &g)) in speed_mps.iter().zip(&grade_rad).enumerate() {
            if !v.is_finite() || v < 0.0 {
                return Err(CycleError::BadParameter {
                    field: "speed_mps",
                    reason: format!("sample {k} is {v}: must be finite and >= 0"),
                });
            }
            if !g.is_finite() || g.abs() >= std::f64::consts::FRAC_PI_2 {
                return Err(CycleError::BadParameter {
                    field: "grade_rad",
                    reason: format!("sample {k} is {g}: must be finite, |grade| < pi/2"),
                });
            }
        }
        Ok(Self {
            name: name.into(),
            dt_s: 1.0,
            speed_mps,
            grade_rad,
        })
    }

    /// Reads a CSV file `time_s,speed_mps[,grade_rad]`.
    pub fn load_csv(path: &std::path::Path) -> Result<Self, CycleError> {
        let text = std::fs::read_to_string(path).map_err(|e| CycleError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "cycle".into());
        Self::parse_csv(name, &text)
    }

    /// Parses CSV text `time_s,speed_mps[,grade_rad]` (columns in any order,
    /// extra columns ignored). Times must increase strictly; a profile whose
    /// step is not 1 s is resampled to 1 Hz by linear interpolation, starting
    /// at its first time stamp.
    pub fn parse_csv(name: impl Into<String>, text: &str) -> Result<Self, CycleError> {
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let (_, header) = lines.next().ok_or(CycleError::TooFewRows { rows: 0 })?;
        let cols: Vec<&str> = header
            .split(',')
            .map(|c| c.trim().trim_start_matches('\u{feff}'))
            .collect();
        let find = |c: &'static str| cols.iter().position(|h| *h == c);
        let t_col = find("time_s").ok_or(CycleError::MissingColumn { column: "time_s" })?;
        let v_col = find("speed_mps").ok_or(CycleError::MissingColumn {
            column: "speed_mps",
        })?;
        let g_col = find("grade_rad");
        let (mut t, mut v, mut g) = (Vec::new(), Vec::new(), Vec::new());
        let mut last_line = 1;
        for (idx, line) in lines {
            let lineno = idx + 1;
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            let get = |col: usize, what: &str| -> Result<f64, CycleError> {
                let raw = fields.get(col).ok_or_else(|| CycleError::BadLine {
                    line: lineno,
                    reason: format!(
                        "missing {what} (expected {} columns, found {})",
                        cols.len(),
                        fields.len()
                    ),
                })?;
                raw.parse::<f64>().map_err(|_| CycleError::BadLine {
                    line: lineno,
                    reason: format!("{what} `{raw}` is not a number"),
                })
            };
            let ti = get(t_col, "time_s")?;
            let vi = get(v_col, "speed_mps")?;
            let gi = match g_col {
                Some(c) => get(c, "grade_rad")?,
                None => 0.0,
            };
            if !ti.is_finite() {
                return Err(CycleError::BadLine {
                    line: lineno,
                    reason: format!("time_s {ti} is not finite"),
                });
            }
            if !vi.is_finite() || vi < 0.0 {
                return Err(CycleError::BadLine {
                    line: lineno,
                    reason: format!("speed_mps {vi} must be finite and >= 0"),
                });
            }
            if !gi.is_finite() || gi.abs() >= std::f64::consts::FRAC_PI_2 {
                return Err(CycleError::BadLine {
                    line: lineno,
                    reason: format!("grade_rad {gi} must be finite with |grade| < pi/2"),
                });
            }
            if let Some(&prev) = t.last() {
                if ti <= prev {
                    return Err(CycleError::BadLine {
                        line: lineno,
                        reason: format!("time_s {ti} does not increase (previous row: {prev})"),
                    });
                }
            }
            t.push(ti);
            v.push(vi);
            g.push(gi);
            last_line = lineno;
            if t.len() > MAX_CYCLE_SAMPLES {
                return Err(CycleError::BadLine {
                    line: lineno,
                    reason: format!("more than {MAX_CYCLE_SAMPLES} rows"),
                });
            }
        }
        if t.len() < 2 {
            return Err(CycleError::TooFewRows { rows: t.len() });
        }
        // Resampling makes one sample a second: bound the span before allocating.
        let span = t[t.len() - 1] - t[0];
        if span >= MAX_CYCLE_SAMPLES as f64 {
            return Err(CycleError::BadLine {
                line: last_line,
                reason: format!(
                    "time_s spans {span} s; at most {} s (1 Hz samples) are accepted",
                    MAX_CYCLE_SAMPLES - 1
                ),
            });
        }
        let uniform = t.windows(2).all(|w| ((w[1] - w[0]) - 1.0).abs() < 1e-9);
        let (v, g) = if uniform {
            (v, g)
        } else {
            (resample_1hz(&t, &v), resample_1hz(&t, &g))
        };
        Self::new(name, v, g)
    }

    /// The cycle's name (file stem for loaded cycles).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Sample step, s (always 1 s).
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Speeds, m/s.
    pub fn speed_mps(&self) -> &[f64] {
        &self.speed_mps
    }

    /// Road grades, rad.
    pub fn grade_rad(&self) -> &[f64] {
        &self.grade_rad
    }

    /// Number of steps (samples − 1).
    pub fn steps(&self) -> usize {
        self.speed_mps.len() - 1
    }

    /// Duration, s.
    pub fn duration_s(&self) -> f64 {
        self.steps() as f64 * self.dt_s
    }

    /// Distance travelled, m (trapezoidal: mean speed over each step).
    pub fn distance_m(&self) -> f64 {
        self.speed_mps
            .windows(2)
            .map(|w| 0.5 * (w[0] + w[1]) * self.dt_s)
            .sum()
    }

    /// Mean speed over the whole cycle, m/s.
    pub fn mean_speed_mps(&self) -> f64 {
        self.distance_m() / self.duration_s()
    }

    /// Number of stops: transitions from moving (> 0.1 m/s) to standing.
    pub fn stops(&self) -> usize {
        self.speed_mps
            .windows(2)
            .filter(|w| w[0] > 0.1 && w[1] <= 0.1)
            .count()
    }

    /// The part of the cycle from step `from` for at most `steps` steps.
    pub fn window(&self, from: usize, steps: usize) -> Option<DriveCycle> {
        let end = (from + steps).min(self.steps());
        if from >= end {
            return None;
        }
        Some(DriveCycle {
            name: self.name.clone(),
            dt_s: self.dt_s,
            speed_mps: self.speed_mps[from..=end].to_vec(),
            grade_rad: self.grade_rad[from..=end].to_vec(),
        })
    }

    /// A deterministic synthetic city-bus cycle (the embedded default route).
    pub fn synthetic(p: &SyntheticCycleParams) -> Result<Self, CycleError> {
        p.validate()?;
        let mut rng = SplitMix64::seed_from_u64(p.seed);
        let n = p.duration_s as usize;
        let mut v = Vec::with_capacity(n + 1);
        v.push(0.0);
        // Each leg: dwell at a stop, accelerate to a cruise speed, cruise, brake to 0.
        // Legs are drawn until the duration is filled; the last one is cut short
        // with a brake so the trip ends standing.
        while v.len() <= n {
            let dwell = uniform_in(&mut rng, p.dwell_s.0, p.dwell_s.1).round() as usize;
            v.resize(v.len() + dwell, 0.0);
            let cruise = uniform_in(&mut rng, p.cruise_speed_mps.0, p.cruise_speed_mps.1)
                .min(p.max_speed_mps);
            let acc = uniform_in(&mut rng, p.accel_mps2.0, p.accel_mps2.1);
            let dec = uniform_in(&mut rng, p.decel_mps2.0, p.decel_mps2.1);
            let hold = uniform_in(&mut rng, p.cruise_s.0, p.cruise_s.1).round() as usize;
            let mut s = 0.0;
            while s < cruise {
                s = (s + acc).min(cruise);
                v.push(s);
            }
            for _ in 0..hold {
                // Small speed fluctuations while cruising, as in traffic.
                let jitter = uniform_in(&mut rng, -0.3, 0.3);
                v.push((cruise + jitter).clamp(0.0, p.max_speed_mps));
            }
            let mut s = *v.last().unwrap_or(&0.0);
            while s > 0.0 {
                s = (s - dec).max(0.0);
                v.push(s);
            }
        }
        v.truncate(n + 1);
        // Brake to a stop at the end if the last leg was cut.
        let last = v.len() - 1;
        let mut k = last;
        let mut allowed = 0.0;
        while k > 0 && v[k] > allowed {
            v[k] = allowed;
            allowed += p.decel_mps2.1;
            k -= 1;
        }
        Self::from_speeds(format!("synthetic-city-bus-{}", p.seed), v)
    }
}

/// Linear interpolation of `(t, y)` at `t0, t0+1, …` up to the last time.
fn resample_1hz(t: &[f64], y: &[f64]) -> Vec<f64> {
    let t0 = t[0];
    let n = (t[t.len() - 1] - t0).floor() as usize;
    let mut out = Vec::with_capacity(n + 1);
    let mut j = 0;
    for k in 0..=n {
        let tk = t0 + k as f64;
        while j + 1 < t.len() - 1 && t[j + 1] < tk {
            j += 1;
        }
        let (ta, tb) = (t[j], t[j + 1]);
        let w = ((tk - ta) / (tb - ta)).clamp(0.0, 1.0);
        out.push(y[j] + w * (y[j + 1] - y[j]));
    }
    out
}

/// Statistics of the synthetic stop-and-go cycle. Ranges are (min, max) of a
/// uniform draw per leg. The defaults give ~16 km/h mean speed, a stop every
/// ~90 s and at most 60 km/h, like the China city-bus cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SyntheticCycleParams {
    /// Random seed: the same seed gives the same cycle.
    pub seed: u64,
    /// Trip duration, s.
    pub duration_s: f64,
    /// Dwell at each stop, s.
    pub dwell_s: (f64, f64),
    /// Cruise speed of a leg, m/s.
    pub cruise_speed_mps: (f64, f64),
    /// Cruise duration of a leg, s.
    pub cruise_s: (f64, f64),
    /// Acceleration, m/s².
    pub accel_mps2: (f64, f64),
    /// Deceleration (magnitude), m/s².
    pub decel_mps2: (f64, f64),
    /// Speed cap, m/s.
    pub max_speed_mps: f64,
}

impl Default for SyntheticCycleParams {
    fn default() -> Self {
        Self {
            seed: 2014,
            duration_s: 1314.0,
            dwell_s: (15.0, 35.0),
            cruise_speed_mps: (6.0, 14.0),
            cruise_s: (15.0, 45.0),
            accel_mps2: (0.5, 0.9),
            decel_mps2: (0.6, 1.0),
            max_speed_mps: 16.67,
        }
    }
}

impl SyntheticCycleParams {
    fn validate(&self) -> Result<(), CycleError> {
        let bad = |field, reason: String| Err(CycleError::BadParameter { field, reason });
        if !(self.duration_s.is_finite() && self.duration_s >= 2.0 && self.duration_s <= 1e6) {
            return bad(
                "duration_s",
                format!("{} must be in [2, 1e6]", self.duration_s),
            );
        }
        for (f, (lo, hi), positive) in [
            ("dwell_s", self.dwell_s, false),
            ("cruise_speed_mps", self.cruise_speed_mps, true),
            ("cruise_s", self.cruise_s, false),
            ("accel_mps2", self.accel_mps2, true),
            ("decel_mps2", self.decel_mps2, true),
        ] {
            if !(lo.is_finite()
                && hi.is_finite()
                && lo <= hi
                && lo >= 0.0
                && (!positive || lo > 0.0))
            {
                return bad(f, format!("range ({lo}, {hi}) must be finite, ordered and non-negative (positive for rates and speeds)"));
            }
        }
        if !(self.max_speed_mps.is_finite() && self.max_speed_mps > 0.0) {
            return bad(
                "max_speed_mps",
                format!("{} must be > 0", self.max_speed_mps),
            );
        }
        Ok(())
    }
}

/// A uniform draw in `[lo, hi)` from the generator's next 53-bit float.
///
/// Written out (rather than `rand::distr::Uniform`, which draws 52 bits differently) so the
/// synthetic route stays the same value-for-value across rand versions: figures the project
/// publishes are computed on it.
fn uniform_in(rng: &mut SplitMix64, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_generator_is_the_standard_splitmix64() {
        use rand::RngCore;
        // First outputs of SplitMix64 seeded with 0 (Vigna's reference implementation), and
        // the 53-bit float of the first: the synthetic route depends on exactly this stream.
        let mut rng = SplitMix64::seed_from_u64(0);
        assert_eq!(rng.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(rng.next_u64(), 0x6E78_9E6A_A1B9_65F4);
        let mut rng = SplitMix64::seed_from_u64(0);
        let u = rng.random::<f64>();
        assert_eq!(
            u,
            (0xE220_A839_7B1D_CDAFu64 >> 11) as f64 / (1u64 << 53) as f64
        );
    }

    #[test]
    fn parses_a_small_file() {
        let c = DriveCycle::parse_csv("t", "time_s,speed_mps\n0,0\n1,1.5\n2,3\n").unwrap();
        assert_eq!(c.steps(), 2);
        // distance = (0+1.5)/2 + (1.5+3)/2 = 0.75 + 2.25 = 3 m
        assert!((c.distance_m() - 3.0).abs() < 1e-12);
    }

    #[test]
    fn grade_column_is_read() {
        let c =
            DriveCycle::parse_csv("t", "time_s,speed_mps,grade_rad\n0,0,0.01\n1,1,0.02\n").unwrap();
        assert_eq!(c.grade_rad(), &[0.01, 0.02]);
    }

    #[test]
    fn two_second_steps_are_resampled_to_1hz() {
        // t = 0,1,3: the 2-s step gets an interpolated sample at t = 2: (2+6)/2 = 4
        let c = DriveCycle::parse_csv("t", "time_s,speed_mps\n0,0\n1,2\n3,6\n").unwrap();
        assert_eq!(c.speed_mps(), &[0.0, 2.0, 4.0, 6.0]);
        // A cycle starting at t = 1 is kept, shifted to start at 0.
        let c = DriveCycle::parse_csv("t", "time_s,speed_mps\n1,1\n2,2\n").unwrap();
        assert_eq!(c.speed_mps(), &[1.0, 2.0]);
    }

    #[test]
    fn errors_name_the_line_and_the_reason() {
        let e = DriveCycle::parse_csv("t", "time_s,speed_mps\n0,0\n1,-2\n").unwrap_err();
        assert_eq!(
            e,
            CycleError::BadLine {
                line: 3,
                reason: "speed_mps -2 must be finite and >= 0".into()
            }
        );
        let e = DriveCycle::parse_csv("t", "time_s,speed_mps\n0,0\n0,1\n").unwrap_err();
        assert!(matches!(e, CycleError::BadLine { line: 3, .. }), "{e}");
        assert!(e.to_string().contains("does not increase"));
        let e = DriveCycle::parse_csv("t", "time_s,speed_mps\n0,NaN\n1,1\n").unwrap_err();
        assert!(matches!(e, CycleError::BadLine { line: 2, .. }), "{e}");
        let e = DriveCycle::parse_csv("t", "time_s,speed_mps\n0,abc\n").unwrap_err();
        assert!(
            e.to_string().contains("line 2") && e.to_string().contains("not a number"),
            "{e}"
        );
        let e = DriveCycle::parse_csv("t", "time_s,speed_mps\n0,1\n").unwrap_err();
        assert_eq!(e, CycleError::TooFewRows { rows: 1 });
        let e = DriveCycle::parse_csv("t", "time,speed_mps\n0,1\n1,1\n").unwrap_err();
        assert_eq!(e, CycleError::MissingColumn { column: "time_s" });
        let e = DriveCycle::parse_csv("t", "time_s,speed_mps\n0,1\n1\n").unwrap_err();
        assert!(matches!(e, CycleError::BadLine { line: 3, .. }), "{e}");
    }

    #[test]
    fn a_huge_time_span_is_rejected_before_allocating() {
        let e = DriveCycle::parse_csv("t", "time_s,speed_mps\n0,0\n1e9,0\n").unwrap_err();
        assert!(matches!(e, CycleError::BadLine { line: 3, .. }), "{e}");
        assert!(e.to_string().contains("spans"), "{e}");
        let e = DriveCycle::parse_csv("t", "time_s,speed_mps\n0,0\n1e300,0\n").unwrap_err();
        assert!(e.to_string().contains("spans"), "{e}");
        // A long but sane file still resamples.
        let c = DriveCycle::parse_csv("t", "time_s,speed_mps\n0,0\n7200,0\n").unwrap();
        assert_eq!(c.steps(), 7200);
    }

    #[test]
    fn synthetic_cycle_is_deterministic_and_bus_like() {
        let p = SyntheticCycleParams::default();
        let a = DriveCycle::synthetic(&p).unwrap();
        let b = DriveCycle::synthetic(&p).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.steps(), 1314);
        let kmh = a.mean_speed_mps() * 3.6;
        assert!((13.0..=19.0).contains(&kmh), "mean speed {kmh} km/h");
        let per_stop = a.duration_s() / a.stops() as f64;
        assert!(
            (70.0..=110.0).contains(&per_stop),
            "one stop every {per_stop} s"
        );
        assert!(a.speed_mps().iter().all(|&v| v <= 16.67 + 1e-9));
        assert_eq!(*a.speed_mps().last().unwrap(), 0.0);
        let other = DriveCycle::synthetic(&SyntheticCycleParams { seed: 7, ..p }).unwrap();
        assert_ne!(a, other);
    }

    #[test]
    fn synthetic_parameters_are_checked() {
        let p = SyntheticCycleParams {
            accel_mps2: (0.0, 1.0),
            ..Default::default()
        };
        assert!(matches!(
            DriveCycle::synthetic(&p),
            Err(CycleError::BadParameter {
                field: "accel_mps2",
                ..
            })
        ));
    }
}
