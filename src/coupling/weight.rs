//! The weight B of a covered cell (Noble & Torczynski 1998, eq. 2.10, or B = eps) and the rule
//! for a cell that several particles cover.
//!
//! Each particle covering a cell gets its own entry with its own B and u_s (docs/design.md,
//! "Coupling"). When the B of a cell's entries sum to more than 1 (overlapping particles, or
//! the cell decomposition of two touching spheres both reaching a cell), they are scaled down
//! proportionally so that the sum is exactly 1; the split between the particles then follows
//! their own solid fractions.

use super::BWeight;

/// Weight B of a cell with solid fraction `eps` (clamped to [0, 1]), eq. 2.10 or B = eps.
#[inline]
pub fn b_weight(eps: f64, tau: f64, weight: BWeight) -> f64 {
    let eps = eps.clamp(0.0, 1.0);
    match weight {
        // eps = 1 gives t / t = 1 exactly; skipping the division changes no bit.
        BWeight::NobleTorczynski if eps == 1.0 => 1.0,
        BWeight::NobleTorczynski => {
            let t = tau - 0.5;
            eps * t / ((1.0 - eps) + t)
        }
        BWeight::Epsilon => eps,
    }
}

/// Scale the B of one cell's entries (`b`, in entry order) down proportionally when their sum
/// exceeds 1. The sum runs in entry order, so the result depends on nothing but the entries.
#[inline]
pub(super) fn cap_b_sum(b: &mut [f64]) {
    let mut bsum = 0.0;
    for &v in b.iter() {
        bsum += v;
    }
    if bsum > 1.0 {
        let s = 1.0 / bsum;
        for v in b.iter_mut() {
            *v *= s;
        }
    }
}
