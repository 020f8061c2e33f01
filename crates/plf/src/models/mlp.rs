//! The 4-layer perceptron of §3.1.3.1 (Fig. 7): input (9 features), two hidden ReLU layers
//! (eq. 12), one linear output.
//!
//! Inputs and the target are standardised with the training mean and standard deviation
//! (stored with the model). Weights use He (Kaiming) normal initialisation, biases start at
//! zero. Training minimises the mean squared error by minibatch gradient descent with
//! back-propagation for a fixed number of epochs (200 by default, as in the paper), with Adam
//! (default) or plain SGD. Initialisation and the per-epoch shuffle come from a seeded
//! generator, so a fit is deterministic.

use ref_cast::{ref_cast_custom, RefCastCustom};
use serde::{Deserialize, Serialize};

use super::{check_training_set, Fit, Regressor};
use crate::error::{InvalidModel, ModelError, ParamError};
use crate::features::{FeatureRow, N_FEATURES};
use crate::rng::{normal, seeded, shuffle};

/// Optimiser of the perceptron.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Optimizer {
    /// Adam with β1 = 0.9, β2 = 0.999, ε = 1e-8.
    Adam,
    /// Plain minibatch stochastic gradient descent.
    Sgd,
}

/// Perceptron parameters (defaults chosen by time-ordered CV; see README).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MlpParams {
    /// Widths of the two hidden layers, each >= 1.
    pub hidden: [usize; 2],
    /// Training epochs, >= 1.
    pub epochs: usize,
    /// Minibatch size, >= 1.
    pub batch_size: usize,
    /// Step size, > 0.
    pub learning_rate: f64,
    /// L2 weight decay (on weights, not biases), >= 0.
    pub l2: f64,
    pub optimizer: Optimizer,
    /// Seed of initialisation and shuffling.
    pub seed: u64,
}

impl Default for MlpParams {
    fn default() -> Self {
        Self {
            hidden: [64, 32],
            epochs: 200,
            batch_size: 32,
            learning_rate: 3e-3,
            l2: 1e-3,
            optimizer: Optimizer::Adam,
            seed: 7,
        }
    }
}

/// Checked [`MlpParams`]: the same struct, known to be valid. Made by `MlpParams::check()` or
/// [`linfa::ParamGuard`] (`check_ref` views the parameters in place, hence `repr(transparent)`).
#[derive(Debug, Clone, PartialEq, RefCastCustom)]
#[repr(transparent)]
pub struct ValidMlpParams(MlpParams);

impl MlpParams {
    /// Validates the parameters (the same rules as [`linfa::ParamGuard::check_ref`]).
    pub fn check(&self) -> Result<ValidMlpParams, ParamError> {
        self.validate()?;
        Ok(ValidMlpParams(self.clone()))
    }

    /// The validation rules.
    pub(crate) fn validate(&self) -> Result<(), ParamError> {
        if self.hidden.iter().any(|&h| h == 0 || h > MAX_HIDDEN) {
            return Err(ParamError::new(
                "hidden",
                format!("{:?}", self.hidden),
                "two widths in 1..=4096",
            ));
        }
        if self.epochs == 0 {
            return Err(ParamError::new("epochs", self.epochs, ">= 1"));
        }
        if self.batch_size == 0 {
            return Err(ParamError::new("batch_size", self.batch_size, ">= 1"));
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return Err(ParamError::new(
                "learning_rate",
                self.learning_rate,
                "a finite value > 0",
            ));
        }
        if !(self.l2 >= 0.0 && self.l2.is_finite()) {
            return Err(ParamError::new("l2", self.l2, "a finite value >= 0"));
        }
        Ok(())
    }
}

impl ValidMlpParams {
    #[ref_cast_custom]
    pub(crate) fn from_checked_ref(params: &MlpParams) -> &Self;

    pub(crate) fn from_checked(params: MlpParams) -> Self {
        Self(params)
    }

    /// The checked parameters.
    pub fn params(&self) -> &MlpParams {
        &self.0
    }
}

/// Widest hidden layer the parameters accept (and a loaded model may have).
const MAX_HIDDEN: usize = 4096;

/// A trained perceptron. Deserialising one validates it ([`Mlp::validate`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawMlp")]
pub struct Mlp {
    /// Layer widths: [9, h1, h2, 1].
    sizes: Vec<usize>,
    /// All weights and biases, layer by layer: W (out × in, row-major) then b (out).
    theta: Vec<f64>,
    x_mean: [f64; N_FEATURES],
    x_std: [f64; N_FEATURES],
    y_mean: f64,
    y_std: f64,
}

/// The serialised fields of an [`Mlp`], not yet validated.
#[derive(Deserialize)]
pub(crate) struct RawMlp {
    sizes: Vec<usize>,
    theta: Vec<f64>,
    x_mean: [f64; N_FEATURES],
    x_std: [f64; N_FEATURES],
    y_mean: f64,
    y_std: f64,
}

impl TryFrom<RawMlp> for Mlp {
    type Error = InvalidModel;

    fn try_from(r: RawMlp) -> Result<Self, InvalidModel> {
        let m = Mlp {
            sizes: r.sizes,
            theta: r.theta,
            x_mean: r.x_mean,
            x_std: r.x_std,
            y_mean: r.y_mean,
            y_std: r.y_std,
        };
        m.validate()?;
        Ok(m)
    }
}

impl Mlp {
    /// Checks that prediction can use the network: layer sizes `[9, h1, h2, 1]` with hidden
    /// widths in 1..=4096, a parameter vector of exactly the length those layers need, all
    /// weights finite, finite input/target means and finite positive standard deviations.
    pub fn validate(&self) -> Result<(), InvalidModel> {
        let s = &self.sizes;
        if s.len() != 4 {
            return Err(InvalidModel::Shape {
                path: "sizes".into(),
                found: s.len(),
                expected: 4,
            });
        }
        if s[0] != N_FEATURES {
            return Err(InvalidModel::out_of_range(
                "sizes[0]".into(),
                s[0],
                format!("the input width {N_FEATURES} (one per feature)"),
            ));
        }
        for (l, &h) in s.iter().enumerate().take(3).skip(1) {
            if h == 0 || h > MAX_HIDDEN {
                return Err(InvalidModel::out_of_range(
                    format!("sizes[{l}]"),
                    h,
                    format!("a hidden width 1..={MAX_HIDDEN}"),
                ));
            }
        }
        if s[3] != 1 {
            return Err(InvalidModel::out_of_range(
                "sizes[3]".into(),
                s[3],
                "1 (one output)",
            ));
        }
        let (_, expected) = layout(s);
        if self.theta.len() != expected {
            return Err(InvalidModel::LayerMismatch {
                sizes: s.clone(),
                found: self.theta.len(),
                expected,
            });
        }
        for (k, &v) in self.theta.iter().enumerate() {
            InvalidModel::check_finite(|| format!("theta[{k}]"), v)?;
        }
        for f in 0..N_FEATURES {
            InvalidModel::check_finite(|| format!("x_mean[{f}]"), self.x_mean[f])?;
            check_std(format!("x_std[{f}]"), self.x_std[f])?;
        }
        InvalidModel::check_finite(|| "y_mean".into(), self.y_mean)?;
        check_std("y_std".into(), self.y_std)
    }
}

/// A standardisation divisor must be finite and positive.
fn check_std(path: String, v: f64) -> Result<(), InvalidModel> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(InvalidModel::out_of_range(
            path,
            v,
            "a finite standard deviation > 0",
        ))
    }
}

/// Offsets of each layer's weights and biases in `theta`.
fn layout(sizes: &[usize]) -> (Vec<(usize, usize)>, usize) {
    let mut off = 0;
    let mut out = Vec::new();
    for w in sizes.windows(2) {
        let (n_in, n_out) = (w[0], w[1]);
        let ow = off;
        off += n_in * n_out;
        let ob = off;
        off += n_out;
        out.push((ow, ob));
    }
    (out, off)
}

/// Forward pass; fills `acts[l]` with the post-activation output of layer l (acts[0] = input).
fn forward(sizes: &[usize], lay: &[(usize, usize)], theta: &[f64], acts: &mut [Vec<f64>]) {
    let n_layers = sizes.len() - 1;
    for l in 0..n_layers {
        let (n_in, n_out) = (sizes[l], sizes[l + 1]);
        let (ow, ob) = lay[l];
        let (prev, rest) = acts.split_at_mut(l + 1);
        let a_in = &prev[l];
        let a_out = &mut rest[0];
        for j in 0..n_out {
            let w = &theta[ow + j * n_in..ow + (j + 1) * n_in];
            let mut z = theta[ob + j];
            for (wi, ai) in w.iter().zip(a_in.iter()) {
                z += wi * ai;
            }
            a_out[j] = if l + 1 < n_layers { z.max(0.0) } else { z };
        }
    }
}

impl Mlp {
    fn standardise(&self, x: &FeatureRow, out: &mut [f64]) {
        for f in 0..N_FEATURES {
            out[f] = (x[f] - self.x_mean[f]) / self.x_std[f];
        }
    }
}

impl Regressor for Mlp {
    fn name(&self) -> &'static str {
        "nn"
    }

    fn predict_row(&self, x: &FeatureRow) -> f64 {
        let (lay, _) = layout(&self.sizes);
        let mut acts: Vec<Vec<f64>> = self.sizes.iter().map(|&s| vec![0.0; s]).collect();
        self.standardise(x, &mut acts[0]);
        forward(&self.sizes, &lay, &self.theta, &mut acts);
        self.y_mean + self.y_std * acts[self.sizes.len() - 1][0]
    }
}

impl Fit for ValidMlpParams {
    type Model = Mlp;

    fn fit(&self, x: &[FeatureRow], y: &[f64]) -> Result<Mlp, ModelError> {
        check_training_set("nn", x, y)?;
        let p = &self.0;
        let n = x.len();
        let nf = n as f64;
        // Standardisation.
        let mut x_mean = [0.0; N_FEATURES];
        let mut x_std = [0.0; N_FEATURES];
        for f in 0..N_FEATURES {
            let m = x.iter().map(|r| r[f]).sum::<f64>() / nf;
            let v = x.iter().map(|r| (r[f] - m).powi(2)).sum::<f64>() / nf;
            x_mean[f] = m;
            x_std[f] = if v.sqrt() > 1e-12 { v.sqrt() } else { 1.0 };
        }
        let y_mean = y.iter().sum::<f64>() / nf;
        let ys = (y.iter().map(|v| (v - y_mean).powi(2)).sum::<f64>() / nf).sqrt();
        let y_std = if ys > 1e-12 { ys } else { 1.0 };
        let xs: Vec<[f64; N_FEATURES]> = x
            .iter()
            .map(|r| std::array::from_fn(|f| (r[f] - x_mean[f]) / x_std[f]))
            .collect();
        let yt: Vec<f64> = y.iter().map(|v| (v - y_mean) / y_std).collect();

        let sizes = vec![N_FEATURES, p.hidden[0], p.hidden[1], 1];
        let (lay, n_params) = layout(&sizes);
        let n_layers = sizes.len() - 1;
        let mut rng = seeded(p.seed);
        let mut theta = vec![0.0; n_params];
        for l in 0..n_layers {
            let (n_in, n_out) = (sizes[l], sizes[l + 1]);
            // He for ReLU layers; the linear output layer uses variance 1/n_in.
            let gain = if l + 1 < n_layers { 2.0 } else { 1.0 };
            let sd = (gain / n_in as f64).sqrt();
            let (ow, _) = lay[l];
            for w in &mut theta[ow..ow + n_in * n_out] {
                *w = sd * normal(&mut rng);
            }
        }
        let mut grad = vec![0.0; n_params];
        let mut m1 = vec![0.0; n_params];
        let mut m2 = vec![0.0; n_params];
        let mut is_weight = vec![false; n_params];
        for &(ow, ob) in &lay {
            is_weight[ow..ob].iter_mut().for_each(|b| *b = true);
        }
        let mut acts: Vec<Vec<f64>> = sizes.iter().map(|&s| vec![0.0; s]).collect();
        let mut deltas: Vec<Vec<f64>> = sizes.iter().map(|&s| vec![0.0; s]).collect();
        let mut order: Vec<usize> = (0..n).collect();
        let (b1, b2, eps): (f64, f64, f64) = (0.9, 0.999, 1e-8);
        let mut step = 0i32;
        for epoch in 0..p.epochs {
            shuffle(&mut rng, &mut order);
            let mut loss = 0.0;
            for batch in order.chunks(p.batch_size) {
                grad.iter_mut().for_each(|g| *g = 0.0);
                let inv_b = 1.0 / batch.len() as f64;
                for &i in batch {
                    acts[0].copy_from_slice(&xs[i]);
                    forward(&sizes, &lay, &theta, &mut acts);
                    let err = acts[n_layers][0] - yt[i];
                    loss += err * err;
                    deltas[n_layers][0] = err * inv_b;
                    for l in (0..n_layers).rev() {
                        let (n_in, n_out) = (sizes[l], sizes[l + 1]);
                        let (ow, ob) = lay[l];
                        let (d_lo, d_hi) = deltas.split_at_mut(l + 1);
                        let d_out = &d_hi[0];
                        let d_in = &mut d_lo[l];
                        d_in.iter_mut().for_each(|d| *d = 0.0);
                        for j in 0..n_out {
                            let dj = d_out[j];
                            if dj == 0.0 {
                                continue;
                            }
                            grad[ob + j] += dj;
                            let row = ow + j * n_in;
                            for k in 0..n_in {
                                grad[row + k] += dj * acts[l][k];
                                d_in[k] += theta[row + k] * dj;
                            }
                        }
                        if l > 0 {
                            // ReLU derivative of the layer below.
                            for k in 0..n_in {
                                if acts[l][k] <= 0.0 {
                                    d_in[k] = 0.0;
                                }
                            }
                        }
                    }
                }
                if p.l2 > 0.0 {
                    for (g, (t, w)) in grad.iter_mut().zip(theta.iter().zip(&is_weight)) {
                        if *w {
                            *g += p.l2 * t;
                        }
                    }
                }
                match p.optimizer {
                    Optimizer::Sgd => {
                        for (t, g) in theta.iter_mut().zip(&grad) {
                            *t -= p.learning_rate * g;
                        }
                    }
                    Optimizer::Adam => {
                        step += 1;
                        let c1 = 1.0 - b1.powi(step);
                        let c2 = 1.0 - b2.powi(step);
                        for k in 0..n_params {
                            let g = grad[k];
                            m1[k] = b1 * m1[k] + (1.0 - b1) * g;
                            m2[k] = b2 * m2[k] + (1.0 - b2) * g * g;
                            let mh = m1[k] / c1;
                            let vh = m2[k] / c2;
                            theta[k] -= p.learning_rate * mh / (vh.sqrt() + eps);
                        }
                    }
                }
            }
            if !loss.is_finite() {
                return Err(ModelError::Diverged { model: "nn", epoch });
            }
        }
        Ok(Mlp {
            sizes,
            theta,
            x_mean,
            x_std,
            y_mean,
            y_std,
        })
    }
}

#[cfg(test)]
mod tests {
    use rand::Rng;

    use super::*;

    fn linear_data() -> (Vec<FeatureRow>, Vec<f64>) {
        let mut rng = seeded(3);
        let mut x = Vec::new();
        let mut y = Vec::new();
        for _ in 0..400 {
            let mut r = [0.0; N_FEATURES];
            for v in r.iter_mut() {
                *v = rng.random::<f64>() * 10.0;
            }
            y.push(0.1 + 0.03 * r[0] - 0.02 * r[4] + 0.01 * r[8]);
            x.push(r);
        }
        (x, y)
    }

    #[test]
    fn learns_a_linear_function() {
        let (x, y) = linear_data();
        let m = MlpParams::default().check().unwrap().fit(&x, &y).unwrap();
        let se: f64 = x
            .iter()
            .zip(&y)
            .map(|(xi, yi)| (m.predict_row(xi) - yi).powi(2))
            .sum();
        let rmse = (se / y.len() as f64).sqrt();
        let sd = {
            let mean = y.iter().sum::<f64>() / y.len() as f64;
            (y.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / y.len() as f64).sqrt()
        };
        assert!(rmse < 0.1 * sd, "rmse {rmse} vs target sd {sd}");
    }

    #[test]
    fn sgd_also_learns() {
        let (x, y) = linear_data();
        let p = MlpParams {
            optimizer: Optimizer::Sgd,
            learning_rate: 0.05,
            ..MlpParams::default()
        };
        let m = p.check().unwrap().fit(&x, &y).unwrap();
        let se: f64 = x
            .iter()
            .zip(&y)
            .map(|(xi, yi)| (m.predict_row(xi) - yi).powi(2))
            .sum();
        assert!((se / y.len() as f64).sqrt() < 0.02);
    }

    #[test]
    fn fit_is_deterministic_for_a_seed() {
        let (x, y) = linear_data();
        let p = MlpParams {
            epochs: 5,
            ..MlpParams::default()
        };
        let a = p.check().unwrap().fit(&x, &y).unwrap();
        let b = p.check().unwrap().fit(&x, &y).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn invalid_params_are_rejected() {
        let bad = MlpParams {
            hidden: [0, 4],
            ..MlpParams::default()
        };
        assert_eq!(bad.check().unwrap_err().param, "hidden");
        let bad = MlpParams {
            learning_rate: -1.0,
            ..MlpParams::default()
        };
        assert_eq!(bad.check().unwrap_err().param, "learning_rate");
    }

    #[test]
    fn validate_rejects_non_finite_weights_and_statistics() {
        let (x, y) = linear_data();
        let p = MlpParams {
            hidden: [4, 3],
            epochs: 1,
            ..MlpParams::default()
        };
        let m = p.check().unwrap().fit(&x, &y).unwrap();
        m.validate().unwrap();
        let mut bad = m.clone();
        bad.theta[5] = f64::NAN;
        assert!(matches!(
            bad.validate(),
            Err(InvalidModel::NonFinite { path, .. }) if path == "theta[5]"
        ));
        let mut bad = m.clone();
        bad.x_std[2] = f64::INFINITY;
        assert!(matches!(
            bad.validate(),
            Err(InvalidModel::OutOfRange { path, .. }) if path == "x_std[2]"
        ));
        let mut bad = m;
        bad.y_mean = f64::NEG_INFINITY;
        assert!(matches!(
            bad.validate(),
            Err(InvalidModel::NonFinite { .. })
        ));
    }
}
