//! A small gravitational deposition: frictionless grains pack denser than frictional ones
//! (the paper's dense, mu = 0, and loose, mu = 1, columns: 0.621 and 0.565).
//!
//! Reduced for a test: 700 grains of d = 0.8 mm in a 6.4 x 6.4 mm box periodic in x and z,
//! inserted at a solid fraction of 0.36 (low drop height, as in a gentle pouring), a softer Young's modulus (1e7 Pa instead of 1e9, overlaps stay below 0.1 % of d, a 10 times
//! larger step) and a fixed settling time.

use lbdem::dem::{solid_fraction_in_box, Dem, DemDomain, DemParams, Material};
use lbdem::scene::insert::{insert_random, Diameter, InsertSpec};
use nalgebra::Vector3;

/// Packing fraction from the centres inside y in [y0, y1] (whole periodic cross-section).
fn packing_fraction(dem: &Dem, y0: f64, y1: f64) -> f64 {
    let l = dem.domain.size_m;
    solid_fraction_in_box(
        &dem.particles,
        Vector3::new(0.0, y0, 0.0),
        Vector3::new(l[0], y1, l[2]),
    )
}

fn deposit(friction: f64) -> (f64, f64, f64, f64) {
    let d = 0.8e-3;
    let domain = DemDomain {
        size_m: [8.0 * d, 40.0 * d, 8.0 * d],
        periodic: [true, false, true],
    };
    let spec = InsertSpec {
        count: 700,
        diameter: Diameter::Mono(d),
        region_min_m: Vector3::zeros(),
        region_max_m: Vector3::new(8.0 * d, 16.0 * d, 8.0 * d),
        density_kg_m3: 2500.0,
        material: 0,
        seed: 1,
        first_id: 0,
        max_attempts_per_grain: 100_000,
    };
    let parts = insert_random(&spec, &domain, &[]).unwrap();
    let mut dem = Dem::new(domain, parts, vec![]);
    let mat = Material {
        density_kg_m3: 2500.0,
        youngs_modulus_pa: 1e7,
        poisson_ratio: 0.24,
        restitution: 0.65,
        friction,
    };
    let dt = 0.2 * lbdem::dem::critical_time_step_s(&dem.particles, std::slice::from_ref(&mat));
    let p = DemParams {
        dt_s: dt,
        gravity_m_s2: Vector3::new(0.0, -9.81, 0.0),
        fluid_density_kg_m3: 0.0,
        materials: vec![mat],
        skin_m: 0.1 * d,
        max_overlap_fraction: 0.2,
        lubrication: None,
    };
    let steps = (0.3 / dt) as usize;
    dem.step(&p, steps).unwrap();
    let top = dem.particles.pos.iter().map(|x| x.y).fold(0.0, f64::max);
    // Away from the floor (2 d) and from the free surface (2 d).
    let phi = packing_fraction(&dem, 2.0 * d, top - 2.0 * d);
    (
        phi,
        dem.kinetic_energy_j(),
        dem.coordination_number(),
        top / d,
    )
}

#[test]
fn frictionless_deposit_is_denser_than_frictional() {
    let (dense, ke_d, z_d, h_d) = deposit(0.0);
    let (loose, ke_l, z_l, h_l) = deposit(1.0);
    eprintln!("mu = 0: phi = {dense:.4}, Z = {z_d:.2}, top {h_d:.1} d, KE {ke_d:.2e} J");
    eprintln!("mu = 1: phi = {loose:.4}, Z = {z_l:.2}, top {h_l:.1} d, KE {ke_l:.2e} J");
    // Settled: mean grain speed below ~5 mm/s (impact speeds are ~0.3 m/s).
    assert!(ke_d < 1e-8 && ke_l < 1e-8, "settled");
    assert!(dense >= 0.60, "dense {dense}");
    assert!(loose <= 0.59, "loose {loose}");
    assert!(dense - loose >= 0.03, "dense {dense} loose {loose}");
}
