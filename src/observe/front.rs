//! The front of a granular deposit along +x, by several definitions (docs/observables.md,
//! "Runout and front").
//!
//! The paper does not state its own. The definitions differ most on a thin tail or a few grains
//! ahead of the body, so every one is recorded and the runner's `front_x` is the one a single
//! grain cannot move:
//! - [`front_thickness`]: where the deposit's thickness falls below one grain diameter. The
//!   thickness of an x-bin one diameter wide is the height the bin's solid volume would fill at
//!   the column's own packing fraction, h = V_s / (dx L_z phi_0). One grain adds
//!   pi d^2 / (6 L_z phi_0) to one bin (0.17 d at a depth of 5 d and phi_0 = 0.6), so neither a
//!   stray grain nor a sparse tail reaches h = d; the crossing is interpolated linearly between
//!   bin centres.
//! - [`front_percentile`]: the 99th percentile of the grains' leading edges x + r.
//! - [`front_gap`]: the leading edge of the last grain before the first x-gap wider than a
//!   tolerance between consecutive sorted leading edges. A tail whose grains are closer than
//!   the tolerance counts, however thin.
//! - the leading edge of the foremost grain of all (`max_x_m` of [`Fronts`]).

use nalgebra::Vector3;

/// Every front definition of one configuration (m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fronts {
    /// Where the thickness falls below one diameter ([`front_thickness`]).
    pub thickness_x_m: f64,
    /// 99th percentile of the leading edges ([`front_percentile`]).
    pub p99_x_m: f64,
    /// The gap rule ([`front_gap`]) with a gap of two diameters.
    pub gap_x_m: f64,
    /// Leading edge of the foremost grain.
    pub max_x_m: f64,
}

impl Fronts {
    /// All definitions at once; `None` without grains. `d_m` is the mean diameter, `depth_m` the
    /// periodic depth, `phi0` the packing fraction a bin's volume is spread at.
    pub fn of(
        pos_m: &[Vector3<f64>],
        radius_m: &[f64],
        d_m: f64,
        depth_m: f64,
        phi0: f64,
        scratch: &mut Vec<f64>,
    ) -> Option<Self> {
        let gap = front_gap(pos_m, radius_m, 2.0 * d_m, scratch)?;
        let max_x_m = *scratch.last()?;
        // `scratch` holds the sorted leading edges now.
        let p99_x_m = percentile_sorted(scratch, 0.99);
        let thickness = ThicknessFront {
            bin_m: d_m,
            depth_m,
            phi0,
            threshold_m: d_m,
        };
        Some(Self {
            thickness_x_m: front_thickness(pos_m, radius_m, &thickness, scratch)
                .unwrap_or(f64::NAN),
            p99_x_m,
            gap_x_m: gap,
            max_x_m,
        })
    }
}

/// The leading edge of the last grain before the first gap wider than `gap_m` in the sorted
/// leading edges x + r, walked from the rear. Leaves the sorted edges in `scratch`.
pub fn front_gap(
    pos_m: &[Vector3<f64>],
    radius_m: &[f64],
    gap_m: f64,
    scratch: &mut Vec<f64>,
) -> Option<f64> {
    sorted_edges(pos_m, radius_m, scratch);
    let mut front_x = *scratch.first()?;
    for w in scratch.windows(2) {
        if w[1] - w[0] > gap_m {
            break;
        }
        front_x = w[1];
    }
    Some(front_x)
}

/// The `q` quantile (0..1) of the grains' leading edges x + r (nearest rank).
pub fn front_percentile(
    pos_m: &[Vector3<f64>],
    radius_m: &[f64],
    q: f64,
    scratch: &mut Vec<f64>,
) -> Option<f64> {
    sorted_edges(pos_m, radius_m, scratch);
    (!scratch.is_empty()).then(|| percentile_sorted(scratch, q))
}

/// Parameters of [`front_thickness`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThicknessFront {
    /// Bin width along x (m), one grain diameter.
    pub bin_m: f64,
    /// Depth the bins span (m): the periodic depth.
    pub depth_m: f64,
    /// Packing fraction the solid volume is spread at (the column's own).
    pub phi0: f64,
    /// Thickness that counts as deposit (m), one grain diameter.
    pub threshold_m: f64,
}

/// Where the deposit's thickness falls below `threshold_m`, walking from x = 0: the first
/// crossing from at or above to below, interpolated linearly between the two bin centres. Each
/// grain's volume counts in the bin of its centre. `None` without grains or when no bin
/// reaches the threshold. `scratch` holds the bins' thickness afterwards.
pub fn front_thickness(
    pos_m: &[Vector3<f64>],
    radius_m: &[f64],
    p: &ThicknessFront,
    scratch: &mut Vec<f64>,
) -> Option<f64> {
    if pos_m.is_empty() || !(p.bin_m > 0.0 && p.depth_m > 0.0 && p.phi0 > 0.0) {
        return None;
    }
    let x_max = pos_m.iter().map(|x| x.x).fold(0.0, f64::max);
    let nbins = (x_max / p.bin_m).floor() as usize + 2;
    scratch.clear();
    scratch.resize(nbins, 0.0);
    let per_volume = 1.0 / (p.bin_m * p.depth_m * p.phi0);
    for (x, r) in pos_m.iter().zip(radius_m) {
        let b = ((x.x / p.bin_m).floor().max(0.0) as usize).min(nbins - 1);
        scratch[b] += super::sphere_volume(*r) * per_volume;
    }
    let h = &scratch[..];
    let first = h.iter().position(|&v| v >= p.threshold_m)?;
    let k = first
        + h[first..]
            .iter()
            .position(|&v| v < p.threshold_m)
            .expect("the last bin is empty")
        - 1;
    let (h0, h1) = (h[k], h[k + 1]);
    let centre = (k as f64 + 0.5) * p.bin_m;
    Some(centre + (h0 - p.threshold_m) / (h0 - h1) * p.bin_m)
}

fn sorted_edges(pos_m: &[Vector3<f64>], radius_m: &[f64], scratch: &mut Vec<f64>) {
    scratch.clear();
    scratch.extend(pos_m.iter().zip(radius_m).map(|(p, r)| p.x + r));
    scratch.sort_by(|a, b| a.total_cmp(b));
}

/// Nearest-rank quantile of sorted, non-empty values.
fn percentile_sorted(v: &[f64], q: f64) -> f64 {
    let k = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[k - 1]
}

#[cfg(test)]
mod tests {
    use super::*;

    const D: f64 = 1e-3;
    const DEPTH: f64 = 5e-3;

    /// A rectangular body of grains on a cubic lattice of spacing d, `len` long and `height`
    /// high, over the depth: phi = pi / 6.
    fn body(len: usize, height: usize) -> Vec<Vector3<f64>> {
        let mut pos = Vec::new();
        for i in 0..len {
            for j in 0..height {
                for k in 0..5 {
                    pos.push(Vector3::new(
                        (i as f64 + 0.5) * D,
                        (j as f64 + 0.5) * D,
                        (k as f64 + 0.5) * D,
                    ));
                }
            }
        }
        pos
    }

    fn fronts(pos: &[Vector3<f64>]) -> Fronts {
        let rad = vec![0.5 * D; pos.len()];
        Fronts::of(
            pos,
            &rad,
            D,
            DEPTH,
            std::f64::consts::PI / 6.0,
            &mut Vec::new(),
        )
        .unwrap()
    }

    #[test]
    fn a_body_ends_at_its_face() {
        // 20 d long, 10 d high: the thickness is 10 d up to x = 20 d and 0 beyond, so the
        // crossing of h = d lies 0.9 of a bin past the last centre (19.5 d): 20.4 d.
        let f = fronts(&body(20, 10));
        assert!((f.thickness_x_m - 20.4 * D).abs() < 1e-12, "{f:?}");
        assert!((f.gap_x_m - 20.0 * D).abs() < 1e-12);
        assert!((f.max_x_m - 20.0 * D).abs() < 1e-12);
    }

    #[test]
    fn one_stray_grain_moves_only_the_gap_free_definitions() {
        let base = fronts(&body(20, 10));
        // A grain whose leading edge is 1.5 d ahead of the face: within the gap tolerance (2 d), so the gap rule and
        // the foremost grain jump to it; the thickness front and the percentile do not move.
        let mut pos = body(20, 10);
        pos.push(Vector3::new(21.0 * D, 0.5 * D, 2.5 * D));
        let f = fronts(&pos);
        assert!((f.gap_x_m - 21.5 * D).abs() < 1e-12, "{f:?}");
        assert!((f.max_x_m - 21.5 * D).abs() < 1e-12);
        assert_eq!(f.thickness_x_m, base.thickness_x_m);
        assert_eq!(f.p99_x_m, base.p99_x_m);
        // A grain far ahead: only the foremost grain follows it.
        let mut pos = body(20, 10);
        pos.push(Vector3::new(60.5 * D, 0.5 * D, 2.5 * D));
        let f = fronts(&pos);
        assert!((f.max_x_m - 61.0 * D).abs() < 1e-12);
        assert_eq!(f.gap_x_m, base.gap_x_m);
        assert_eq!(f.thickness_x_m, base.thickness_x_m);
    }

    #[test]
    fn a_thin_tail_is_not_deposit() {
        // A body, then a tail of one grain per diameter along x (one row at mid-depth) for 15 d:
        // its thickness pi d^2 / (6 L_z phi) = 0.2 d stays below d, so the thickness front
        // stays at the body's face, while the gap rule runs to the end of the tail.
        let base = fronts(&body(20, 10));
        let mut pos = body(20, 10);
        for i in 20..35 {
            pos.push(Vector3::new((i as f64 + 0.5) * D, 0.5 * D, 2.5 * D));
        }
        let f = fronts(&pos);
        // (The tail's first bin only shifts the interpolated crossing, by 0.02 d.)
        assert!(
            (f.thickness_x_m - base.thickness_x_m).abs() < 0.05 * D,
            "{f:?}"
        );
        assert!((f.gap_x_m - 35.0 * D).abs() < 1e-12);
        // A tail one grain deep over the whole depth, two layers high, is 2 d thick: deposit.
        let mut pos = body(20, 10);
        pos.extend(body(30, 2).into_iter().filter(|p| p.x > 20.0 * D));
        let f = fronts(&pos);
        assert!((f.thickness_x_m - 30.0 * D).abs() < 1e-12, "{f:?}");
    }

    #[test]
    fn percentile_is_nearest_rank() {
        let v: Vec<f64> = (1..=200).map(|i| i as f64).collect();
        assert_eq!(percentile_sorted(&v, 0.99), 198.0);
        assert_eq!(percentile_sorted(&[3.0], 0.99), 3.0);
    }
}
