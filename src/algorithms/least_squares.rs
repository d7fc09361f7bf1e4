//! Ordinary least-squares line fit, used by the motor calibration.

use serde::{Deserialize, Serialize};

/// `y = slope * x + intercept`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinearFit {
    /// Slope.
    pub slope: f64,
    /// Intercept.
    pub intercept: f64,
}

impl LinearFit {
    /// Evaluate the line at `x`.
    pub fn eval(&self, x: f64) -> f64 {
        self.slope * x + self.intercept
    }
}

/// Least-squares fit of `ys` against `xs`, with the root-mean-square residual.
/// None when fewer than two points or all `xs` are equal.
pub fn fit_line(xs: &[f64], ys: &[f64]) -> Option<(LinearFit, f64)> {
    let n = xs.len().min(ys.len());
    if n < 2 {
        return None;
    }
    let mean_x = xs[..n].iter().sum::<f64>() / n as f64;
    let mean_y = ys[..n].iter().sum::<f64>() / n as f64;
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for (x, y) in xs[..n].iter().zip(&ys[..n]) {
        sxx += (x - mean_x) * (x - mean_x);
        sxy += (x - mean_x) * (y - mean_y);
    }
    if sxx <= f64::EPSILON * n as f64 {
        return None;
    }
    let slope = sxy / sxx;
    let fit = LinearFit {
        slope,
        intercept: mean_y - slope * mean_x,
    };
    let rms = (xs[..n]
        .iter()
        .zip(&ys[..n])
        .map(|(x, y)| (fit.eval(*x) - y).powi(2))
        .sum::<f64>()
        / n as f64)
        .sqrt();
    Some((fit, rms))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_line_is_recovered() {
        let xs = [1.0, 2.0, 3.0, 4.0];
        let ys: Vec<f64> = xs.iter().map(|x| 0.06 * x + 0.04).collect();
        let (fit, rms) = fit_line(&xs, &ys).expect("fit");
        assert!((fit.slope - 0.06).abs() < 1e-12 && (fit.intercept - 0.04).abs() < 1e-12);
        assert!(rms < 1e-12);
    }

    #[test]
    fn degenerate_inputs_give_none() {
        assert!(fit_line(&[1.0], &[2.0]).is_none());
        assert!(fit_line(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]).is_none());
    }

    #[test]
    fn noisy_points_give_the_residual() {
        let (fit, rms) = fit_line(&[0.0, 1.0, 2.0], &[0.0, 2.0, 2.0]).expect("fit");
        assert!((fit.slope - 1.0).abs() < 1e-12);
        assert!(rms > 0.3 && rms < 0.5, "rms {rms}");
    }
}
