//! Bitwise determinism: the same trajectory for 1 and 2 rayon threads, and independent of when
//! the Verlet list is rebuilt (a resumed run rebuilds it from the checkpointed contacts).
//! Also the overlap guard and particle removal.

use lbdem::dem::{Dem, DemDomain, DemError, DemParams, Material, Particles, Wall};
use lbdem::scene::insert::{insert_random, Diameter, InsertSpec};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn params() -> DemParams {
    let grain = Material {
        density_kg_m3: 2500.0,
        youngs_modulus_pa: 1e8,
        poisson_ratio: 0.24,
        restitution: 0.65,
        friction: 0.5,
    };
    DemParams {
        dt_s: 2e-6,
        gravity_m_s2: Vector3::new(0.0, -300.0, 0.0), // strong, to pack the grains quickly
        fluid_density_kg_m3: 0.0,
        materials: vec![grain],
        skin_m: 0.1e-3,
        max_overlap_fraction: 0.3,
        lubrication: None,
    }
}

/// 250 grains of 0.7-0.9 mm, random velocities up to 0.5 m/s, in a box periodic in x and z,
/// with a moving lid wall, dropped into a heap under strong gravity: many frictional contacts
/// and list rebuilds in the next 1000 steps.
fn scene() -> Dem {
    let domain = DemDomain {
        size_m: [8e-3, 8e-3, 4e-3],
        periodic: [true, false, true],
    };
    let gate = Wall {
        name: "lid".into(),
        point: Vector3::new(0.0, 7.5e-3, 0.0),
        normal: Vector3::new(0.0, -1.0, 0.0),
        velocity: Vector3::new(0.05, 0.0, 0.0),
        active: true,
        material: 0,
    };
    let spec = InsertSpec {
        count: 250,
        diameter: Diameter::Uniform {
            min_m: 0.7e-3,
            max_m: 0.9e-3,
        },
        region_min_m: Vector3::zeros(),
        region_max_m: Vector3::new(8e-3, 8e-3, 4e-3),
        density_kg_m3: 2500.0,
        material: 0,
        seed: 11,
        first_id: 0,
        max_attempts_per_grain: 100_000,
    };
    let mut parts: Particles = insert_random(&spec, &domain, std::slice::from_ref(&gate)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for v in parts.vel.iter_mut() {
        *v = Vector3::new(
            rng.random::<f64>() - 0.5,
            rng.random::<f64>() - 0.5,
            rng.random::<f64>() - 0.5,
        );
    }
    let mut dem = Dem::new(domain, parts, vec![gate]);
    // Let them fall into a heap first (on the global pool; itself deterministic).
    dem.step(&params(), 3000).unwrap();
    dem
}

fn bytes(dem: &Dem) -> Vec<u8> {
    bincode::serde::encode_to_vec(dem, bincode::config::standard()).unwrap()
}

fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(f)
}

#[test]
fn bitwise_same_for_thread_counts_and_rebuilds() {
    let p = params();
    let straight = in_pool(1, || {
        let mut d = scene();
        d.step(&p, 1000).unwrap();
        d
    });
    let builds = straight.neighbour_builds();
    let springs = straight
        .contacts
        .pairs
        .iter()
        .filter(|c| c.spring_m.norm() > 0.0)
        .count();
    eprintln!("1000 steps: {builds} list builds, {} contacts ({springs} with a spring), coordination {:.3}", straight.contacts.pairs.len(), straight.coordination_number());
    assert!(builds >= 3, "the list must be rebuilt during the run");
    assert!(springs >= 200, "frictional contacts must carry springs");
    let reference = bytes(&straight);

    let two = in_pool(2, || {
        let mut d = scene();
        d.step(&p, 1000).unwrap();
        d
    });
    assert!(bytes(&two) == reference, "2 threads differ from 1");

    // 2 x 500 with a forced rebuild in between (from the contacts, as after a resume).
    let split = in_pool(2, || {
        let mut d = scene();
        d.step(&p, 500).unwrap();
        d.invalidate_neighbours();
        d.step(&p, 500).unwrap();
        d
    });
    assert!(
        bytes(&split) == reference,
        "a forced rebuild changes the trajectory"
    );

    // Through a serialized checkpoint, in uneven chunks.
    let resumed = in_pool(1, || {
        let mut d = scene();
        d.step(&p, 337).unwrap();
        let (mut back, _): (Dem, usize) =
            bincode::serde::decode_from_slice(&bytes(&d), bincode::config::standard()).unwrap();
        back.step(&p, 1).unwrap();
        back.step(&p, 662).unwrap();
        back
    });
    assert!(bytes(&resumed) == reference, "a resumed run differs");
}

#[test]
fn overlap_guard_names_the_particles() {
    let mut parts = Particles::default();
    parts.push_sphere(41, Vector3::new(0.5e-2, 0.5e-2, 0.5e-2), 1e-3, 2500.0, 0);
    parts.push_sphere(
        42,
        Vector3::new(0.5e-2 + 1.2e-3, 0.5e-2, 0.5e-2),
        1e-3,
        2500.0,
        0,
    );
    let mut dem = Dem::new(
        DemDomain {
            size_m: [1e-2; 3],
            periodic: [false; 3],
        },
        parts,
        vec![],
    );
    let err = dem.step(&params(), 1).unwrap_err();
    match &err {
        DemError::Overlap {
            id_a: 41,
            id_b: 42,
            step: 0,
            fraction,
            ..
        } => assert!((fraction - 0.8).abs() < 1e-9),
        e => panic!("unexpected {e:?}"),
    }
    assert!(err.to_string().contains("41") && err.to_string().contains("42"));
    // Bad material index is a typed error, not a panic.
    dem.particles.material[0] = 3;
    assert!(matches!(
        dem.step(&params(), 1),
        Err(DemError::InvalidParams(_))
    ));
}

#[test]
fn removing_particles_remaps_contacts() {
    let p = params();
    let mut d = scene();
    d.step(&p, 600).unwrap();
    let ids_before = d.particles.id.clone();
    let n_before = d.contacts.pairs.len();
    // Remove the upper half.
    let keep: Vec<bool> = d.particles.pos.iter().map(|x| x.y < 4e-3).collect();
    let kept_pairs = d
        .contacts
        .pairs
        .iter()
        .filter(|c| keep[c.i as usize] && keep[c.j as usize])
        .count();
    let springs: Vec<(u64, u64, Vector3<f64>)> = d
        .contacts
        .pairs
        .iter()
        .filter(|c| keep[c.i as usize] && keep[c.j as usize])
        .map(|c| {
            (
                ids_before[c.i as usize],
                ids_before[c.j as usize],
                c.spring_m,
            )
        })
        .collect();
    d.remove_particles(|k| keep[k]);
    assert_eq!(d.particles.len(), keep.iter().filter(|&&k| k).count());
    assert_eq!(d.contacts.pairs.len(), kept_pairs);
    assert!(kept_pairs > 0 && kept_pairs < n_before);
    let after: Vec<(u64, u64, Vector3<f64>)> = d
        .contacts
        .pairs
        .iter()
        .map(|c| {
            (
                d.particles.id[c.i as usize],
                d.particles.id[c.j as usize],
                c.spring_m,
            )
        })
        .collect();
    assert_eq!(after, springs, "contacts follow their particles' ids");
    assert_eq!(
        d.contacts.wall_spring.len(),
        d.particles.len() * d.contacts.wall_stride
    );
    d.step(&p, 100).unwrap();
}

/// A Morton reordering moves every particle with its contacts and wall springs (by id, springs
/// negated where a pair's order flips), and the run goes on the same up to round-off.
#[test]
fn morton_reordering_keeps_contacts_and_trajectory() {
    let p = params();
    let mut d = scene();
    d.step(&p, 400).unwrap();
    let by_id = |d: &Dem| {
        let mut v: Vec<(u64, u64, [f64; 3])> = d
            .contacts
            .pairs
            .iter()
            .map(|c| {
                let (a, b) = (d.particles.id[c.i as usize], d.particles.id[c.j as usize]);
                let s = c.spring_m;
                if a < b {
                    (a, b, [s.x, s.y, s.z])
                } else {
                    (b, a, [-s.x, -s.y, -s.z])
                }
            })
            .collect();
        v.sort_by_key(|x| (x.0, x.1));
        v
    };
    let mut order = Vec::new();
    lbdem::dem::layout::morton_order(&d.particles.pos, 0.8e-3, &mut order);
    let identity: Vec<u32> = (0..d.particles.len() as u32).collect();
    assert_ne!(
        order, identity,
        "the scene's insertion order is not already Morton order"
    );
    let mut m = d.clone();
    m.permute_particles(&order).unwrap();
    assert_eq!(by_id(&m), by_id(&d), "contacts follow their particles");
    let stride = d.contacts.wall_stride;
    for (k, &o) in order.iter().enumerate() {
        let o = o as usize;
        assert_eq!(m.particles.id[k], d.particles.id[o]);
        assert_eq!(m.particles.pos[k], d.particles.pos[o]);
        assert_eq!(
            m.contacts.wall_spring[k * stride..(k + 1) * stride],
            d.contacts.wall_spring[o * stride..(o + 1) * stride]
        );
    }
    assert!(m.permute_particles(&order[1..]).is_err());
    let mut twice = order.clone();
    twice[1] = twice[0];
    assert!(m.permute_particles(&twice).is_err());
    // 50 more steps: the same motion up to round-off (summation order differs).
    d.step(&p, 50).unwrap();
    m.step(&p, 50).unwrap();
    let (mut dx_max, mut dv_max, mut v_max) = (0.0f64, 0.0f64, 0.0f64);
    for (k, &o) in order.iter().enumerate() {
        let o = o as usize;
        dx_max = dx_max.max((m.particles.pos[k] - d.particles.pos[o]).norm());
        dv_max = dv_max.max((m.particles.vel[k] - d.particles.vel[o]).norm());
        v_max = v_max.max(d.particles.vel[o].norm());
    }
    eprintln!(
        "after 50 steps: largest position difference {dx_max:.3e} m, velocity difference \
         {dv_max:.3e} m/s (largest speed {v_max:.3e} m/s)"
    );
    assert!(dx_max < 1e-12, "positions differ by {dx_max:e} m");
    assert!(
        dv_max < 1e-9 * v_max.max(1e-3),
        "velocities differ by {dv_max:e} m/s"
    );
}
