//! Lattice arithmetic shared by the build and the force sums: floor and ceil to integers and
//! the minimum image, written so that the common case needs no library call (`f64::floor`,
//! `ceil` and `round` are calls into libm on baseline x86-64, and these run per cell or per
//! entry).

/// floor(v) for |v| well inside the i64 range, without the libm call that `f64::floor` is on
/// baseline x86-64 (truncation, then one correction).
#[inline]
pub(super) fn floor_i64(v: f64) -> i64 {
    let t = v as i64;
    t - ((t as f64) > v) as i64
}

/// ceil(v), as [`floor_i64`].
#[inline]
pub(super) fn ceil_i64(v: f64) -> i64 {
    let t = v as i64;
    t + ((t as f64) < v) as i64
}

/// Minimum-image displacement on an axis of length n. Displacements within one period of the
/// box (every one the coupling makes for particles inside it) take one compare and one add;
/// others fall back to rounding (`f64::round` is a library call on baseline x86-64, and this
/// is evaluated per entry in [`Coupling::forces`](super::Coupling::forces)).
#[inline]
pub(super) fn min_image(d: f64, n: f64, periodic: bool) -> f64 {
    if !periodic {
        return d;
    }
    let half = 0.5 * n;
    if (-half..=half).contains(&d) {
        return d;
    }
    let r = if d > half { d - n } else { d + n };
    if (-half..=half).contains(&r) {
        r
    } else {
        d - n * (d / n).round()
    }
}

/// Distance from 0 to the interval [d - 1/2, d + 1/2].
#[inline]
pub(super) fn interval_distance(d: f64) -> f64 {
    (d.abs() - 0.5).max(0.0)
}
