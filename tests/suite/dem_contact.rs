//! Hertz contact against the analytic solutions of Chung & Ooi (2011), Granular Matter 13,
//! tests 1-3 (docs/validation.md, "Hertz contact" and "Restitution"), and the tangential
//! spring's elastic unloading.

use lbdem::dem::{Dem, DemDomain, DemParams, Material, Particles};
use nalgebra::Vector3;

fn material(e_pa: f64, nu: f64, rho: f64, restitution: f64, friction: f64) -> Material {
    Material {
        density_kg_m3: rho,
        youngs_modulus_pa: e_pa,
        poisson_ratio: nu,
        restitution,
        friction,
    }
}

fn params(dt_s: f64, materials: Vec<Material>) -> DemParams {
    DemParams {
        dt_s,
        gravity_m_s2: Vector3::zeros(),
        fluid_density_kg_m3: 0.0,
        materials,
        skin_m: 1e-3,
        max_overlap_fraction: 0.5,
        lubrication: None,
    }
}

/// Analytic elastic impact (docs/validation.md, "Hertz contact"): (delta_max, F_max, t_c).
fn analytic(e_star: f64, r_star: f64, m_star: f64, v: f64) -> (f64, f64, f64) {
    let delta = (15.0 * m_star * v * v / (16.0 * e_star * r_star.sqrt())).powf(0.4);
    let f = 4.0 / 3.0 * e_star * r_star.sqrt() * delta.powf(1.5);
    let t = 2.94328 * delta / v;
    (delta, f, t)
}

struct Impact {
    delta_max: f64,
    f_max: f64,
    t_c: f64,
}

/// Runs until the bodies separate; `gap` returns the current overlap.
fn run_impact(
    dem: &mut Dem,
    p: &DemParams,
    max_steps: usize,
    overlap: impl Fn(&Dem) -> f64,
) -> Impact {
    let mut imp = Impact {
        delta_max: 0.0,
        f_max: 0.0,
        t_c: 0.0,
    };
    let mut touched = false;
    for _ in 0..max_steps {
        // The contact is active during this step if the bodies overlap at its start.
        let active = overlap(dem) > 0.0;
        dem.step(p, 1).unwrap();
        if active {
            touched = true;
            imp.t_c += p.dt_s;
            imp.f_max = imp.f_max.max(dem.particles.force_contact[0].norm());
        } else if touched {
            return imp;
        }
        imp.delta_max = imp.delta_max.max(overlap(dem));
    }
    panic!("no separation within {max_steps} steps");
}

fn close(name: &str, got: f64, want: f64, rel: f64) {
    eprintln!(
        "{name}: got {got:.6e}, want {want:.6e}, rel err {:.2e}",
        (got - want) / want
    );
    assert!(
        ((got - want) / want).abs() < rel,
        "{name}: got {got:.6e}, want {want:.6e} (rel err {:.2e})",
        (got - want) / want
    );
}

#[test]
fn chung_ooi_test1_sphere_sphere() {
    // Glass and limestone, R = 10 mm, +-10 m/s (relative 20 m/s). Table values of Chung & Ooi
    // (docs/validation.md, "Hertz contact").
    let cases = [
        (4.8e10, 0.20, 2800.0, 2.7411e-4, 10697.0, 4.0340e-5),
        (2.0e10, 0.25, 2500.0, 3.6830e-4, 7108.2, 5.4201e-5),
    ];
    for (e, nu, rho, d_tab, f_tab, t_tab) in cases {
        let r = 0.01;
        let mut parts = Particles::default();
        parts.push_sphere(0, Vector3::new(0.5 - r - 1e-6, 0.5, 0.5), r, rho, 0);
        parts.push_sphere(1, Vector3::new(0.5 + r + 1e-6, 0.5, 0.5), r, rho, 0);
        parts.vel[0].x = 10.0;
        parts.vel[1].x = -10.0;
        let mass = parts.mass[0];
        let mut dem = Dem::new(
            DemDomain {
                size_m: [1.0; 3],
                periodic: [false; 3],
            },
            parts,
            vec![],
        );
        let e_star = 1.0 / (2.0 * (1.0 - nu * nu) / e);
        let (d_an, f_an, t_an) = analytic(e_star, r / 2.0, mass / 2.0, 20.0);
        // The formula reproduces the table (4 significant digits).
        close("table delta", d_an, d_tab, 2e-4);
        close("table F", f_an, f_tab, 2e-4);
        close("table t_c", t_an, t_tab, 2e-4);
        let p = params(t_an / 4000.0, vec![material(e, nu, rho, 1.0, 0.0)]);
        let imp = run_impact(&mut dem, &p, 20000, |d| {
            2.0 * r - (d.particles.pos[1] - d.particles.pos[0]).norm()
        });
        close("delta_max", imp.delta_max, d_an, 0.01);
        close("F_max", imp.f_max, f_an, 0.01);
        close("t_c", imp.t_c, t_an, 0.01);
        // Elastic: both rebound at 10 m/s.
        close("rebound", -dem.particles.vel[0].x, 10.0, 1e-3);
    }
}

/// A sphere thrown at the rigid y- face (material 1, E = infinity) at `v` m/s.
fn wall_impact(
    r: f64,
    e: f64,
    nu: f64,
    rho: f64,
    restitution: f64,
    v: f64,
    steps_per_tc: f64,
) -> (Impact, f64) {
    let mut parts = Particles::default();
    parts.push_sphere(0, Vector3::new(0.5, r + 1e-7, 0.5), r, rho, 0);
    parts.vel[0].y = -v;
    let mass = parts.mass[0];
    let mut dem = Dem::new(
        DemDomain {
            size_m: [1.0; 3],
            periodic: [false; 3],
        },
        parts,
        vec![],
    );
    let w = dem.wall_index("y-").unwrap();
    dem.walls[w].material = 1;
    let (_, _, t_an) = analytic(e / (1.0 - nu * nu), r, mass, v);
    let p = params(
        t_an / steps_per_tc,
        vec![
            material(e, nu, rho, restitution, 0.0),
            material(f64::INFINITY, 0.3, 1.0, restitution, 0.0),
        ],
    );
    let imp = run_impact(&mut dem, &p, 100 * steps_per_tc as usize, |d| {
        r - d.particles.pos[0].y
    });
    let rebound = dem.particles.vel[0].y / v;
    (imp, rebound)
}

#[test]
fn chung_ooi_test2_sphere_rigid_plane() {
    // Al alloy and Mg alloy, R = 0.1 m, 0.2 m/s onto a rigid plane.
    let cases = [
        (7.0e10, 0.30, 2699.0, 4.9717e-5, 11370.0, 7.3166e-4),
        (4.0e10, 0.35, 1800.0, 5.2123e-5, 7232.7, 7.6707e-4),
    ];
    for (e, nu, rho, d_tab, f_tab, t_tab) in cases {
        let r = 0.1;
        let mass = 4.0 / 3.0 * std::f64::consts::PI * r * r * r * rho;
        let (d_an, f_an, t_an) = analytic(e / (1.0 - nu * nu), r, mass, 0.2);
        close("table delta", d_an, d_tab, 2e-4);
        close("table F", f_an, f_tab, 2e-4);
        close("table t_c", t_an, t_tab, 2e-4);
        let (imp, rebound) = wall_impact(r, e, nu, rho, 1.0, 0.2, 4000.0);
        close("delta_max", imp.delta_max, d_an, 0.01);
        close("F_max", imp.f_max, f_an, 0.01);
        close("t_c", imp.t_c, t_an, 0.01);
        close("rebound", rebound, 1.0, 1e-3);
    }
}

#[test]
fn chung_ooi_test3_restitution() {
    // R = 2.5 mm at 3.9 m/s onto a rigid plane, friction 0. The normal force is not clamped at
    // zero, so the realised rebound ratio is the input e (docs/validation.md, "Restitution").
    for (e, nu, rho) in [(3.8e11, 0.23, 4000.0), (1.0e11, 0.25, 7000.0)] {
        for restitution in [0.2, 0.4, 0.6, 0.8, 1.0] {
            let (_, rebound) = wall_impact(2.5e-3, e, nu, rho, restitution, 3.9, 2000.0);
            close(
                &format!("rebound e={restitution} E={e:e}"),
                rebound,
                restitution,
                0.01,
            );
        }
    }
}

#[test]
fn tangential_spring_unloads_elastically() {
    // A fixed sphere pressed into the rigid y- face by delta, dragged along x at v for n steps
    // and back. In stick the spring force is k_t * slip with k_t = 8 G* sqrt(R delta), and it
    // returns to zero when the slip returns to zero. A history reset every step would give
    // only k_t v dt.
    let (r, e, nu, rho, mu) = (1e-3, 1e8, 0.3, 2500.0, 0.5);
    let delta = 1e-6;
    let mut parts = Particles::default();
    parts.push_sphere(0, Vector3::new(0.5, r - delta, 0.5), r, rho, 0);
    parts.fixed[0] = true;
    let mut dem = Dem::new(
        DemDomain {
            size_m: [1.0; 3],
            periodic: [false; 3],
        },
        parts,
        vec![],
    );
    let w = dem.wall_index("y-").unwrap();
    dem.walls[w].material = 1;
    let p = params(
        1e-6,
        vec![
            material(e, nu, rho, 1.0, mu),
            material(f64::INFINITY, 0.3, 1.0, 1.0, mu),
        ],
    );
    let g_star = e / (2.0 * (2.0 - nu) * (1.0 + nu));
    let kt = 8.0 * g_star * (r * delta).sqrt();
    let e_star = e / (1.0 - nu * nu);
    let fn_an = 4.0 / 3.0 * e_star * r.sqrt() * delta.powf(1.5);
    let v = 1e-3;
    let n = 200;
    let slip = v * p.dt_s * n as f64;
    assert!(kt * slip < 0.6 * mu * fn_an, "test must stay in stick");
    dem.particles.vel[0].x = v;
    dem.step(&p, n).unwrap();
    let f = dem.particles.force_contact[0];
    close("normal force", f.y, fn_an, 1e-6);
    close("loaded spring force", -f.x, kt * slip, 1e-6);
    // Torque of the tangential force about the centre: arm (R - delta) times F_t, about z.
    close(
        "torque",
        dem.particles.torque_contact[0].z,
        f.x * (r - delta),
        1e-6,
    );
    dem.particles.vel[0].x = -v;
    dem.step(&p, n).unwrap();
    let f = dem.particles.force_contact[0];
    assert!(
        f.x.abs() < 1e-9 * kt * slip + 1e-15,
        "unloaded force {}",
        f.x
    );
    // Beyond the Coulomb limit the force saturates at mu F_n; after reversing by the same slip
    // it does not return to zero (the spring was cut back), it swings to the other side.
    dem.particles.vel[0].x = v;
    dem.step(&p, 6 * n).unwrap();
    close(
        "sliding force",
        -dem.particles.force_contact[0].x,
        mu * fn_an,
        1e-9,
    );
    dem.particles.vel[0].x = -v;
    dem.step(&p, 6 * n).unwrap();
    close(
        "reversed sliding force",
        dem.particles.force_contact[0].x,
        mu * fn_an,
        1e-9,
    );
}
