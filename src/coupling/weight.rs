//! The weight B of a covered cell (Noble & Torczynski 1998, eq. 2.10, or B = eps) and how a
//! cell that several particles cover shares it.
//!
//! Each particle covering a cell gets its own entry with its own u_s (docs/design.md,
//! "Coupling"). The weight is a property of the cell: eq. 2.10 takes the cell's total solid
//! fraction, eps_c = min(sum_p eps_p, 1), and the cell's B(eps_c) is shared among its entries
//! in proportion to their solid fractions, B_p = B(eps_c) eps_p / sum_p eps_p (the paper's
//! eqs. 2.9 and 2.12-2.13 with B_n = sum_p B_p). A cell covered by one particle keeps
//! B_p = B(eps_p). Applying eq. 2.10 to each share and summing instead would make a shared
//! throat cell far too permeable, because B(eps) is convex at small tau: two shares of 0.45
//! at tau = 0.51875 sum to B = 0.030 against B(0.9) = 0.142.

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

/// Turn the solid fractions of one shared cell's entries (`b`, in entry order, holding eps_p on
/// entry) into their weights B_p = B(min(sum eps, 1)) eps_p / sum eps. The sum runs in entry
/// order, so the result depends on nothing but the entries.
#[inline]
pub(super) fn share_cell_weight(b: &mut [f64], tau: f64, weight: BWeight) {
    let mut eps_sum = 0.0;
    for &v in b.iter() {
        eps_sum += v;
    }
    if eps_sum <= 0.0 {
        return;
    }
    let s = b_weight(eps_sum, tau, weight) / eps_sum;
    for v in b.iter_mut() {
        *v *= s;
    }
}

/// A shared cell's entries (`b` holding their solid fractions on entry, `us` their solid
/// velocities) weighted by [`share_cell_weight`], and the cell's sums B_n = sum B_e and
/// V = sum B_e u_e in entry order from 0, as `PartialSolid::sum_cells` forms them.
#[inline]
pub(super) fn weigh_shared_cell(
    b: &mut [f64],
    us: &[[f64; 3]],
    tau: f64,
    weight: BWeight,
) -> (f64, [f64; 3]) {
    share_cell_weight(b, tau, weight);
    let (mut bt, mut v) = (0.0f64, [0.0f64; 3]);
    for (&be, u) in b.iter().zip(us) {
        bt += be;
        for a in 0..3 {
            v[a] += be * u[a];
        }
    }
    (bt, v)
}

/// A cell of one entry: its weight B(eps) (eq. 2.10) and the cell's sums B_n = B and V = B u,
/// from 0 as `PartialSolid::sum_cells` forms them (so that a -0 product sums to +0 there and
/// here).
#[inline]
pub(super) fn weigh_single_cell(
    eps: f64,
    u: [f64; 3],
    tau: f64,
    weight: BWeight,
) -> (f64, [f64; 3]) {
    let b = b_weight(eps, tau, weight);
    (b, [0.0 + b * u[0], 0.0 + b * u[1], 0.0 + b * u[2]])
}

#[cfg(test)]
mod tests {
    use super::*;

    const TAU: f64 = 0.51875;

    #[test]
    fn a_shared_cell_takes_the_weight_of_its_total_solid_fraction() {
        // Two grains covering a throat cell 0.45 each: B(0.9) = 0.9 t / (0.1 + t), t = 0.01875.
        let mut b = [0.45, 0.45];
        share_cell_weight(&mut b, TAU, BWeight::NobleTorczynski);
        let t = TAU - 0.5;
        let expect = 0.9 * t / (0.1 + t);
        assert!((b[0] + b[1] - expect).abs() < 1e-15, "{b:?}");
        assert!((expect - 0.142).abs() < 5e-4, "B(0.9) = {expect}");
        assert_eq!(b[0], b[1]);
        // The per-share sum it replaces: 2 B(0.45) = 0.030.
        let old = 2.0 * b_weight(0.45, TAU, BWeight::NobleTorczynski);
        assert!((old - 0.030).abs() < 5e-4, "{old}");
    }

    #[test]
    fn the_shares_follow_the_solid_fractions_and_the_total_caps_at_one() {
        let mut b = [0.2, 0.6];
        share_cell_weight(&mut b, TAU, BWeight::NobleTorczynski);
        assert!((b[1] / b[0] - 3.0).abs() < 1e-12);
        let mut full = [0.7, 0.5];
        share_cell_weight(&mut full, TAU, BWeight::NobleTorczynski);
        assert!((full[0] + full[1] - 1.0).abs() < 1e-15, "{full:?}");
        assert!((full[0] / full[1] - 1.4).abs() < 1e-12);
        let mut eps = [0.3, 0.4];
        share_cell_weight(&mut eps, TAU, BWeight::Epsilon);
        assert!((eps[0] - 0.3).abs() < 1e-15 && (eps[1] - 0.4).abs() < 1e-15);
    }
}
