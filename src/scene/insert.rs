//! Seeded random insertion of non-overlapping spheres (the start of a gravitational deposition).
//!
//! Random sequential addition: candidate centres are drawn uniformly (ChaCha8, seeded from the
//! job) in the axis-aligned region, kept at least a radius inside every non-periodic domain face
//! and on the particle side of every active wall, and accepted when they overlap no grain placed
//! before (minimum image across periodic axes). The same seed gives the same packing on every
//! machine. Random sequential addition jams near a solid fraction of 0.38, so a region must
//! be loose enough for the count; past `max_attempts_per_grain` failed draws for one grain the
//! insertion gives up with [`InsertError::DoesNotFit`]. The grains are then ordered along a
//! coarse grid (y, then z, then x) for memory locality during the DEM and numbered from
//! `first_id` in that order.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::dem::{min_image, positive, DemDomain, Particles, Wall};

/// Grain diameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Diameter {
    /// All grains of this diameter (m).
    Mono(f64),
    /// Diameters drawn uniformly in [min, max] (m).
    Uniform {
        /// Smallest diameter (m).
        min_m: f64,
        /// Largest diameter (m).
        max_m: f64,
    },
}

impl Diameter {
    fn max_m(&self) -> f64 {
        match *self {
            Diameter::Mono(d) => d,
            Diameter::Uniform { max_m, .. } => max_m,
        }
    }
}

/// What to insert.
#[derive(Clone, Debug, PartialEq)]
pub struct InsertSpec {
    /// Number of grains.
    pub count: usize,
    /// Their diameters.
    pub diameter: Diameter,
    /// Region of the centres' bounding box, lower corner (m).
    pub region_min_m: Vector3<f64>,
    /// Upper corner (m).
    pub region_max_m: Vector3<f64>,
    /// Grain density (kg/m^3), for mass and inertia.
    pub density_kg_m3: f64,
    /// Material index of the grains.
    pub material: u16,
    /// RNG seed.
    pub seed: u64,
    /// Id of the first grain.
    pub first_id: u64,
    /// Failed draws allowed for one grain before giving up.
    pub max_attempts_per_grain: usize,
}

/// Insertion errors.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InsertError {
    /// The region cannot take the count.
    #[error(
        "could not insert grain {placed} of {count} without overlap after {attempts} tries; enlarge the insertion region or insert fewer grains"
    )]
    DoesNotFit {
        /// Grains placed.
        placed: usize,
        /// Grains asked for.
        count: usize,
        /// Tries for the failing grain.
        attempts: usize,
    },
    /// Bad specification.
    #[error("invalid insertion: {0}")]
    Invalid(String),
}

/// Inserts `spec.count` grains into `domain`, respecting its non-periodic faces and `walls`.
pub fn insert_random(
    spec: &InsertSpec,
    domain: &DemDomain,
    walls: &[Wall],
) -> Result<Particles, InsertError> {
    validate(spec, domain)?;
    let mut grid = SearchGrid::new(spec, domain);
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    let mut pos: Vec<Vector3<f64>> = Vec::with_capacity(spec.count);
    let mut rad: Vec<f64> = Vec::with_capacity(spec.count);
    for placed in 0..spec.count {
        let r = draw_radius(spec.diameter, &mut rng);
        let mut attempts = 0;
        let x = loop {
            if attempts >= spec.max_attempts_per_grain {
                return Err(InsertError::DoesNotFit {
                    placed,
                    count: spec.count,
                    attempts,
                });
            }
            attempts += 1;
            let Some(x) = draw_centre(spec, domain, walls, r, &mut rng) else {
                continue;
            };
            if !grid.overlaps(&x, r, &pos, &rad, domain) {
                break x;
            }
        };
        grid.insert(&x, pos.len());
        pos.push(x);
        rad.push(r);
    }
    Ok(in_locality_order(spec, &grid, &pos, &rad))
}

/// The specification's diameters, density and region, and the domain's size, must be positive.
fn validate(spec: &InsertSpec, domain: &DemDomain) -> Result<(), InsertError> {
    let valid_d = match spec.diameter {
        Diameter::Mono(d) => d > 0.0 && d.is_finite(),
        Diameter::Uniform { min_m, max_m } => min_m > 0.0 && max_m >= min_m && max_m.is_finite(),
    };
    if !valid_d {
        return Err(InsertError::Invalid(format!(
            "diameter must be positive, got {:?}",
            spec.diameter
        )));
    }
    if !positive(spec.density_kg_m3) {
        return Err(InsertError::Invalid(format!(
            "density must be positive, got {}",
            spec.density_kg_m3
        )));
    }
    for a in 0..3 {
        if !positive(spec.region_max_m[a] - spec.region_min_m[a]) {
            return Err(InsertError::Invalid(format!(
                "region min {:?} must be below max {:?}",
                spec.region_min_m, spec.region_max_m
            )));
        }
        if !positive(domain.size_m[a]) {
            return Err(InsertError::Invalid(format!(
                "domain size must be positive, got {:?}",
                domain.size_m
            )));
        }
    }
    Ok(())
}

/// The radius of the next grain: half the diameter, drawn first for each grain (one draw for a
/// uniform distribution, none for one diameter).
fn draw_radius(diameter: Diameter, rng: &mut ChaCha8Rng) -> f64 {
    match diameter {
        Diameter::Mono(d) => 0.5 * d,
        Diameter::Uniform { min_m, max_m } => 0.5 * (min_m + (max_m - min_m) * rng.random::<f64>()),
    }
}

/// One candidate centre for a grain of radius `r`: three draws (x, y, z) uniform in the region,
/// wrapped on periodic axes. `None` when the grain would cross a non-periodic domain face or lie
/// behind an active wall.
fn draw_centre(
    spec: &InsertSpec,
    domain: &DemDomain,
    walls: &[Wall],
    r: f64,
    rng: &mut ChaCha8Rng,
) -> Option<Vector3<f64>> {
    let mut x = Vector3::zeros();
    for a in 0..3 {
        x[a] = spec.region_min_m[a]
            + (spec.region_max_m[a] - spec.region_min_m[a]) * rng.random::<f64>();
    }
    let mut ok = true;
    for a in 0..3 {
        if domain.periodic[a] {
            x[a] = x[a].rem_euclid(domain.size_m[a]);
        } else if x[a] < r || x[a] > domain.size_m[a] - r {
            ok = false;
        }
    }
    let behind_wall = || {
        walls
            .iter()
            .any(|w| w.active && (x - w.point).dot(&w.normal) < r)
    };
    (ok && !behind_wall()).then_some(x)
}

/// A grid of cells no smaller than the largest diameter, listing the grains placed so far, so
/// that a candidate is tested against the grains of its own and the 26 neighbouring cells only.
/// Periodic axes span the domain, the others the region grown by a diameter.
struct SearchGrid {
    lo: [f64; 3],
    len: [f64; 3],
    n: [usize; 3],
    cells: Vec<Vec<u32>>,
}

impl SearchGrid {
    fn new(spec: &InsertSpec, domain: &DemDomain) -> Self {
        let d_max = spec.diameter.max_m();
        let mut lo = [0.0; 3];
        let mut len = domain.size_m;
        for a in 0..3 {
            if !domain.periodic[a] {
                lo[a] = spec.region_min_m[a] - d_max;
                len[a] = spec.region_max_m[a] - spec.region_min_m[a] + 2.0 * d_max;
            }
        }
        let mut n = [1usize; 3];
        for a in 0..3 {
            n[a] = ((len[a] / d_max).floor() as usize).clamp(1, 4096);
        }
        // At most about 8 cells per grain (and 27 in all): coarser cells, same neighbourhood.
        let cap = (8 * spec.count).max(27) as f64;
        let total = (n[0] * n[1] * n[2]) as f64;
        if total > cap {
            let f = (cap / total).cbrt();
            for v in n.iter_mut() {
                *v = ((*v as f64 * f).floor() as usize).max(1);
            }
        }
        Self {
            lo,
            len,
            n,
            cells: vec![Vec::new(); n[0] * n[1] * n[2]],
        }
    }

    /// The cell of `x`, clamped to the grid.
    fn cell_of(&self, x: &Vector3<f64>) -> [usize; 3] {
        let mut c = [0; 3];
        for a in 0..3 {
            let v = ((x[a] - self.lo[a]) / self.len[a] * self.n[a] as f64).floor();
            c[a] = if v < 0.0 {
                0
            } else {
                (v as usize).min(self.n[a] - 1)
            };
        }
        c
    }

    fn flat(&self, c: [usize; 3]) -> usize {
        (c[2] * self.n[1] + c[1]) * self.n[0] + c[0]
    }

    /// List grain `k`, centred at `x`.
    fn insert(&mut self, x: &Vector3<f64>, k: usize) {
        let i = self.flat(self.cell_of(x));
        self.cells[i].push(k as u32);
    }

    /// Whether a grain of radius `r` at `x` overlaps a grain already placed (minimum image
    /// across periodic axes). A neighbour index beyond a non-periodic edge keeps index 0 on that
    /// axis, so an extra cell is searched there, never one too few.
    fn overlaps(
        &self,
        x: &Vector3<f64>,
        r: f64,
        pos: &[Vector3<f64>],
        rad: &[f64],
        domain: &DemDomain,
    ) -> bool {
        let c = self.cell_of(x);
        for dz in -1isize..=1 {
            for dy in -1isize..=1 {
                for dx in -1isize..=1 {
                    let mut cc = [0usize; 3];
                    for (a, d) in [dx, dy, dz].into_iter().enumerate() {
                        let v = c[a] as isize + d;
                        cc[a] = if v < 0 || v >= self.n[a] as isize {
                            if !domain.periodic[a] {
                                continue;
                            }
                            v.rem_euclid(self.n[a] as isize) as usize
                        } else {
                            v as usize
                        };
                    }
                    for &k in &self.cells[self.flat(cc)] {
                        let k = k as usize;
                        let s = r + rad[k];
                        if min_image(pos[k] - x, domain.size_m, domain.periodic).norm_squared()
                            < s * s
                        {
                            return true;
                        }
                    }
                }
            }
        }
        false
    }
}

/// The grains as particles, ordered by grid cell (y, z, x), then by draw order, for memory
/// locality during the DEM, and numbered from `spec.first_id` in that order.
fn in_locality_order(
    spec: &InsertSpec,
    grid: &SearchGrid,
    pos: &[Vector3<f64>],
    rad: &[f64],
) -> Particles {
    let mut order: Vec<usize> = (0..pos.len()).collect();
    order.sort_by_key(|&k| {
        let c = grid.cell_of(&pos[k]);
        (c[1], c[2], c[0], k)
    });
    let mut parts = Particles::default();
    for (m, &k) in order.iter().enumerate() {
        parts.push_sphere(
            spec.first_id + m as u64,
            pos[k],
            rad[k],
            spec.density_kg_m3,
            spec.material,
        );
    }
    parts
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(count: usize, seed: u64) -> InsertSpec {
        InsertSpec {
            count,
            diameter: Diameter::Uniform {
                min_m: 0.7e-3,
                max_m: 0.9e-3,
            },
            region_min_m: Vector3::new(0.0, 0.0, 0.0),
            region_max_m: Vector3::new(0.01, 0.01, 0.004),
            density_kg_m3: 2500.0,
            material: 0,
            seed,
            first_id: 10,
            max_attempts_per_grain: 10_000,
        }
    }

    #[test]
    fn no_overlap_walls_respected_and_seeded() {
        let domain = DemDomain {
            size_m: [0.02, 0.02, 0.004],
            periodic: [false, false, true],
        };
        let gate = Wall {
            name: "gate".into(),
            point: Vector3::new(0.008, 0.0, 0.0),
            normal: Vector3::new(-1.0, 0.0, 0.0),
            velocity: Vector3::zeros(),
            active: true,
            material: 0,
        };
        let p = insert_random(&spec(150, 7), &domain, std::slice::from_ref(&gate)).unwrap();
        assert_eq!(p.len(), 150);
        assert_eq!(p.id[0], 10);
        for i in 0..p.len() {
            let (x, r) = (p.pos[i], p.radius[i]);
            assert!(x.x >= r && x.y >= r && x.x <= 0.008 - r, "{x:?}");
            assert!((0.0..0.004).contains(&x.z));
            assert!((0.35e-3..=0.45e-3).contains(&r));
            for j in 0..i {
                let d = min_image(p.pos[j] - x, domain.size_m, domain.periodic).norm();
                assert!(d >= r + p.radius[j], "overlap {i} {j}");
            }
        }
        let again = insert_random(&spec(150, 7), &domain, &[gate]).unwrap();
        assert_eq!(p, again);
        let other = insert_random(&spec(150, 8), &domain, &[]).unwrap();
        assert_ne!(p.pos, other.pos);
    }

    #[test]
    fn too_many_grains_is_an_error() {
        let domain = DemDomain {
            size_m: [0.01, 0.01, 0.004],
            periodic: [false, false, true],
        };
        let mut s = spec(2000, 1);
        s.max_attempts_per_grain = 200;
        assert!(matches!(
            insert_random(&s, &domain, &[]),
            Err(InsertError::DoesNotFit { count: 2000, .. })
        ));
    }
}
