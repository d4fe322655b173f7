//! Viscosity from decaying flows converges at second order in 1/N (docs/validation.md,
//! "Decaying shear wave and Taylor-Green vortex"):
//! a shear wave u_x = U sin(k y) (decay exp(-nu k^2 t)) and a 2-D Taylor-Green vortex
//! (decay exp(-2 nu k^2 t)), N = 16, 32, 64, tau = 0.6 and 0.8, BGK, f64.

use crate::common;
use common::decay::viscosity_error;
use lbdem::lbm::Precision;

fn check_order(tau: f64, tgv: bool) {
    let e: Vec<f64> = [16, 32, 64]
        .iter()
        .map(|&n| viscosity_error(n, tau, tgv, Precision::F64))
        .collect();
    let o1 = (e[0] / e[1]).log2();
    let o2 = (e[1] / e[2]).log2();
    println!("tgv {tgv} tau {tau}: errors {e:?}, orders {o1:.3} {o2:.3}");
    assert!(
        (o1 - 2.0).abs() < 0.2 && (o2 - 2.0).abs() < 0.2,
        "tau {tau}: errors {e:?}, orders {o1} {o2}"
    );
    assert!(e[0] < 0.1, "error at N = 16 too large: {}", e[0]);
}

#[test]
fn shear_wave_second_order_tau_0_6() {
    check_order(0.6, false);
}

#[test]
fn shear_wave_second_order_tau_0_8() {
    check_order(0.8, false);
}

#[test]
fn taylor_green_second_order_tau_0_6() {
    check_order(0.6, true);
}

#[test]
fn taylor_green_second_order_tau_0_8() {
    check_order(0.8, true);
}
