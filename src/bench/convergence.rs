//! Richardson extrapolation in the cell size: the converged value of a result measured at
//! several resolutions, the observed order of convergence, and the resolution a given accuracy
//! needs.
//!
//! The model is f(h) = f_0 + C h^p for the cell size h (here in grain diameters, h = 1 /
//! cells per diameter). With three resolutions or more, p is observed from the three finest
//! (Roache 1998, "Verification and Validation in Computational Science and Engineering", §5.4,
//! for non-constant refinement ratios): the ratio of successive differences
//! (f_2 - f_1) / (f_3 - f_2) = (h_2^p - h_1^p) / (h_3^p - h_2^p) is solved for p by bisection.
//! With two, p must be assumed. Pure functions: no I/O.

/// A result extrapolated to zero cell size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Extrapolation {
    /// The order p of f(h) = f_0 + C h^p.
    pub order: f64,
    /// Whether `order` was observed from three resolutions (`false`: assumed).
    pub observed: bool,
    /// f_0, the value at h = 0.
    pub limit: f64,
    /// C, the leading error coefficient (units of f per h^p).
    pub coefficient: f64,
}

impl Extrapolation {
    /// The model's error f(h) - f_0 at cell size `h`.
    pub fn error_at(&self, h: f64) -> f64 {
        self.coefficient * h.powf(self.order)
    }

    /// The largest cell size at which the model's error is at most `relative` of |f_0|:
    /// h = (relative |f_0| / |C|)^(1/p). Infinite when C is zero.
    pub fn cell_size_within(&self, relative: f64) -> f64 {
        if self.coefficient == 0.0 {
            return f64::INFINITY;
        }
        (relative * self.limit.abs() / self.coefficient.abs()).powf(1.0 / self.order)
    }
}

/// Why a set of resolutions gives no extrapolation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum NoExtrapolation {
    /// Fewer than two distinct cell sizes.
    TooFewResolutions,
    /// The successive differences change sign: the results oscillate with h (or scatter more
    /// than they converge), so no monotone f_0 + C h^p fits them.
    Oscillating,
    /// The differences grow as h falls, or shrink too slowly for any p >= `MIN_ORDER`.
    NotConverging,
}

impl std::fmt::Display for NoExtrapolation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::TooFewResolutions => "fewer than two resolutions",
            Self::Oscillating => "oscillating: successive differences change sign",
            Self::NotConverging => "not converging: differences do not shrink with h",
        })
    }
}

/// Smallest and largest observable order: outside them the bisection reports no convergence.
pub const MIN_ORDER: f64 = 0.05;
/// See [`MIN_ORDER`].
pub const MAX_ORDER: f64 = 12.0;

/// Extrapolate `points` (cell size h > 0, value f) to h = 0. With three or more distinct h the
/// order is observed from the three finest; with two, `assumed_order` is used.
pub fn richardson(
    points: &[(f64, f64)],
    assumed_order: f64,
) -> Result<Extrapolation, NoExtrapolation> {
    let p = finest_first(points);
    match p.len() {
        0 | 1 => Err(NoExtrapolation::TooFewResolutions),
        2 => Ok(fit(p[0], p[1], assumed_order, false)),
        _ => {
            let (a, b, c) = (p[0], p[1], p[2]);
            let order = observed_order(a, b, c)?;
            Ok(fit(a, b, order, true))
        }
    }
}

/// The usable points (h > 0, both finite), finest first, one per cell size (the first given).
fn finest_first(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut p: Vec<(f64, f64)> = points
        .iter()
        .copied()
        .filter(|(h, f)| *h > 0.0 && h.is_finite() && f.is_finite())
        .collect();
    p.sort_by(|a, b| a.0.total_cmp(&b.0));
    p.dedup_by(|a, b| a.0 == b.0);
    p
}

/// f_0 and C through the two finest points at order `order`.
fn fit(fine: (f64, f64), coarse: (f64, f64), order: f64, observed: bool) -> Extrapolation {
    let coefficient = (coarse.1 - fine.1) / (coarse.0.powf(order) - fine.0.powf(order));
    Extrapolation {
        order,
        observed,
        limit: fine.1 - coefficient * fine.0.powf(order),
        coefficient,
    }
}

/// The order p of three points h_1 < h_2 < h_3 (Roache's generalised Richardson).
fn observed_order(
    (h1, f1): (f64, f64),
    (h2, f2): (f64, f64),
    (h3, f3): (f64, f64),
) -> Result<f64, NoExtrapolation> {
    let (d21, d32) = (f2 - f1, f3 - f2);
    if d21 == 0.0 && d32 == 0.0 {
        // Exactly converged: any order fits; the first-order one is the cautious one.
        return Ok(1.0);
    }
    if d21 * d32 <= 0.0 {
        return Err(NoExtrapolation::Oscillating);
    }
    let ratio = d21 / d32;
    // q(p) = (h2^p - h1^p) / (h3^p - h2^p) falls monotonically from ln(h2/h1) / ln(h3/h2)
    // at p -> 0 to 0 at p -> infinity.
    let q = |p: f64| (h2.powf(p) - h1.powf(p)) / (h3.powf(p) - h2.powf(p));
    let (mut lo, mut hi) = (MIN_ORDER, MAX_ORDER);
    if !(ratio < q(lo) && ratio > q(hi)) {
        return Err(NoExtrapolation::NotConverging);
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if q(mid) > ratio {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-12 {
            break;
        }
    }
    Ok(0.5 * (lo + hi))
}

/// How far the extrapolated value moves when each point may lie anywhere within +-`half_width`
/// of its measured value (the run-to-run scatter: half the range over insertion seeds).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LimitBand {
    /// Smallest and largest f_0 over the shifted sets that still extrapolate.
    pub low: f64,
    /// See `low`.
    pub high: f64,
    /// Shifted sets tried (each point of the fit at -half_width and +half_width: 2^n).
    pub tried: usize,
    /// Of those, the sets that gave no extrapolation (oscillating or not converging): when
    /// some do, the scatter alone can undo the fit.
    pub refused: usize,
}

/// [`richardson`] on every corner of the scatter box: each point that enters the fit (the three
/// finest, or both of two) moved by -`half_width` and by +`half_width`. The extrapolation is
/// monotone in each point for a fixed order, and the corners bound the order's own movement
/// well enough for a band (not a confidence interval). `None` if no corner extrapolates.
pub fn limit_band(points: &[(f64, f64)], half_width: f64, assumed_order: f64) -> Option<LimitBand> {
    let mut p = finest_first(points);
    p.truncate(3);
    if p.len() < 2 || !(half_width.is_finite() && half_width >= 0.0) {
        return None;
    }
    let n = p.len();
    let (mut low, mut high, mut refused) = (f64::INFINITY, f64::NEG_INFINITY, 0usize);
    for corner in 0..(1usize << n) {
        let shifted: Vec<(f64, f64)> = p
            .iter()
            .enumerate()
            .map(|(i, &(h, f))| {
                let sign = if corner >> i & 1 == 1 { 1.0 } else { -1.0 };
                (h, f + sign * half_width)
            })
            .collect();
        match richardson(&shifted, assumed_order) {
            Ok(e) => {
                low = low.min(e.limit);
                high = high.max(e.limit);
            }
            Err(_) => refused += 1,
        }
    }
    (refused < 1 << n).then_some(LimitBand {
        low,
        high,
        tried: 1 << n,
        refused,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(f0: f64, c: f64, p: f64, cpd: &[f64]) -> Vec<(f64, f64)> {
        cpd.iter()
            .map(|n| (1.0 / n, f0 + c * (1.0 / n).powf(p)))
            .collect()
    }

    #[test]
    fn three_resolutions_recover_order_and_limit() {
        for p in [0.7, 1.0, 1.5, 2.0, 3.0] {
            let pts = model(1.19, 0.8, p, &[3.0, 4.0, 5.0]);
            let e = richardson(&pts, 1.0).unwrap();
            assert!(e.observed);
            assert!((e.order - p).abs() < 1e-8, "p {p}: {}", e.order);
            assert!((e.limit - 1.19).abs() < 1e-10, "{}", e.limit);
            assert!((e.coefficient - 0.8).abs() < 1e-8);
            // The cell size that meets 5 %: C h^p = 0.05 f0.
            let h = e.cell_size_within(0.05);
            assert!((0.8 * h.powf(p) - 0.05 * 1.19).abs() < 1e-10);
        }
    }

    #[test]
    fn the_three_finest_set_the_order_and_input_order_does_not_matter() {
        let mut pts = model(2.0, -1.0, 2.0, &[6.0, 3.0, 5.0, 4.0]);
        pts.push((1.0 / 2.0, 99.0)); // a coarse outlier outside the three finest
        let e = richardson(&pts, 1.0).unwrap();
        assert!((e.order - 2.0).abs() < 1e-8);
        assert!((e.limit - 2.0).abs() < 1e-10);
    }

    #[test]
    fn two_resolutions_use_the_assumed_order() {
        // Dense quick collapse numbers: 1.343 at 3 cells, 1.198 at 4.
        let pts = [(1.0 / 3.0, 1.343), (0.25, 1.198)];
        let e1 = richardson(&pts, 1.0).unwrap();
        assert!(!e1.observed);
        // f0 = f4 - (f3 - f4) h4 / (h3 - h4) = 1.198 - 0.145 * 3
        assert!((e1.limit - (1.198 - 0.145 * 3.0)).abs() < 1e-12);
        let e2 = richardson(&pts, 2.0).unwrap();
        // h^2: 1/16 and 1/9, f0 = 1.198 - 0.145 (1/16) / (1/9 - 1/16)
        let want = 1.198 - 0.145 * (1.0 / 16.0) / (1.0 / 9.0 - 1.0 / 16.0);
        assert!((e2.limit - want).abs() < 1e-12);
        assert!((e2.error_at(0.25) - (1.198 - want)).abs() < 1e-12);
    }

    #[test]
    fn refusals() {
        assert_eq!(
            richardson(&[(0.25, 1.0)], 1.0),
            Err(NoExtrapolation::TooFewResolutions)
        );
        assert_eq!(
            richardson(&[(0.25, 1.0), (0.25, 1.1)], 1.0),
            Err(NoExtrapolation::TooFewResolutions)
        );
        // Down, then up: oscillating.
        let osc = [(0.2, 1.0), (0.25, 1.1), (1.0 / 3.0, 1.05)];
        assert_eq!(richardson(&osc, 1.0), Err(NoExtrapolation::Oscillating));
        // Differences growing as h falls: diverging.
        let div = [(0.2, 1.0), (0.25, 1.5), (1.0 / 3.0, 1.6)];
        assert_eq!(richardson(&div, 1.0), Err(NoExtrapolation::NotConverging));
    }

    #[test]
    fn the_band_of_two_points_is_the_linear_propagation() {
        // First order from h = 1/3 and 1/4: f0 = 4 f4 - 3 f3, so +-w on each point moves f0 by
        // up to 7 w.
        let pts = [(1.0 / 3.0, 1.343), (0.25, 1.198)];
        let b = limit_band(&pts, 0.015, 1.0).unwrap();
        let f0 = richardson(&pts, 1.0).unwrap().limit;
        assert_eq!((b.tried, b.refused), (4, 0));
        assert!((b.low - (f0 - 7.0 * 0.015)).abs() < 1e-12, "{b:?}");
        assert!((b.high - (f0 + 7.0 * 0.015)).abs() < 1e-12, "{b:?}");
        // No scatter: the band is the value itself.
        let z = limit_band(&pts, 0.0, 1.0).unwrap();
        assert!((z.low - f0).abs() < 1e-12 && (z.high - f0).abs() < 1e-12);
    }

    #[test]
    fn a_scatter_as_large_as_the_differences_undoes_an_observed_order() {
        // f = 1.19 + 0.8 h^1.5 at 3, 4, 5 cells: differences of about 0.03 and 0.04.
        let pts = model(1.19, 0.8, 1.5, &[3.0, 4.0, 5.0]);
        let tight = limit_band(&pts, 1e-4, 1.0).unwrap();
        assert_eq!(tight.refused, 0);
        assert!(tight.low < 1.19 && tight.high > 1.19 && tight.high - tight.low < 0.02);
        let wide = limit_band(&pts, 0.03, 1.0).unwrap();
        assert_eq!(wide.tried, 8);
        assert!(wide.refused > 0, "{wide:?}");
        assert!(limit_band(&pts[..1], 0.01, 1.0).is_none());
    }

    #[test]
    fn converged_results_need_no_refinement() {
        let e = richardson(&[(0.2, 1.2), (0.25, 1.2), (0.3, 1.2)], 1.0).unwrap();
        assert_eq!(e.limit, 1.2);
        assert_eq!(e.cell_size_within(0.05), f64::INFINITY);
    }
}
