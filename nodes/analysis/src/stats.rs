//! The statistics of the paper's analysis: means and SDs, ordinary least squares with an
//! intercept, and variance inflation factors. Small dense problems (a handful of predictors),
//! solved by Gaussian elimination with partial pivoting on the normal equations.

use serde::Serialize;

/// Mean and sample standard deviation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeanSd {
    pub mean: f64,
    /// Sample SD (n - 1); 0 for one value.
    pub sd: f64,
    pub n: usize,
}

/// Mean and SD of the finite values; `None` when there are none.
pub fn mean_sd(values: impl IntoIterator<Item = f64>) -> Option<MeanSd> {
    let v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    let n = v.len();
    let mean = v.iter().sum::<f64>() / n as f64;
    let sd = if n > 1 {
        (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    } else {
        0.0
    };
    Some(MeanSd { mean, sd, n })
}

/// The median of the finite values.
pub fn median(values: impl IntoIterator<Item = f64>) -> Option<f64> {
    let mut v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    Some(if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    })
}

/// Quartiles (0, 25, 50, 75, 100 %) by linear interpolation.
pub fn quartiles(values: impl IntoIterator<Item = f64>) -> Option<[f64; 5]> {
    let mut v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| {
        let x = p * (v.len() - 1) as f64;
        let (i, f) = (x.floor() as usize, x - x.floor());
        let j = (i + 1).min(v.len() - 1);
        v[i] + f * (v[j] - v[i])
    };
    Some([q(0.0), q(0.25), q(0.5), q(0.75), q(1.0)])
}

/// A fitted linear model `y = intercept + sum coef_j x_j`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LinearFit {
    pub intercept: f64,
    pub coefficients: Vec<f64>,
    /// Coefficient of determination.
    pub r_squared: f64,
    pub n: usize,
}

impl LinearFit {
    pub fn predict(&self, x: &[f64]) -> f64 {
        self.intercept
            + self
                .coefficients
                .iter()
                .zip(x)
                .map(|(c, v)| c * v)
                .sum::<f64>()
    }
}

/// Why a model could not be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    #[error("{n} observations for {p} predictors and an intercept: too few")]
    TooFew { n: usize, p: usize },
    #[error("the predictors are collinear (or one is constant): no unique fit")]
    Singular,
}

/// Solves `a x = b` (n x n, row-major) in place; `None` when `a` is singular.
fn solve(mut a: Vec<f64>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    let scale = a.iter().fold(0.0_f64, |m, v| m.max(v.abs())).max(1e-300);
    for col in 0..n {
        let pivot =
            (col..n).max_by(|&i, &j| a[i * n + col].abs().total_cmp(&a[j * n + col].abs()))?;
        if a[pivot * n + col].abs() <= 1e-12 * scale {
            return None;
        }
        if pivot != col {
            for k in 0..n {
                a.swap(col * n + k, pivot * n + k);
            }
            b.swap(col, pivot);
        }
        for row in col + 1..n {
            let f = a[row * n + col] / a[col * n + col];
            for k in col..n {
                a[row * n + k] -= f * a[col * n + k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = vec![0.0; n];
    for row in (0..n).rev() {
        let s: f64 = (row + 1..n).map(|k| a[row * n + k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row * n + row];
    }
    Some(x)
}

/// Ordinary least squares of `y` on the columns of `x` (one row per observation) with an
/// intercept. Predictors are centred and scaled first, so volumes in ml and angles in degrees
/// condition the system alike.
pub fn ols(x: &[Vec<f64>], y: &[f64]) -> Result<LinearFit, FitError> {
    let n = y.len().min(x.len());
    let p = x.first().map_or(0, Vec::len);
    if n < p + 2 {
        return Err(FitError::TooFew { n, p });
    }
    let mean_x: Vec<f64> = (0..p)
        .map(|j| x[..n].iter().map(|r| r[j]).sum::<f64>() / n as f64)
        .collect();
    let sd_x: Vec<f64> = (0..p)
        .map(|j| {
            (x[..n]
                .iter()
                .map(|r| (r[j] - mean_x[j]).powi(2))
                .sum::<f64>()
                / n as f64)
                .sqrt()
        })
        .collect();
    if sd_x.iter().any(|s| s.is_nan() || *s <= 0.0) {
        return Err(FitError::Singular);
    }
    let mean_y = y[..n].iter().sum::<f64>() / n as f64;
    let mut a = vec![0.0; p * p];
    let mut b = vec![0.0; p];
    for (xi, yi) in x[..n].iter().zip(&y[..n]) {
        let z: Vec<f64> = (0..p).map(|j| (xi[j] - mean_x[j]) / sd_x[j]).collect();
        for j in 0..p {
            b[j] += z[j] * (yi - mean_y);
            for k in 0..p {
                a[j * p + k] += z[j] * z[k];
            }
        }
    }
    let beta = solve(a, b).ok_or(FitError::Singular)?;
    let coefficients: Vec<f64> = beta.iter().zip(&sd_x).map(|(b, s)| b / s).collect();
    let intercept = mean_y
        - coefficients
            .iter()
            .zip(&mean_x)
            .map(|(c, m)| c * m)
            .sum::<f64>();
    let fit = LinearFit {
        intercept,
        coefficients,
        r_squared: 0.0,
        n,
    };
    let ss_tot: f64 = y[..n].iter().map(|v| (v - mean_y).powi(2)).sum();
    let ss_res: f64 = (0..n).map(|i| (y[i] - fit.predict(&x[i])).powi(2)).sum();
    Ok(LinearFit {
        r_squared: if ss_tot > 0.0 {
            1.0 - ss_res / ss_tot
        } else {
            1.0
        },
        ..fit
    })
}

/// Variance inflation factor of each predictor: 1 / (1 - R^2) of it regressed on the others
/// (infinite when it is a linear combination of them).
pub fn vif(x: &[Vec<f64>]) -> Vec<f64> {
    let p = x.first().map_or(0, Vec::len);
    (0..p)
        .map(|j| {
            if p < 2 {
                return 1.0;
            }
            let others: Vec<Vec<f64>> = x
                .iter()
                .map(|r| (0..p).filter(|&k| k != j).map(|k| r[k]).collect())
                .collect();
            let target: Vec<f64> = x.iter().map(|r| r[j]).collect();
            match ols(&others, &target) {
                Ok(f) if f.r_squared < 1.0 => 1.0 / (1.0 - f.r_squared),
                _ => f64::INFINITY,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic spread of values in [0, 1) (no RNG crate needed).
    fn spread(i: usize, k: u64) -> f64 {
        let h = (i as u64 + 1)
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(k.wrapping_mul(0xBF58_476D_1CE4_E5B9));
        let h = (h ^ (h >> 31)).wrapping_mul(0x94D0_49BB_1331_11EB);
        (h >> 11) as f64 / (1u64 << 53) as f64
    }

    #[test]
    fn mean_sd_and_quartiles() {
        let m = mean_sd([2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0, f64::NAN]).expect("values");
        assert_eq!(m.n, 8);
        assert!((m.mean - 5.0).abs() < 1e-12);
        assert!((m.sd - (32.0_f64 / 7.0).sqrt()).abs() < 1e-12);
        assert_eq!(median([3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median([4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(
            quartiles([1.0, 2.0, 3.0, 4.0, 5.0]),
            Some([1.0, 2.0, 3.0, 4.0, 5.0])
        );
        assert!(mean_sd([f64::NAN]).is_none());
    }

    /// Known coefficients come back from noisy data on scales as different as the study's
    /// (volume ~100 ml, distance ~2 cardiac lengths, angle ~50 degrees).
    #[test]
    fn ols_recovers_known_coefficients() {
        let n = 2000;
        let x: Vec<Vec<f64>> = (0..n)
            .map(|i| {
                vec![
                    80.0 + 60.0 * spread(i, 1),
                    1.5 + 1.5 * spread(i, 2),
                    20.0 + 60.0 * spread(i, 3),
                ]
            })
            .collect();
        let truth = [0.35, -12.0, 0.08];
        let y: Vec<f64> = x
            .iter()
            .enumerate()
            .map(|(i, r)| {
                40.0 + truth[0] * r[0]
                    + truth[1] * r[1]
                    + truth[2] * r[2]
                    + 0.5 * (spread(i, 4) - 0.5)
            })
            .collect();
        let f = ols(&x, &y).expect("fit");
        for (got, want) in f.coefficients.iter().zip(truth) {
            assert!(
                (got - want).abs() < 0.02 * want.abs().max(0.1),
                "{got} vs {want}"
            );
        }
        assert!((f.intercept - 40.0).abs() < 0.5, "{}", f.intercept);
        assert!(f.r_squared > 0.99);
        // Independent predictors: VIF near 1.
        for v in vif(&x) {
            assert!((1.0..1.05).contains(&v), "{v}");
        }
    }

    #[test]
    fn collinear_predictors_are_refused_and_inflate() {
        let x: Vec<Vec<f64>> = (0..50)
            .map(|i| {
                let a = spread(i, 1);
                vec![a, 2.0 * a + 1.0]
            })
            .collect();
        let y: Vec<f64> = x.iter().map(|r| r[0]).collect();
        assert_eq!(ols(&x, &y), Err(FitError::Singular));
        assert!(vif(&x).iter().all(|v| *v > 1e6));
        // Partly collinear: x2 = x1 + noise gives a VIF well above 1.
        let x: Vec<Vec<f64>> = (0..500)
            .map(|i| {
                let a = spread(i, 1);
                vec![a, a + 0.3 * spread(i, 2)]
            })
            .collect();
        let v = vif(&x);
        assert!(v[0] > 5.0 && v[1] > 5.0, "{v:?}");
        assert_eq!(
            ols(&x[..2], &[1.0, 2.0]),
            Err(FitError::TooFew { n: 2, p: 2 })
        );
    }
}
