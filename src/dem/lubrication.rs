//! Sub-grid normal lubrication between spheres and between a sphere and a wall
//! (docs/design.md, "Lubrication"; Ladd & Verberg 2001, Nguyen & Ladd 2002, Rettinger & Rüde
//! 2022).
//!
//! A lattice of a few cells per diameter resolves the squeeze flow between two surfaces only
//! down to a gap of about one lattice spacing; below it the resolved force levels off while the
//! true force grows as 1/h. The missing part is added here as the leading Reynolds term with
//! the resolved part at the cutoff subtracted:
//!
//! F = -6 pi mu a^2 (1/h - 1/h_c) u_n n,   for h < h_c, zero otherwise,
//!
//! with a = a_1 a_2 / (a_1 + a_2) the reduced radius (a wall is a sphere of infinite radius, so
//! a is the sphere's radius there), h the surface gap held at h_min (roughness) for
//! 0 <= h < h_min, u_n the approach speed along the normal n from i towards j. The force acts on
//! the relative normal velocity only and is equal and opposite on the two bodies. Once the
//! surfaces overlap (h < 0) the asperities are in solid contact and the contact law alone acts
//! (Costa et al. 2015, Phys. Rev. E 92, 053012): otherwise the film force at h_min, far larger
//! than any contact damping, would be applied over the whole contact time and damp every
//! rebound whatever the impact speed.
//!
//! **Stiffness.** The damping coefficient c = 6 pi mu a^2 (1/h - 1/h_c) reaches
//! 6 pi mu a^2 / h_min, which an explicit step would overshoot once c dt / m* > 2. The force is
//! therefore the one of the pair-wise backward-Euler update: for an isolated pair,
//! m* du_n/dt = -c u_n integrated implicitly gives u_n' = u_n / (1 + c dt / m*), that is the
//! explicit force with c replaced by c / (1 + c dt / m*). The approach speed then decays and
//! never changes sign within a step, whatever the time step (tests in this module); where c dt
//! / m* is small it is the explicit force. A fixed particle (or a wall) has no inverse mass.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// The normal lubrication model's parameters (SI).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Lubrication {
    /// Dynamic viscosity of the fluid (Pa s).
    pub viscosity_pa_s: f64,
    /// Gap h_c (m) below which the unresolved part is added (of the order of the lattice spacing).
    pub cutoff_m: f64,
    /// Smallest gap h_min (m), the surface roughness: smaller gaps (and overlaps) count as this.
    pub min_gap_m: f64,
}

impl Lubrication {
    /// Whether the parameters are usable: positive finite viscosity, 0 < h_min < h_c.
    pub fn is_valid(&self) -> bool {
        self.viscosity_pa_s > 0.0
            && self.viscosity_pa_s.is_finite()
            && self.min_gap_m > 0.0
            && self.cutoff_m.is_finite()
            && self.min_gap_m < self.cutoff_m
    }

    /// Damping coefficient c = 6 pi mu a^2 (1/h - 1/h_c) (N s/m) of a gap `gap_m` between
    /// surfaces of reduced radius `reduced_radius_m`; zero at and beyond the cutoff and in
    /// contact (negative gap). The leading
    /// term of the squeeze force between two spheres (Jeffrey & Onishi 1984; Kim & Karrila
    /// 1991, eq. 9.5 for a sphere and a plane) minus its value at h_c.
    #[inline(always)]
    pub fn coefficient(&self, reduced_radius_m: f64, gap_m: f64) -> f64 {
        if !(0.0..self.cutoff_m).contains(&gap_m) {
            return 0.0;
        }
        let h = gap_m.max(self.min_gap_m);
        6.0 * std::f64::consts::PI
            * self.viscosity_pa_s
            * reduced_radius_m
            * reduced_radius_m
            * (1.0 / h - 1.0 / self.cutoff_m)
    }

    /// The force on body i (N) for a gap `gap_m`, unit normal `normal` from i towards j, approach
    /// speed `approach_m_s` = (v_i - v_j) . n, over a step `dt_s` whose pair has inverse masses
    /// summing to `inv_mass_sum` (1/m_i + 1/m_j, a fixed body or a wall adding 0): the implicit
    /// form -c / (1 + c dt (1/m_i + 1/m_j)) u_n n (module docs).
    #[inline(always)]
    pub fn force(
        &self,
        reduced_radius_m: f64,
        gap_m: f64,
        normal: Vector3<f64>,
        approach_m_s: f64,
        inv_mass_sum: f64,
        dt_s: f64,
    ) -> Vector3<f64> {
        let c = self.coefficient(reduced_radius_m, gap_m);
        let c_eff = c / (1.0 + c * dt_s * inv_mass_sum);
        normal * (-c_eff * approach_m_s)
    }
}

/// Brenner's (1961) exact drag correction lambda for a sphere of radius a moving normal to a
/// plane wall in Stokes flow, with its centre at `a + gap` from the wall: F = 6 pi mu a U
/// lambda. The series (Brenner 1961, eq. 2.19), with cosh alpha = (a + gap) / a:
///
/// lambda = 4/3 sinh alpha sum_{n >= 1} n (n + 1) / ((2n - 1)(2n + 3))
///          [ (2 sinh (2n + 1) alpha + (2n + 1) sinh 2 alpha)
///            / (4 sinh^2 (n + 1/2) alpha - (2n + 1)^2 sinh^2 alpha) - 1 ].
///
/// Summed until the terms no longer change the sum (they decay as exp(-(2n + 1) alpha), so
/// about 20 / alpha terms; alpha ~ sqrt(2 gap / a) at small gaps). Returns infinity at gap 0.
pub fn brenner_lambda(gap_over_radius: f64) -> f64 {
    if gap_over_radius <= 0.0 {
        return f64::INFINITY;
    }
    let alpha = (1.0 + gap_over_radius).acosh();
    let s = alpha.sinh();
    let s2 = (2.0 * alpha).sinh();
    let mut sum = 0.0f64;
    let mut n = 1.0f64;
    loop {
        let m = 2.0 * n + 1.0;
        let x = m * alpha;
        // ratio - 1 with 4 sinh^2(x/2) = 2 (cosh x - 1) written so that the large exponentials
        // cancel analytically: numerator 2 - 2 e^-x + m sinh 2a + m^2 sinh^2 a.
        let num = 2.0 - 2.0 * (-x).exp() + m * s2 + m * m * s * s;
        let den = 2.0 * (x.cosh() - 1.0) - m * m * s * s;
        let term = n * (n + 1.0) / ((2.0 * n - 1.0) * (2.0 * n + 3.0)) * num / den;
        sum += term;
        if !den.is_finite() || term.abs() <= 1e-16 * sum.abs() || n > 1e6 {
            break;
        }
        n += 1.0;
    }
    4.0 / 3.0 * s * sum
}

/// The leading squeeze force between two spheres of radii `a1_m`, `a2_m` approaching at
/// relative speed `speed_m_s` across a gap `gap_m` (N): 6 pi mu (a1 a2 / (a1 + a2))^2 V / h
/// (Jeffrey & Onishi 1984, the h^-1 term of X^A; for equal spheres of radius a,
/// 3 pi mu a^2 V / (2 h)).
pub fn squeeze_force_spheres(
    viscosity_pa_s: f64,
    a1_m: f64,
    a2_m: f64,
    gap_m: f64,
    speed_m_s: f64,
) -> f64 {
    let a = a1_m * a2_m / (a1_m + a2_m);
    6.0 * std::f64::consts::PI * viscosity_pa_s * a * a * speed_m_s / gap_m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn brenner_series_matches_his_table() {
        // Brenner (1961), table 1: (alpha, lambda), quoted to 5 digits (the alpha = 3 entry
        // differs by 2.3e-4 from the series summed here).
        for (alpha, lam) in [
            (0.5f64, 9.2518),
            (1.0, 3.0361),
            (1.5, 1.8375),
            (2.0, 1.4129),
            (2.5, 1.2220),
            (3.0, 1.1255),
        ] {
            let l = brenner_lambda(alpha.cosh() - 1.0);
            assert!((l / lam - 1.0).abs() < 5e-4, "alpha {alpha}: {l} vs {lam}");
        }
    }

    #[test]
    fn brenner_series_approaches_the_lubrication_limit() {
        // lambda = a/h + (1/5) ln(a/h) + 0.971 + O(h) (Cox & Brenner 1967).
        for g in [1e-2, 3e-3, 1e-3] {
            let l = brenner_lambda(g);
            let asym = 1.0 / g + 0.2 * (1.0 / g).ln() + 0.971;
            assert!((l / asym - 1.0).abs() < 3.0 * g, "gap {g}: {l} vs {asym}");
        }
        // Far away, lambda -> 1 + 9/8 a/(a + gap) (Lorentz, method of reflections).
        let g = 30.0;
        assert!((brenner_lambda(g) - (1.0 + 9.0 / 8.0 / (1.0 + g))).abs() < 2e-3);
    }

    fn model() -> Lubrication {
        Lubrication {
            viscosity_pa_s: 1e-3,
            cutoff_m: 1e-4,
            min_gap_m: 1e-6,
        }
    }

    #[test]
    fn coefficient_vanishes_at_the_cutoff_and_in_contact_and_saturates_at_the_roughness() {
        let l = model();
        assert_eq!(l.coefficient(1e-3, 1e-4), 0.0);
        assert_eq!(l.coefficient(1e-3, 2e-4), 0.0);
        assert!(l.coefficient(1e-3, 0.99e-4) > 0.0);
        assert_eq!(l.coefficient(1e-3, 1e-6), l.coefficient(1e-3, 1e-7));
        assert_eq!(l.coefficient(1e-3, 1e-6), l.coefficient(1e-3, 0.0));
        assert_eq!(l.coefficient(1e-3, -1e-9), 0.0);
        let c = l.coefficient(1e-3, 1e-5);
        let expect = 6.0 * std::f64::consts::PI * 1e-3 * 1e-6 * (1e5 - 1e4);
        assert!((c / expect - 1.0).abs() < 1e-12);
    }

    #[test]
    fn implicit_force_never_reverses_the_approach() {
        // A pair at the roughness gap, with time steps far beyond the explicit limit: one step
        // of m du/dt = F leaves the approach speed positive and equal to u / (1 + c dt / m*).
        let l = model();
        let (a, m) = (1e-3, 1e-6);
        let c = l.coefficient(a, 0.0);
        for dt in [1e-9, 1e-6, 1e-3, 1.0] {
            let u = 0.1;
            let f = l.force(a, 0.0, Vector3::x(), u, 1.0 / m, dt);
            let u_new = u + f.x * dt / m;
            assert!(u_new > 0.0 && u_new <= u, "dt {dt}: {u_new}");
            assert!((u_new / (u / (1.0 + c * dt / m)) - 1.0).abs() < 1e-9);
        }
        // Fixed against a wall: the raw coefficient.
        let f = l.force(a, 1e-5, Vector3::x(), 1.0, 0.0, 1.0);
        assert!((-f.x / l.coefficient(a, 1e-5) - 1.0).abs() < 1e-15);
    }
}
