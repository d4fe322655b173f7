//! Observables of a run: runout fronts, packing fraction, displacement, the paper's Fig. 2
//! classes.
//!
//! Functions here read particle and fluid data (plain slices) and return numbers; they never
//! change the state and never do I/O. The runner writes them to series.csv.

mod front;

pub use front::{front_gap, front_percentile, front_thickness, Fronts, ThicknessFront};

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// An axis-aligned box (m).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Aabb {
    /// Lower corner.
    pub min: [f64; 3],
    /// Upper corner.
    pub max: [f64; 3],
}

impl Aabb {
    /// Volume (m^3).
    pub fn volume(&self) -> f64 {
        (0..3)
            .map(|a| (self.max[a] - self.min[a]).max(0.0))
            .product()
    }
    /// Whether a point lies inside (closed on the lower faces, open on the upper).
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        (0..3).all(|a| p[a] >= self.min[a] && p[a] < self.max[a])
    }
}

/// Packing fraction in a measuring box: solid volume of the grains whose centres lie in the box
/// over the box volume. Counting each grain's whole volume at its centre is unbiased for a
/// statistically homogeneous packing (the grains cut by one face balance those cut by the
/// opposite face), and needs no sphere-box intersection.
pub fn packing_fraction_in_box(pos_m: &[Vector3<f64>], radius_m: &[f64], bx: &Aabb) -> f64 {
    let v = bx.volume();
    if v <= 0.0 {
        return 0.0;
    }
    let solid: f64 = pos_m
        .iter()
        .zip(radius_m)
        .filter(|(p, _)| bx.contains(p))
        .map(|(_, r)| sphere_volume(*r))
        .sum();
    solid / v
}

/// Volume of a sphere of radius r.
pub fn sphere_volume(r: f64) -> f64 {
    4.0 / 3.0 * std::f64::consts::PI * r * r * r
}

/// Measuring box of a settled column behind a gate: `margin_m` away from the base, the rear
/// wall, the gate and the free surface (taken as the height below which `top_fraction` of the
/// grain centres lie), and the whole periodic depth.
pub fn column_measuring_box(
    pos_m: &[Vector3<f64>],
    x_range_m: [f64; 2],
    depth_m: f64,
    margin_m: f64,
    scratch: &mut Vec<f64>,
) -> Option<Aabb> {
    if pos_m.is_empty() {
        return None;
    }
    scratch.clear();
    scratch.extend(pos_m.iter().map(|p| p.y));
    scratch.sort_by(|a, b| a.total_cmp(b));
    // The free surface: the 99th percentile of centre heights, robust to a few loose grains.
    let k = ((scratch.len() as f64) * 0.99) as usize;
    let top = scratch[k.min(scratch.len() - 1)];
    let bx = Aabb {
        min: [x_range_m[0] + margin_m, margin_m, 0.0],
        max: [x_range_m[1] - margin_m, top - margin_m, depth_m],
    };
    (bx.volume() > 0.0).then_some(bx)
}

/// Mean and largest speed (m/s) of the grains.
pub fn max_speed(vel_m_s: &[Vector3<f64>]) -> f64 {
    vel_m_s.iter().map(|v| v.norm()).fold(0.0, f64::max)
}

/// Share of the grains whose xy-displacement is at most `d_m` (the paper's Fig. 2 black
/// class: grains that moved less than one diameter); NaN without grains.
pub fn immobile_share(displacement_xy_m: &[f64], d_m: f64) -> f64 {
    if displacement_xy_m.is_empty() {
        return f64::NAN;
    }
    let n = displacement_xy_m.iter().filter(|&&s| s <= d_m).count();
    n as f64 / displacement_xy_m.len() as f64
}

/// Displacement in the xy-plane of each grain from its reference position (m), for the paper's
/// Fig. 2 colouring. Periodic z is irrelevant; x and y are walled in the paper's tank.
pub fn displacement_xy(pos_m: &[Vector3<f64>], reference_m: &[Vector3<f64>], out: &mut Vec<f64>) {
    out.clear();
    out.extend(
        pos_m
            .iter()
            .zip(reference_m)
            .map(|(p, r)| ((p.x - r.x).powi(2) + (p.y - r.y).powi(2)).sqrt()),
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simple_cubic_packing_fraction() {
        // Spheres of diameter a on a cubic lattice of spacing a: phi = pi/6.
        let a = 1e-3;
        let mut pos = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                for k in 0..20 {
                    pos.push(Vector3::new(
                        (i as f64 + 0.5) * a,
                        (j as f64 + 0.5) * a,
                        (k as f64 + 0.5) * a,
                    ));
                }
            }
        }
        let rad = vec![a / 2.0; pos.len()];
        let bx = Aabb {
            min: [2.0 * a; 3],
            max: [18.0 * a; 3],
        };
        let phi = packing_fraction_in_box(&pos, &rad, &bx);
        assert!((phi - std::f64::consts::PI / 6.0).abs() < 1e-12, "{phi}");
    }
}
