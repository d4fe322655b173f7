//! The pair contact law over batches of touching pairs, lane-major (structure-of-arrays), so
//! that the compiler vectorises the arithmetic across pairs (SSE2 two lanes; four with AVX2,
//! chosen at run time).
//!
//! The arithmetic is [`super::contact::hertz_mindlin_lever`] written per component, operation
//! for operation in the same order (nalgebra's dot product is (a_x b_x + a_y b_y) + a_z b_z,
//! its cross product a_y b_z - a_z b_y, ...), and the two branches of the law (friction or
//! not, Coulomb sliding or not) become selects of values computed for every lane. Vector
//! instructions round like the scalar ones and Rust never contracts a x b + c into a fused
//! multiply-add, so each lane gives bitwise the scalar result, whatever the instruction set
//! (checked against the scalar law in the tests below).

use super::contact::PairCoeffs;

/// Pairs per batch (a power of two).
pub const LANES: usize = 8;
const _: () = assert!(LANES.is_power_of_two());

/// Inputs of a batch, one array per scalar (lane l = pair l of the batch).
#[derive(Clone, Copy, Debug)]
pub struct BatchIn {
    /// Minimum-image separation x_j - x_i (m).
    pub d: [[f64; LANES]; 3],
    /// Radii of i and j (m).
    pub r_i: [f64; LANES],
    /// Radius of j (m).
    pub r_j: [f64; LANES],
    /// R* (m).
    pub r_eff: [f64; LANES],
    /// m* (kg).
    pub m_eff: [f64; LANES],
    /// v_i - v_j (m/s).
    pub dv: [[f64; LANES]; 3],
    /// omega_i (rad/s).
    pub w_i: [[f64; LANES]; 3],
    /// omega_j (rad/s).
    pub w_j: [[f64; LANES]; 3],
    /// Tangential spring before the step (m).
    pub spring: [[f64; LANES]; 3],
    /// [`PairCoeffs::kn_per_sq`].
    pub kn_per_sq: [f64; LANES],
    /// [`PairCoeffs::sn_per_sq`].
    pub sn_per_sq: [f64; LANES],
    /// [`PairCoeffs::st_per_sq`].
    pub st_per_sq: [f64; LANES],
    /// [`PairCoeffs::damping`].
    pub damping: [f64; LANES],
    /// [`PairCoeffs::mu`].
    pub mu: [f64; LANES],
    /// [`PairCoeffs::gt_over_gn`].
    pub gt_over_gn: [f64; LANES],
}

impl Default for BatchIn {
    /// A harmless touching pair in every lane (unit overlap geometry), for padding lanes.
    fn default() -> Self {
        let one = [1.0; LANES];
        let zero = [0.0; LANES];
        Self {
            d: [one, zero, zero],
            r_i: one,
            r_j: one,
            r_eff: one,
            m_eff: one,
            dv: [zero; 3],
            w_i: [zero; 3],
            w_j: [zero; 3],
            spring: [zero; 3],
            kn_per_sq: one,
            sn_per_sq: one,
            st_per_sq: one,
            damping: zero,
            mu: zero,
            gt_over_gn: one,
        }
    }
}

impl BatchIn {
    /// Writes the coefficients of lane `l`.
    #[inline(always)]
    pub fn set_coeffs(&mut self, l: usize, k: &PairCoeffs) {
        self.kn_per_sq[l] = k.kn_per_sq;
        self.sn_per_sq[l] = k.sn_per_sq;
        self.st_per_sq[l] = k.st_per_sq;
        self.damping[l] = k.damping;
        self.mu[l] = k.mu;
        self.gt_over_gn[l] = k.gt_over_gn;
    }
}

/// Outputs of a batch.
#[derive(Clone, Copy, Debug, Default)]
pub struct BatchOut {
    /// Force on i (N).
    pub force: [[f64; LANES]; 3],
    /// n x F_t (N).
    pub n_cross_ft: [[f64; LANES]; 3],
    /// Arm of i (m).
    pub arm_i: [f64; LANES],
    /// Arm of j (m).
    pub arm_j: [f64; LANES],
    /// Overlap (m).
    pub delta: [f64; LANES],
    /// Tangential spring after the step (m).
    pub spring: [[f64; LANES]; 3],
}

/// Runs [`contact_lanes`] with the widest vector instructions this processor has (`avx2`
/// detected once by the caller and passed in).
#[inline]
pub fn contact_batch(avx2: bool, a: &BatchIn, dt_s: f64, o: &mut BatchOut) {
    // A batch without friction in any lane skips the tangential work: its results are the
    // frictionless lanes' of `contact_lanes` (the normal force, zero n x F_t and spring),
    // computed with the same operations.
    let frictionless = !a.mu.iter().any(|&m| m > 0.0);
    #[cfg(target_arch = "x86_64")]
    {
        if avx2 {
            // SAFETY: the caller detected AVX2 on this processor.
            unsafe {
                if frictionless {
                    contact_lanes_normal_avx2(a, o)
                } else {
                    contact_lanes_avx2(a, dt_s, o)
                }
            };
            return;
        }
    }
    let _ = avx2;
    if frictionless {
        contact_lanes_normal(a, o);
    } else {
        contact_lanes(a, dt_s, o);
    }
}

/// [`contact_lanes_normal`] compiled for AVX2 (no FMA: bitwise the baseline's results).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn contact_lanes_normal_avx2(a: &BatchIn, o: &mut BatchOut) {
    contact_lanes_normal(a, o)
}

/// [`contact_lanes`] for lanes without friction (mu = 0 in every lane): the normal force
/// only, operation for operation as there; n x F_t and the spring are zero.
#[inline(always)]
pub fn contact_lanes_normal(a: &BatchIn, o: &mut BatchOut) {
    for l in 0..LANES {
        let (dx, dy, dz) = (a.d[0][l], a.d[1][l], a.d[2][l]);
        let r = (dx * dx + dy * dy + dz * dz).sqrt();
        let inv = 1.0 / r;
        let (nx, ny, nz) = (dx * inv, dy * inv, dz * inv);
        let (ri, rj) = (a.r_i[l], a.r_j[l]);
        let delta = (ri + rj) - r;
        let arm_i = ri - 0.5 * delta;
        let arm_j = rj - 0.5 * delta;
        let wx = a.w_i[0][l] * arm_i + a.w_j[0][l] * arm_j;
        let wy = a.w_i[1][l] * arm_i + a.w_j[1][l] * arm_j;
        let wz = a.w_i[2][l] * arm_i + a.w_j[2][l] * arm_j;
        let ux = a.dv[0][l] + (wy * nz - wz * ny);
        let uy = a.dv[1][l] + (wz * nx - wx * nz);
        let uz = a.dv[2][l] + (wx * ny - wy * nx);
        let sq = (a.r_eff[l] * delta).sqrt();
        let kn = a.kn_per_sq[l] * sq;
        let sn = a.sn_per_sq[l] * sq;
        let gamma_n = a.damping[l] * (sn * a.m_eff[l]).sqrt();
        let un = ux * nx + uy * ny + uz * nz;
        let fn_mag = kn * delta + gamma_n * un;
        o.force[0][l] = nx * (-fn_mag);
        o.force[1][l] = ny * (-fn_mag);
        o.force[2][l] = nz * (-fn_mag);
        for c in 0..3 {
            o.n_cross_ft[c][l] = 0.0;
            o.spring[c][l] = 0.0;
        }
        o.arm_i[l] = arm_i;
        o.arm_j[l] = arm_j;
        o.delta[l] = delta;
    }
}

/// Tests set this to pick the contact sweep's fill: 0 as detected, 1 hardware gathers,
/// 2 scalar loads.
#[cfg(test)]
static FORCE_FILL: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(0);

/// Whether the AVX2 contact sweep fills its lanes with hardware gathers (`vgatherqpd`) rather
/// than scalar loads. Both give the same bits (the same values reach the same lane-major
/// contact law); which one is faster depends on the processor's gathers. Measured with
/// `lbdem bench dem --threads 1` on the 9,000-grain packing, six alternated rounds each:
/// on a 2-core AMD EPYC (Zen 3), the scalar fill ran the whole step 1.14-1.20 times faster
/// (docs/dem-performance.md, session 6); the touching sweep's position gathers stay faster
/// there (the scalar sweep was 0.71-0.77 times as fast). The hardware gathers were chosen on
/// the Intel (AVX-512) machine of sessions 3-5 by instruction count (744 against 857 per
/// particle-step). So: scalar fill on AMD, hardware gathers elsewhere.
pub fn hw_gather_for_contacts() -> bool {
    #[cfg(test)]
    {
        match FORCE_FILL.load(std::sync::atomic::Ordering::Relaxed) {
            1 => return true,
            2 => return false,
            _ => {}
        }
    }
    !crate::simd::cpu_is_amd()
}

/// Whether the step's loops run the code compiled for AVX2 ([`crate::simd::level`]).
pub fn detect_avx2() -> bool {
    crate::simd::level().avx2()
}

/// [`contact_lanes`] compiled for AVX2 (no FMA: bitwise the baseline's results).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn contact_lanes_avx2(a: &BatchIn, dt_s: f64, o: &mut BatchOut) {
    contact_lanes(a, dt_s, o)
}

/// The contact law of [`super::contact::hertz_mindlin_lever`] for every lane, plus the
/// geometry of the pair step (normal, overlap, arms, relative velocity at the contact).
#[inline(always)]
pub fn contact_lanes(a: &BatchIn, dt_s: f64, o: &mut BatchOut) {
    for l in 0..LANES {
        let (dx, dy, dz) = (a.d[0][l], a.d[1][l], a.d[2][l]);
        let r = (dx * dx + dy * dy + dz * dz).sqrt();
        // n = d (1 / r), delta, arms (mod.rs pass A).
        let inv = 1.0 / r;
        let (nx, ny, nz) = (dx * inv, dy * inv, dz * inv);
        let (ri, rj) = (a.r_i[l], a.r_j[l]);
        let delta = (ri + rj) - r;
        let arm_i = ri - 0.5 * delta;
        let arm_j = rj - 0.5 * delta;
        // u = (v_i - v_j) + (w_i arm_i + w_j arm_j) x n.
        let wx = a.w_i[0][l] * arm_i + a.w_j[0][l] * arm_j;
        let wy = a.w_i[1][l] * arm_i + a.w_j[1][l] * arm_j;
        let wz = a.w_i[2][l] * arm_i + a.w_j[2][l] * arm_j;
        let ux = a.dv[0][l] + (wy * nz - wz * ny);
        let uy = a.dv[1][l] + (wz * nx - wx * nz);
        let uz = a.dv[2][l] + (wx * ny - wy * nx);
        // Normal force.
        let sq = (a.r_eff[l] * delta).sqrt();
        let kn = a.kn_per_sq[l] * sq;
        let sn = a.sn_per_sq[l] * sq;
        let gamma_n = a.damping[l] * (sn * a.m_eff[l]).sqrt();
        let un = ux * nx + uy * ny + uz * nz;
        let fn_mag = kn * delta + gamma_n * un;
        let (fnx, fny, fnz) = (nx * (-fn_mag), ny * (-fn_mag), nz * (-fn_mag));
        // Tangential spring and force.
        let (utx, uty, utz) = (ux - nx * un, uy - ny * un, uz - nz * un);
        let kt = a.st_per_sq[l] * sq;
        let gamma_t = gamma_n * a.gt_over_gn[l];
        let (sx, sy, sz) = (a.spring[0][l], a.spring[1][l], a.spring[2][l]);
        let sn_dot = sx * nx + sy * ny + sz * nz;
        let (sx, sy, sz) = (sx - nx * sn_dot, sy - ny * sn_dot, sz - nz * sn_dot);
        let (sx, sy, sz) = (sx + utx * dt_s, sy + uty * dt_s, sz + utz * dt_s);
        let mkt = -kt;
        let ftx = sx * mkt - utx * gamma_t;
        let fty = sy * mkt - uty * gamma_t;
        let ftz = sz * mkt - utz * gamma_t;
        let ft2 = ftx * ftx + fty * fty + ftz * ftz;
        let limit = a.mu[l] * fn_mag.abs();
        let slide = ft2 > limit * limit;
        let scale = limit / ft2.sqrt();
        let (ftx, fty, ftz) = if slide {
            (ftx * scale, fty * scale, ftz * scale)
        } else {
            (ftx, fty, ftz)
        };
        let back = -1.0 / kt;
        let (sx, sy, sz) = if slide {
            (ftx * back, fty * back, ftz * back)
        } else {
            (sx, sy, sz)
        };
        let fric = a.mu[l] > 0.0;
        let sel = |x: f64, y: f64| if fric { x } else { y };
        o.force[0][l] = sel(fnx + ftx, fnx);
        o.force[1][l] = sel(fny + fty, fny);
        o.force[2][l] = sel(fnz + ftz, fnz);
        o.n_cross_ft[0][l] = sel(ny * ftz - nz * fty, 0.0);
        o.n_cross_ft[1][l] = sel(nz * ftx - nx * ftz, 0.0);
        o.n_cross_ft[2][l] = sel(nx * fty - ny * ftx, 0.0);
        o.spring[0][l] = sel(sx, 0.0);
        o.spring[1][l] = sel(sy, 0.0);
        o.spring[2][l] = sel(sz, 0.0);
        o.arm_i[l] = arm_i;
        o.arm_j[l] = arm_j;
        o.delta[l] = delta;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::contact::{hertz_mindlin_lever, ContactInput};
    use crate::dem::Material;
    use nalgebra::Vector3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A whole trajectory (frictional grains under gravity, a periodic axis, walls, list
    /// rebuilds) is bitwise the same with the AVX2 code and with the baseline code.
    #[test]
    fn avx2_and_baseline_trajectories_are_bitwise_equal() {
        use crate::dem::{Dem, DemDomain, DemParams, Particles};
        // (baseline, fill): the baseline code, and the AVX2 code with either contact fill.
        let run = |(baseline, fill): (bool, u8)| {
            let _forced = crate::simd::testing::force(if baseline {
                crate::simd::Level::Baseline
            } else {
                crate::simd::detected_level()
            });
            FORCE_FILL.store(fill, std::sync::atomic::Ordering::Relaxed);
            let mut rng = ChaCha8Rng::seed_from_u64(9);
            let mut parts = Particles::default();
            let mut id = 0;
            for ix in 0..8 {
                for iy in 0..8 {
                    for iz in 0..4 {
                        let jit = |rng: &mut ChaCha8Rng| rng.random_range(-0.05e-3..0.05e-3);
                        let x = Vector3::new(
                            (ix as f64 + 0.5) * 1.0e-3 + jit(&mut rng),
                            (iy as f64 + 0.5) * 1.0e-3 + jit(&mut rng),
                            (iz as f64 + 0.5) * 1.0e-3 + jit(&mut rng),
                        );
                        parts.push_sphere(id, x, rng.random_range(0.4e-3..0.45e-3), 2500.0, 0);
                        let k = parts.len() - 1;
                        parts.vel[k] = Vector3::new(
                            rng.random_range(-0.3..0.3),
                            rng.random_range(-0.3..0.3),
                            rng.random_range(-0.3..0.3),
                        );
                        id += 1;
                    }
                }
            }
            let domain = DemDomain {
                size_m: [8e-3, 12e-3, 4e-3],
                periodic: [true, false, true],
            };
            let mut dem = Dem::new(domain, parts, vec![]);
            let params = DemParams {
                dt_s: 2e-6,
                gravity_m_s2: Vector3::new(0.0, -300.0, 0.0),
                fluid_density_kg_m3: 0.0,
                materials: vec![Material {
                    density_kg_m3: 2500.0,
                    youngs_modulus_pa: 1e8,
                    poisson_ratio: 0.24,
                    restitution: 0.65,
                    friction: 0.5,
                }],
                skin_m: 0.1e-3,
                max_overlap_fraction: 0.3,
            };
            dem.step(&params, 1500).unwrap();
            FORCE_FILL.store(0, std::sync::atomic::Ordering::Relaxed);
            let springs = dem
                .contacts
                .pairs
                .iter()
                .filter(|c| c.spring_m.norm() > 0.0)
                .count();
            (
                bincode::serde::encode_to_vec(&dem, bincode::config::standard()).unwrap(),
                dem.neighbour_builds(),
                springs,
            )
        };
        let (gathers, builds, springs) = run((false, 1));
        let (loads, _, _) = run((false, 2));
        let (base, _, _) = run((true, 0));
        assert!(
            builds >= 2 && springs >= 50,
            "builds {builds}, springs {springs}"
        );
        assert!(
            gathers == base,
            "AVX2 (hardware gathers) and baseline code differ"
        );
        assert!(loads == base, "AVX2 (scalar fill) and baseline code differ");
    }

    /// The frictionless kernel gives bitwise the frictionless results of the full one (the
    /// batches of `lanes_match_the_scalar_law_bitwise` with mu = 0 in every lane run it too).
    #[test]
    fn frictionless_kernel_matches_the_full_kernel_bitwise() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let m = Material {
            density_kg_m3: 2500.0,
            youngs_modulus_pa: 1e9,
            poisson_ratio: 0.24,
            restitution: 0.65,
            friction: 0.0,
        };
        let k = PairCoeffs::new(&m, &m);
        for _ in 0..200 {
            let mut a = BatchIn::default();
            for l in 0..LANES {
                let (ri, rj) = (
                    rng.random_range(0.3e-3..0.5e-3),
                    rng.random_range(0.3e-3..0.5e-3),
                );
                let r = (ri + rj) * rng.random_range(0.95..0.9999);
                let dir = Vector3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                )
                .normalize();
                for c in 0..3 {
                    a.d[c][l] = dir[c] * r;
                    a.dv[c][l] = rng.random_range(-0.1..0.1);
                    a.w_i[c][l] = rng.random_range(-100.0..100.0);
                    a.w_j[c][l] = rng.random_range(-100.0..100.0);
                    a.spring[c][l] = rng.random_range(-1e-6..1e-6);
                }
                a.r_i[l] = ri;
                a.r_j[l] = rj;
                a.r_eff[l] = ri * rj / (ri + rj);
                a.m_eff[l] = rng.random_range(1e-7..1e-6);
                a.set_coeffs(l, &k);
            }
            let (mut full, mut normal) = (BatchOut::default(), BatchOut::default());
            contact_lanes(&a, 1e-7, &mut full);
            contact_lanes_normal(&a, &mut normal);
            let bits = |o: &BatchOut| {
                let mut v: Vec<u64> = Vec::new();
                for c in 0..3 {
                    v.extend(o.force[c].iter().map(|x| x.to_bits()));
                    v.extend(o.n_cross_ft[c].iter().map(|x| x.to_bits()));
                    v.extend(o.spring[c].iter().map(|x| x.to_bits()));
                }
                v.extend(
                    o.arm_i
                        .iter()
                        .chain(&o.arm_j)
                        .chain(&o.delta)
                        .map(|x| x.to_bits()),
                );
                v
            };
            assert_eq!(bits(&full), bits(&normal));
            assert!(full.force[0].iter().any(|&f| f != 0.0));
        }
    }

    /// Every lane equals the scalar law bit for bit, with and without friction, in stick and
    /// in slip, for both instruction sets.
    #[test]
    fn lanes_match_the_scalar_law_bitwise() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut checked = [0usize; 3]; // frictionless, stick, slip
        for round in 0..400 {
            let mats = [
                Material {
                    density_kg_m3: 2500.0,
                    youngs_modulus_pa: 1e9,
                    poisson_ratio: 0.24,
                    restitution: 0.65,
                    friction: if round % 4 == 0 { 0.0 } else { 0.4 },
                },
                Material {
                    density_kg_m3: 2500.0,
                    youngs_modulus_pa: 5e8,
                    poisson_ratio: 0.3,
                    restitution: 0.9,
                    friction: 0.7,
                },
            ];
            let mut a = BatchIn::default();
            let mut want = Vec::new();
            for l in 0..LANES {
                let k = PairCoeffs::new(&mats[0], &mats[l % 2]);
                let ri = rng.random_range(0.3e-3..0.5e-3);
                let rj = rng.random_range(0.3e-3..0.5e-3);
                let dir = Vector3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                )
                .normalize();
                let d = dir * ((ri + rj) * rng.random_range(0.95..0.9999));
                let v = |rng: &mut ChaCha8Rng, s: f64| {
                    Vector3::new(
                        rng.random_range(-s..s),
                        rng.random_range(-s..s),
                        rng.random_range(-s..s),
                    )
                };
                let (dv, wi, wj) = (v(&mut rng, 0.1), v(&mut rng, 100.0), v(&mut rng, 100.0));
                // Small springs stick, large ones slip.
                let spring = v(&mut rng, if round % 2 == 0 { 1e-9 } else { 1e-5 });
                let (r_eff, m_eff) = (ri * rj / (ri + rj), rng.random_range(1e-7..1e-6));
                for c in 0..3 {
                    a.d[c][l] = d[c];
                    a.dv[c][l] = dv[c];
                    a.w_i[c][l] = wi[c];
                    a.w_j[c][l] = wj[c];
                    a.spring[c][l] = spring[c];
                }
                a.r_i[l] = ri;
                a.r_j[l] = rj;
                a.r_eff[l] = r_eff;
                a.m_eff[l] = m_eff;
                a.set_coeffs(l, &k);
                // The scalar path, exactly as the pair pass wrote it before batching.
                let r = d.norm_squared().sqrt();
                let n = d * (1.0 / r);
                let delta = ri + rj - r;
                let (arm_i, arm_j) = (ri - 0.5 * delta, rj - 0.5 * delta);
                let u = dv + (wi * arm_i + wj * arm_j).cross(&n);
                let input = ContactInput {
                    normal: n,
                    delta_m: delta,
                    r_eff_m: r_eff,
                    m_eff_kg: m_eff,
                    arm_i_m: arm_i,
                    arm_j_m: arm_j,
                    rel_vel_m_s: u,
                };
                let mut s = spring;
                let o = hertz_mindlin_lever(&input, &k, 1e-7, &mut s);
                let slid = k.mu > 0.0 && {
                    let mut s2 = spring;
                    s2 -= n * s2.dot(&n);
                    s2 += (u - n * u.dot(&n)) * 1e-7;
                    (s - s2).norm() > 0.0
                };
                checked[if k.mu == 0.0 {
                    0
                } else if slid {
                    2
                } else {
                    1
                }] += 1;
                want.push((o, s, arm_i, arm_j, delta));
            }
            for avx2 in [false, detect_avx2()] {
                let mut o = BatchOut::default();
                contact_batch(avx2, &a, 1e-7, &mut o);
                for (l, (w, s, arm_i, arm_j, delta)) in want.iter().enumerate() {
                    for c in 0..3 {
                        assert_eq!(o.force[c][l].to_bits(), w.force[c].to_bits(), "force");
                        assert_eq!(
                            o.n_cross_ft[c][l].to_bits(),
                            w.n_cross_ft[c].to_bits(),
                            "n x ft"
                        );
                        assert_eq!(o.spring[c][l].to_bits(), s[c].to_bits(), "spring");
                    }
                    assert_eq!(o.arm_i[l].to_bits(), arm_i.to_bits());
                    assert_eq!(o.arm_j[l].to_bits(), arm_j.to_bits());
                    assert_eq!(o.delta[l].to_bits(), delta.to_bits());
                }
            }
        }
        assert!(
            checked.iter().all(|&c| c > 100),
            "cases covered: {checked:?}"
        );
    }
}
