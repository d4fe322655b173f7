//! Whole-particle dynamics: energy conservation of an elastic frictionless gas, and a sphere
//! rolling or sliding down an inclined wall (the classical rigid-body results).

use lbdem::dem::{Dem, DemDomain, DemParams, Material, Particles, Wall};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn elastic_frictionless_gas_conserves_energy() {
    // 12 grains (d = 1 mm, E = 1e7) at about 1 m/s in a closed 5 mm box, e = 1, mu = 0:
    // no dissipation, so kinetic plus Hertz elastic energy is conserved; symplectic Euler
    // keeps the drift bounded. dt = 0.01 of the Rayleigh time (~100 steps per contact).
    let mat = Material {
        density_kg_m3: 2500.0,
        youngs_modulus_pa: 1e7,
        poisson_ratio: 0.3,
        restitution: 1.0,
        friction: 0.0,
    };
    let domain = DemDomain {
        size_m: [5e-3; 3],
        periodic: [false; 3],
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut parts = Particles::default();
    let r = 0.5e-3;
    // Grains on a 3x2x2 grid with spacing 1.6 mm, random velocities.
    let mut id = 0;
    for i in 0..3 {
        for j in 0..2 {
            for k in 0..2 {
                let x = Vector3::new(
                    0.9e-3 + 1.6e-3 * i as f64,
                    1.2e-3 + 2.2e-3 * j as f64,
                    1.2e-3 + 2.2e-3 * k as f64,
                );
                parts.push_sphere(id, x, r, mat.density_kg_m3, 0);
                parts.vel[id as usize] = Vector3::new(
                    rng.random::<f64>() - 0.5,
                    rng.random::<f64>() - 0.5,
                    rng.random::<f64>() - 0.5,
                ) * 2.0;
                id += 1;
            }
        }
    }
    let mut dem = Dem::new(domain, parts, vec![]);
    let dt_r = lbdem::dem::critical_time_step_s(&dem.particles, std::slice::from_ref(&mat));
    let p = DemParams {
        dt_s: 0.01 * dt_r,
        gravity_m_s2: Vector3::zeros(),
        fluid_density_kg_m3: 0.0,
        materials: vec![mat],
        skin_m: 0.2e-3,
        max_overlap_fraction: 0.2,
        lubrication: None,
    };
    let e0 = dem.kinetic_energy_j() + dem.normal_elastic_energy_j(&p);
    let mut chunks_in_contact = 0;
    let mut worst: f64 = 0.0;
    for _ in 0..1000 {
        dem.step(&p, 100).unwrap();
        let in_contact = !dem.contacts.pairs.is_empty();
        chunks_in_contact += in_contact as usize;
        let e = dem.kinetic_energy_j() + dem.normal_elastic_energy_j(&p);
        worst = worst.max(((e - e0) / e0).abs());
    }
    let e1 = dem.kinetic_energy_j() + dem.normal_elastic_energy_j(&p);
    let drift = (e1 - e0) / e0;
    eprintln!("energy drift over 1e5 steps: {drift:.3e} (largest excursion {worst:.3e}); {chunks_in_contact} of 1000 samples with a pair contact; {} list builds", dem.neighbour_builds());
    assert!(chunks_in_contact >= 5, "the gas must collide");
    assert!(drift.abs() < 1e-4, "drift {drift:e}");
}

struct Incline {
    accel: f64,
    spin_rate: f64,
    slip: f64,
}

/// A sphere released at rest on a plane inclined by `theta` (gravity along -y); returns the
/// least-squares downhill acceleration, the spin rate and the final slip speed |v - omega R|.
fn incline(theta: f64, mu: f64) -> Incline {
    let (r, rho, e_pa, nu, g) = (1e-3, 2500.0, 1e8, 0.3, 9.81);
    let grain = Material {
        density_kg_m3: rho,
        youngs_modulus_pa: e_pa,
        poisson_ratio: nu,
        restitution: 0.5,
        friction: mu,
    };
    let plane = Material {
        youngs_modulus_pa: f64::INFINITY,
        ..grain.clone()
    };
    let normal = Vector3::new(-theta.sin(), theta.cos(), 0.0);
    let point = Vector3::new(0.5, 0.5, 0.5);
    let wall = Wall {
        name: "incline".into(),
        point,
        normal,
        velocity: Vector3::zeros(),
        active: true,
        material: 1,
    };
    let mass = 4.0 / 3.0 * std::f64::consts::PI * r * r * r * rho;
    // Static overlap: m g cos(theta) = 4/3 E* sqrt(R) delta^(3/2).
    let e_star = e_pa / (1.0 - nu * nu);
    let delta = (mass * g * theta.cos() / (4.0 / 3.0 * e_star * r.sqrt())).powf(2.0 / 3.0);
    let mut parts = Particles::default();
    parts.push_sphere(0, point + normal * (r - delta), r, rho, 0);
    let mut dem = Dem::new(
        DemDomain {
            size_m: [1.0; 3],
            periodic: [false; 3],
        },
        parts,
        vec![wall],
    );
    let dt = 0.1 * lbdem::dem::critical_time_step_s(&dem.particles, std::slice::from_ref(&grain));
    let p = DemParams {
        dt_s: dt,
        gravity_m_s2: Vector3::new(0.0, -g, 0.0),
        fluid_density_kg_m3: 0.0,
        materials: vec![grain, plane],
        skin_m: 0.1e-3,
        max_overlap_fraction: 0.1,
        lubrication: None,
    };
    let downhill = -Vector3::new(theta.cos(), theta.sin(), 0.0);
    let spin_axis = Vector3::new(0.0, 0.0, 1.0); // rolling downhill (-x) spins about +z
    dem.step(&p, 1000).unwrap(); // let the contact settle
    let (mut st, mut sv, mut sw, mut stt, mut stv, mut stw, mut n) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for k in 0..400 {
        dem.step(&p, 50).unwrap();
        let t = k as f64 * 50.0 * dt;
        let v = dem.particles.vel[0].dot(&downhill);
        let w = dem.particles.omega[0].dot(&spin_axis);
        st += t;
        sv += v;
        sw += w;
        stt += t * t;
        stv += t * v;
        stw += t * w;
        n += 1.0;
    }
    let den = n * stt - st * st;
    let v = dem.particles.vel[0].dot(&downhill);
    let w = dem.particles.omega[0].dot(&spin_axis);
    assert!(
        dem.contacts.wall_spring.iter().any(|s| s.norm() > 0.0),
        "the contact must carry a spring"
    );
    Incline {
        accel: (n * stv - st * sv) / den,
        spin_rate: (n * stw - st * sw) / den,
        slip: (v - w * r).abs() / v,
    }
}

#[test]
fn sphere_rolls_without_slip_below_the_friction_limit() {
    // tan(20 deg) = 0.36 < 3.5 mu = 1.75: rolls, a = 5/7 g sin(theta).
    let theta = 20f64.to_radians();
    let res = incline(theta, 0.5);
    let want = 5.0 / 7.0 * 9.81 * theta.sin();
    eprintln!(
        "rolling: a = {:.6} m/s^2, analytic {want:.6}, rel err {:.2e}, slip {:.2e}",
        res.accel,
        (res.accel - want) / want,
        res.slip
    );
    assert!(((res.accel - want) / want).abs() < 0.01);
    assert!(res.slip < 0.01, "rolling without slip: {}", res.slip);
}

#[test]
fn sphere_slides_above_the_friction_limit() {
    // tan(30 deg) = 0.577 > 3.5 mu = 0.35: slides, a = g (sin - mu cos), spin 5 mu g cos / (2R).
    let (theta, mu, g, r) = (30f64.to_radians(), 0.1, 9.81, 1e-3);
    let res = incline(theta, mu);
    let want_a = g * (theta.sin() - mu * theta.cos());
    let want_w = 5.0 * mu * g * theta.cos() / (2.0 * r);
    eprintln!(
        "sliding: a = {:.6} (analytic {want_a:.6}, rel err {:.2e}); spin rate {:.4} rad/s^2 (analytic {want_w:.4}, rel err {:.2e}); slip {:.3}",
        res.accel,
        (res.accel - want_a) / want_a,
        res.spin_rate,
        (res.spin_rate - want_w) / want_w,
        res.slip
    );
    assert!(((res.accel - want_a) / want_a).abs() < 0.01);
    assert!(((res.spin_rate - want_w) / want_w).abs() < 0.01);
    assert!(res.slip > 0.2, "it must slip");
}
