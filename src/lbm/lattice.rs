//! The D3Q19 velocity set (Krüger et al., *The Lattice Boltzmann Method*, 2017, §3.4, table 3.3).
//!
//! Rest velocity first, then the 18 moving velocities in opposite pairs: direction `2k+1` and
//! `2k+2` are opposite for k = 0..9, so `OPP[i]` is `i+1` for odd i and `i-1` for even i > 0.
//! The kernel relies on this pairing (TRT splits each pair into symmetric and antisymmetric
//! parts).

// Index loops over directions and axes read like the equations they implement.
#![allow(clippy::needless_range_loop)]

/// Number of discrete velocities.
pub const Q: usize = 19;

/// Discrete velocities c_i (lattice units).
pub const C: [[i32; 3]; Q] = [
    [0, 0, 0],
    [1, 0, 0],
    [-1, 0, 0],
    [0, 1, 0],
    [0, -1, 0],
    [0, 0, 1],
    [0, 0, -1],
    [1, 1, 0],
    [-1, -1, 0],
    [1, -1, 0],
    [-1, 1, 0],
    [1, 0, 1],
    [-1, 0, -1],
    [1, 0, -1],
    [-1, 0, 1],
    [0, 1, 1],
    [0, -1, -1],
    [0, 1, -1],
    [0, -1, 1],
];

/// Lattice weights w_i: 1/3 for rest, 1/18 for the 6 axis velocities, 1/36 for the 12 diagonals.
pub const W: [f64; Q] = [
    1.0 / 3.0,
    1.0 / 18.0,
    1.0 / 18.0,
    1.0 / 18.0,
    1.0 / 18.0,
    1.0 / 18.0,
    1.0 / 18.0,
    1.0 / 36.0,
    1.0 / 36.0,
    1.0 / 36.0,
    1.0 / 36.0,
    1.0 / 36.0,
    1.0 / 36.0,
    1.0 / 36.0,
    1.0 / 36.0,
    1.0 / 36.0,
    1.0 / 36.0,
    1.0 / 36.0,
    1.0 / 36.0,
];

/// Opposite direction: `C[OPP[i]] = -C[i]`.
pub const OPP: [usize; Q] = [
    0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15, 18, 17,
];

/// Speed of sound squared, c_s^2 = 1/3.
pub const CS2: f64 = 1.0 / 3.0;

/// Velocities as f64, for the kernels.
pub const CF: [[f64; 3]; Q] = {
    let mut out = [[0.0; 3]; Q];
    let mut i = 0;
    while i < Q {
        out[i] = [C[i][0] as f64, C[i][1] as f64, C[i][2] as f64];
        i += 1;
    }
    out
};

/// Second-order equilibrium f_i^eq(rho, u) = w_i rho (1 + 3 c.u + 9/2 (c.u)^2 - 3/2 u^2)
/// (Krüger et al. 2017, eq. 3.54).
#[inline(always)]
pub fn equilibrium(i: usize, rho: f64, u: [f64; 3]) -> f64 {
    let cu = CF[i][0] * u[0] + CF[i][1] * u[1] + CF[i][2] * u[2];
    let uu = u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
    W[i] * rho * (1.0 + 3.0 * cu + 4.5 * cu * cu - 1.5 * uu)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_of_the_weights() {
        let mut s0 = 0.0;
        let mut s2 = [[0.0; 3]; 3];
        for i in 0..Q {
            s0 += W[i];
            for a in 0..3 {
                assert_eq!(C[OPP[i]][a], -C[i][a]);
                for b in 0..3 {
                    s2[a][b] += W[i] * CF[i][a] * CF[i][b];
                }
            }
        }
        assert!((s0 - 1.0).abs() < 1e-15);
        for a in 0..3 {
            for b in 0..3 {
                let want = if a == b { CS2 } else { 0.0 };
                assert!((s2[a][b] - want).abs() < 1e-15);
            }
        }
    }
}
