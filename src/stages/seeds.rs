//! Statistics over seeds for `compare`: the spread of one metric over runs that differ
//! only in their seed, and the paired difference of two methods trained with the same
//! seeds (which cancels whatever the seed does to both).

/// Mean, sample standard deviation (n − 1) and range of values.
#[derive(Clone, Debug, PartialEq)]
pub struct Spread {
    pub n: usize,
    pub mean: f64,
    /// `None` for a single value.
    pub std: Option<f64>,
    pub min: f64,
    pub max: f64,
}

impl Spread {
    /// The spread of `values`; `None` if there are none.
    pub fn of(values: &[f64]) -> Option<Spread> {
        let n = values.len();
        if n == 0 {
            return None;
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let std = (n > 1).then(|| {
            let ss: f64 = values.iter().map(|v| (v - mean) * (v - mean)).sum();
            (ss / (n - 1) as f64).sqrt()
        });
        let min = values.iter().copied().fold(f64::INFINITY, f64::min);
        let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Some(Spread {
            n,
            mean,
            std,
            min,
            max,
        })
    }

    /// `mean ± std (min–max)` with `digits` decimals, scaled by `scale` (100 for %); a
    /// single value alone.
    pub fn format(&self, digits: usize, scale: f64) -> String {
        let f = |v: f64| format!("{:.digits$}", v * scale);
        match self.std {
            Some(s) => format!(
                "{} ± {} ({}–{})",
                f(self.mean),
                f(s),
                f(self.min),
                f(self.max)
            ),
            None => f(self.mean),
        }
    }
}

/// The per-seed differences a − b of two methods (seed i of one against seed i of the
/// other), their spread, and in how many seeds the sign of the mean holds.
#[derive(Clone, Debug, PartialEq)]
pub struct Paired {
    pub diffs: Vec<f64>,
    pub spread: Spread,
    /// Seeds whose difference has the sign of the mean (0 counts for neither).
    pub sign_holds: usize,
}

impl Paired {
    /// `a[i] − b[i]` for every seed i; `None` if the lengths differ or are 0.
    pub fn of(a: &[f64], b: &[f64]) -> Option<Paired> {
        if a.len() != b.len() {
            return None;
        }
        let diffs: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
        let spread = Spread::of(&diffs)?;
        let sign = spread.mean.signum();
        let sign_holds = diffs
            .iter()
            .filter(|d| **d != 0.0 && d.signum() == sign)
            .count();
        Some(Paired {
            diffs,
            spread,
            sign_holds,
        })
    }

    /// True when every seed's difference has the same sign (and none is 0): the
    /// difference is not within the seed spread.
    pub fn consistent(&self) -> bool {
        self.spread.mean != 0.0 && self.sign_holds == self.diffs.len()
    }
}
