//! The contact law: simplified Hertz-Mindlin with tangential history, as LIGGGHTS
//! `model hertz tangential history` (docs/validation.md, "Simplified Hertz-Mindlin, tangential spring and Coulomb limit"; Di Renzo & Di Maio 2004).
//!
//! For an overlap `delta > 0` between two bodies with effective radius R*, effective mass m*,
//! effective Young's modulus E* and shear modulus G*:
//!
//! - S_n = 2 E* sqrt(R* delta), S_t = 8 G* sqrt(R* delta)
//! - k_n = 4/3 E* sqrt(R* delta), so that the elastic normal force is the Hertz force
//!   k_n delta = 4/3 E* sqrt(R*) delta^(3/2); k_t = S_t
//! - beta = ln e / sqrt(ln^2 e + pi^2), gamma_{n,t} = -2 sqrt(5/6) beta sqrt(S_{n,t} m*)
//! - normal force F_n = k_n delta + gamma_n u_n (u_n the approach speed)
//! - tangential: the spring xi is projected onto the current tangent plane, incremented by
//!   u_t dt, F_t = -k_t xi - gamma_t u_t; if |F_t| > mu |F_n| it is rescaled to mu |F_n| and xi
//!   is set so that -k_t xi equals the rescaled force (docs/validation.md).
//!
//! **Clamping choice.** The normal force is *not* clamped at zero (LIGGGHTS' default,
//! `limitForce off`): near the end of a damped contact the viscous term can make F_n slightly
//! attractive, and the contact ends when the overlap returns to zero. With this choice the
//! realised restitution coefficient equals the input `e` (docs/validation.md, "Restitution", checked in
//! tests/suite/dem_contact.rs). The Coulomb limit uses |F_n|.

use nalgebra::Vector3;

use super::Material;

/// 2 sqrt(5/6), the damping prefactor of Tsuji et al. (1992) as used by LIGGGHTS.
pub const DAMPING_PREFACTOR: f64 = 1.825_741_858_350_553_8; // 2 * sqrt(5/6)

/// Effective contact coefficients of a pair of materials.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairCoeffs {
    /// E* = 1 / ((1 - nu_i^2)/E_i + (1 - nu_j^2)/E_j) (Pa).
    pub e_star_pa: f64,
    /// G* = 1 / (2 (2 - nu_i)(1 + nu_i)/E_i + 2 (2 - nu_j)(1 + nu_j)/E_j) (Pa).
    pub g_star_pa: f64,
    /// -2 sqrt(5/6) beta, with beta = ln e / sqrt(ln^2 e + pi^2) (>= 0).
    pub damping: f64,
    /// Coulomb friction coefficient, the smaller of the two materials'.
    pub mu: f64,
    /// 4/3 E*: k_n = this x sqrt(R* delta) (Pa).
    pub kn_per_sq: f64,
    /// 2 E*: S_n = this x sqrt(R* delta) (Pa).
    pub sn_per_sq: f64,
    /// 8 G*: S_t = k_t = this x sqrt(R* delta) (Pa).
    pub st_per_sq: f64,
    /// sqrt(S_t / S_n) = sqrt(4 G* / E*): gamma_t = gamma_n x this, which saves a square root
    /// per contact (gamma_{n,t} = damping sqrt(S_{n,t} m*)).
    pub gt_over_gn: f64,
}

impl PairCoeffs {
    /// Coefficients of materials `a` and `b`. A material with infinite Young's modulus is rigid
    /// (its compliance is zero). Restitution of an unlike pair: the arithmetic mean of the two.
    pub fn new(a: &Material, b: &Material) -> Self {
        let compliance =
            |m: &Material| (1.0 - m.poisson_ratio * m.poisson_ratio) / m.youngs_modulus_pa;
        let shear_compliance = |m: &Material| {
            2.0 * (2.0 - m.poisson_ratio) * (1.0 + m.poisson_ratio) / m.youngs_modulus_pa
        };
        let e = 0.5 * (a.restitution + b.restitution);
        let beta = if e >= 1.0 {
            0.0
        } else {
            let ln_e = e.ln();
            ln_e / (ln_e * ln_e + std::f64::consts::PI * std::f64::consts::PI).sqrt()
        };
        let e_star_pa = 1.0 / (compliance(a) + compliance(b));
        let g_star_pa = 1.0 / (shear_compliance(a) + shear_compliance(b));
        Self {
            e_star_pa,
            g_star_pa,
            damping: -DAMPING_PREFACTOR * beta,
            mu: a.friction.min(b.friction),
            kn_per_sq: (4.0 / 3.0) * e_star_pa,
            sn_per_sq: 2.0 * e_star_pa,
            st_per_sq: 8.0 * g_star_pa,
            // Two rigid materials (E* = G* = inf) never touch in practice; keep it finite.
            gt_over_gn: if e_star_pa.is_finite() {
                (4.0 * g_star_pa / e_star_pa).sqrt()
            } else {
                1.0
            },
        }
    }
}

/// What one contact evaluation produces.
#[derive(Clone, Copy, Debug)]
pub struct ContactForce {
    /// Force on body i (N).
    pub force: Vector3<f64>,
    /// Torque on body i about its centre (N m).
    pub torque_i: Vector3<f64>,
    /// Torque on body j about its centre (N m); zero for a wall.
    pub torque_j: Vector3<f64>,
}

/// Geometry and kinematics of one contact, as seen from body i.
#[derive(Clone, Copy, Debug)]
pub struct ContactInput {
    /// Unit normal from i towards j (or towards the wall).
    pub normal: Vector3<f64>,
    /// Overlap (m), > 0.
    pub delta_m: f64,
    /// Effective radius R* (m).
    pub r_eff_m: f64,
    /// Effective mass m* (kg).
    pub m_eff_kg: f64,
    /// Distance from i's centre to the contact point (m).
    pub arm_i_m: f64,
    /// Distance from j's centre to the contact point (m); 0 for a wall.
    pub arm_j_m: f64,
    /// Velocity of i's material at the contact point minus j's (m/s).
    pub rel_vel_m_s: Vector3<f64>,
}

/// The force of one contact and n x F_t, from which the torques follow (arm x n x F_t); what
/// the step kernels store per pair (the torques are formed where they are summed, with the same
/// arithmetic as [`hertz_mindlin`], so bitwise the same).
#[derive(Clone, Copy, Debug)]
pub struct ForceAndLever {
    /// Force on body i (N).
    pub force: Vector3<f64>,
    /// n x F_t (N); the torque on a body is this times its arm. Zero for frictionless contacts.
    pub n_cross_ft: Vector3<f64>,
}

/// Evaluates the contact law for one touching contact and advances its tangential spring
/// `spring_m` (in/out) over `dt_s`.
#[inline(always)]
pub fn hertz_mindlin(
    c: &ContactInput,
    k: &PairCoeffs,
    dt_s: f64,
    spring_m: &mut Vector3<f64>,
) -> ContactForce {
    let o = hertz_mindlin_lever(c, k, dt_s, spring_m);
    ContactForce {
        force: o.force,
        torque_i: o.n_cross_ft * c.arm_i_m,
        torque_j: o.n_cross_ft * c.arm_j_m,
    }
}

/// [`hertz_mindlin`] returning n x F_t instead of the two torques (the arms are not read).
#[inline(always)]
pub fn hertz_mindlin_lever(
    c: &ContactInput,
    k: &PairCoeffs,
    dt_s: f64,
    spring_m: &mut Vector3<f64>,
) -> ForceAndLever {
    let n = c.normal;
    let sq = (c.r_eff_m * c.delta_m).sqrt();
    let kn = k.kn_per_sq * sq;
    let sn = k.sn_per_sq * sq;
    let gamma_n = k.damping * (sn * c.m_eff_kg).sqrt();
    let u = c.rel_vel_m_s;
    let un = u.dot(&n); // > 0 when approaching
                        // Repulsive magnitude on i along -n (not clamped at zero, see module docs).
    let fn_mag = kn * c.delta_m + gamma_n * un;
    let mut force = n * (-fn_mag);
    if k.mu > 0.0 {
        let ut = u - n * un;
        let kt = k.st_per_sq * sq;
        // gamma_t = damping sqrt(S_t m*) = gamma_n sqrt(S_t / S_n) (round-off level change).
        let gamma_t = gamma_n * k.gt_over_gn;
        // Turn the spring into the current tangent plane, then integrate the slip.
        let mut xi = *spring_m;
        xi -= n * xi.dot(&n);
        xi += ut * dt_s;
        let mut ft = xi * (-kt) - ut * gamma_t;
        let ft_mag2 = ft.norm_squared();
        let limit = k.mu * fn_mag.abs();
        if ft_mag2 > limit * limit {
            ft *= limit / ft_mag2.sqrt();
            xi = ft * (-1.0 / kt);
        }
        *spring_m = xi;
        force += ft;
        ForceAndLever {
            force,
            n_cross_ft: n.cross(&ft),
        }
    } else {
        *spring_m = Vector3::zeros();
        ForceAndLever {
            force,
            n_cross_ft: Vector3::zeros(),
        }
    }
}

/// Elastic energy stored in a Hertz normal contact, 8/15 E* sqrt(R*) delta^(5/2) (J).
pub fn hertz_energy_j(e_star_pa: f64, r_eff_m: f64, delta_m: f64) -> f64 {
    (8.0 / 15.0) * e_star_pa * r_eff_m.sqrt() * delta_m.powf(2.5)
}
