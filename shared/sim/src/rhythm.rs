//! The student's own rhythm: stride-to-stride fluctuations with the
//! long-range correlation of healthy gait, and the detrended fluctuation
//! analysis (DFA) that measures it.
//!
//! # What healthy gait shows
//!
//! The stride interval of a healthy adult walking at a steady speed
//! fluctuates by a few percent (coefficient of variation about 2–4 %), and
//! the fluctuations are not independent from stride to stride: they are
//! long-range correlated, a 1/f-like spectrum whose DFA exponent α lies
//! around 0.75–1.0 (Hausdorff, Peng, Ladin, Wei & Goldberger 1995, J Appl
//! Physiol 78(1) 349–358, "Is walking a random walk?"; Hausdorff et al.
//! 1996, J Appl Physiol 80(5) 1448–1457, the exponent stable across slow,
//! normal and fast walking). Independent draws per stride give α = 0.5;
//! a random walk gives 1.5.
//!
//! # The generator
//!
//! [`LongRangeNoise`] sums first-order autoregressive components whose
//! time constants are spaced by a factor of 4 from 1 to 4⁵ strides. A
//! component of time constant τ has a Lorentzian spectrum, flat below
//! 1/(2πτ); a family of them with variances ∝ τ^γ has, between the
//! shortest and the longest time constant, a spectrum ∝ f^−(1+γ), and a
//! spectrum ∝ f^−β has the DFA exponent α = (1 + β)/2. So γ = 2α − 2: equal
//! variances give 1/f (α = 1), variances falling with τ a shallower
//! spectrum. Every component starts from its stationary distribution, so
//! the walk is stationary from its first stride. The shortest component is
//! white, and the finite family bends the power law at its ends, so the
//! weights are shaped for a slightly lower exponent than asked (a table of
//! the measured bias); the exponents it reaches are [`ALPHA_RANGE`]. The
//! output has unit variance; the caller scales it by the coefficient of
//! variation.
//!
//! Allocation-free, fixed size, deterministic for the [`Rng`] it is given.
use crate::rng::Rng;

/// Components of [`LongRangeNoise`].
pub const COMPONENTS: usize = 6;

/// The DFA exponents [`LongRangeNoise`] can give.
pub const ALPHA_RANGE: (f64, f64) = (0.7, 1.1);

/// The exponent the weights are shaped for, so that [`dfa_alpha`] measures
/// `alpha`: the finite family's spectrum is not quite the power law (its
/// shortest and longest components bend it), which raises the measured
/// exponent most where the asked one is low. The table is that bias, as
/// [`dfa_alpha`] measured it on series of 2048 strides (eight seeds per
/// row): shaped-for → measured.
fn shaping_alpha(alpha: f64) -> f64 {
    const MEASURED: [(f64, f64); 8] = [
        (0.5, 0.697),
        (0.6, 0.742),
        (0.7, 0.794),
        (0.8, 0.854),
        (0.85, 0.886),
        (0.9, 0.920),
        (1.0, 0.992),
        (1.1, 1.068),
    ];
    let a = if alpha.is_finite() {
        alpha.clamp(ALPHA_RANGE.0, ALPHA_RANGE.1)
    } else {
        0.85
    };
    let i = MEASURED
        .windows(2)
        .position(|w| a <= w[1].1)
        .unwrap_or(MEASURED.len() - 2);
    let ((s0, m0), (s1, m1)) = (MEASURED[i], MEASURED[i + 1]);
    (s0 + (a - m0) * (s1 - s0) / (m1 - m0)).clamp(0.5, 1.2)
}

/// Time constant of component k, strides: 4^k.
fn tau_strides(k: usize) -> f64 {
    4f64.powi(k as i32)
}

/// Unit-variance, long-range correlated noise, one value per stride.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LongRangeNoise {
    state: [f64; COMPONENTS],
    rho: [f64; COMPONENTS],
    /// √(weight) per component; the weights sum to 1.
    gain: [f64; COMPONENTS],
}

impl LongRangeNoise {
    /// Noise whose DFA exponent is about `alpha` (clamped to
    /// [`ALPHA_RANGE`]; see the module docs), first state drawn from `rng`.
    pub fn new(alpha: f64, rng: &mut Rng) -> LongRangeNoise {
        let gamma = 2.0 * shaping_alpha(alpha) - 2.0;
        let mut w = [0.0; COMPONENTS];
        for (k, wk) in w.iter_mut().enumerate() {
            *wk = tau_strides(k).powf(gamma);
        }
        let total: f64 = w.iter().sum();
        let mut n = LongRangeNoise {
            state: [0.0; COMPONENTS],
            rho: [0.0; COMPONENTS],
            gain: [0.0; COMPONENTS],
        };
        for (k, &wk) in w.iter().enumerate() {
            // The shortest component is white: AR(1) at one stride would
            // correlate neighbours beyond what the exponent asks.
            n.rho[k] = if k == 0 {
                0.0
            } else {
                (-1.0 / tau_strides(k)).exp()
            };
            n.gain[k] = (wk / total).sqrt();
            n.state[k] = rng.normal();
        }
        n
    }

    /// The current value (unit variance over the long run).
    pub fn value(&self) -> f64 {
        self.state.iter().zip(&self.gain).map(|(s, g)| s * g).sum()
    }

    /// Advances one stride and returns the new value.
    pub fn next(&mut self, rng: &mut Rng) -> f64 {
        for k in 0..COMPONENTS {
            let r = self.rho[k];
            self.state[k] = r * self.state[k] + (1.0 - r * r).sqrt() * rng.normal();
        }
        self.value()
    }
}

/// The DFA exponent α of a series (Peng et al.'s detrended fluctuation
/// analysis, first order): the series' cumulative sum of deviations from
/// its mean is cut into windows of n points, a line is fitted in each, and
/// F(n) is the RMS of the residuals; α is the slope of log F against log n
/// over window sizes from 4 to N/4 points, log-spaced. NaN for fewer than
/// 32 values. Allocates (analysis only, not for a realtime step).
pub fn dfa_alpha(x: &[f64]) -> f64 {
    let n = x.len();
    if n < 32 {
        return f64::NAN;
    }
    let mean = x.iter().sum::<f64>() / n as f64;
    let mut y = Vec::with_capacity(n);
    let mut acc = 0.0;
    for v in x {
        acc += v - mean;
        y.push(acc);
    }
    let (lo, hi) = (4.0f64, n as f64 / 4.0);
    let steps = 12;
    let mut pts = Vec::new();
    let mut last = 0usize;
    for i in 0..steps {
        let s = (lo.ln() + (hi.ln() - lo.ln()) * i as f64 / (steps - 1) as f64).exp();
        let w = s.round() as usize;
        if w == last || w < 4 {
            continue;
        }
        last = w;
        let windows = n / w;
        let mut sq = 0.0;
        for b in 0..windows {
            let seg = &y[b * w..(b + 1) * w];
            // Least-squares line through (t, seg[t]).
            let tm = (w as f64 - 1.0) / 2.0;
            let ym = seg.iter().sum::<f64>() / w as f64;
            let (mut sxy, mut sxx) = (0.0, 0.0);
            for (t, v) in seg.iter().enumerate() {
                let dt = t as f64 - tm;
                sxy += dt * (v - ym);
                sxx += dt * dt;
            }
            let slope = sxy / sxx;
            for (t, v) in seg.iter().enumerate() {
                let r = v - ym - slope * (t as f64 - tm);
                sq += r * r;
            }
        }
        let f = (sq / (windows * w) as f64).sqrt();
        pts.push(((w as f64).ln(), f.ln()));
    }
    let m = pts.len() as f64;
    let xm = pts.iter().map(|p| p.0).sum::<f64>() / m;
    let ym = pts.iter().map(|p| p.1).sum::<f64>() / m;
    let sxy: f64 = pts.iter().map(|p| (p.0 - xm) * (p.1 - ym)).sum();
    let sxx: f64 = pts.iter().map(|p| (p.0 - xm).powi(2)).sum();
    sxy / sxx
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series(alpha: f64, seed: u64, n: usize) -> Vec<f64> {
        let mut rng = Rng::new(seed);
        let mut g = LongRangeNoise::new(alpha, &mut rng);
        (0..n).map(|_| g.next(&mut rng)).collect()
    }

    #[test]
    fn dfa_tells_white_noise_from_a_random_walk() {
        let mut rng = Rng::new(3);
        let white: Vec<f64> = (0..4096).map(|_| rng.normal()).collect();
        let walk: Vec<f64> = white
            .iter()
            .scan(0.0, |s, v| {
                *s += v;
                Some(*s)
            })
            .collect();
        let (a_w, a_r) = (dfa_alpha(&white), dfa_alpha(&walk));
        assert!((a_w - 0.5).abs() < 0.1, "white {a_w}");
        assert!((a_r - 1.5).abs() < 0.15, "walk {a_r}");
        assert!(dfa_alpha(&white[..10]).is_nan());
    }

    #[test]
    fn the_generator_has_unit_variance_and_the_asked_exponent() {
        for (alpha, seed) in [(0.75, 1), (0.85, 2), (1.0, 3)] {
            let mut a = Vec::new();
            let mut var = Vec::new();
            for s in 0..6 {
                let x = series(alpha, seed * 100 + s, 2048);
                a.push(dfa_alpha(&x));
                var.push(x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64);
            }
            let mean_a = a.iter().sum::<f64>() / a.len() as f64;
            let mean_v = var.iter().sum::<f64>() / var.len() as f64;
            assert!((mean_a - alpha).abs() < 0.06, "α {alpha}: {a:?}");
            // The slowest component (1024 strides) wanders over 2048, so
            // the sample variance of one series is itself variable.
            assert!((mean_v - 1.0).abs() < 0.35, "α {alpha}: variance {var:?}");
        }
        // Long-range correlated fluctuations are not independent draws.
        let x = series(0.9, 9, 2048);
        assert!(dfa_alpha(&x) > 0.7);
    }

    #[test]
    fn same_rng_same_series() {
        assert_eq!(series(0.85, 5, 64), series(0.85, 5, 64));
        assert_ne!(series(0.85, 5, 64), series(0.85, 6, 64));
    }
}
