//! Collapse summary against analytic answers: t95 of an exponential approach to 1.45, time
//! means of a sine, and the height, slope and flat top of synthetic triangular and trapezoidal
//! deposits.

use lbdem::output::summary::{
    deposit_shape, summarize, summary_markdown, time_to_fraction, window_mean, CollapseSeries,
    Deposit, PaperReference,
};

const DT: f64 = 0.004; // the paper's job writes its series every 4 ms
const END: f64 = 1.904;

fn times() -> Vec<f64> {
    (0..=(END / DT).round() as usize)
        .map(|i| i as f64 * DT)
        .collect()
}

/// r(t) = 1.45 - 0.45 exp(-t/T): L - L_i approaches 0.45 L_i.
fn exp_runout(t: &[f64], tau_s: f64) -> Vec<f64> {
    t.iter().map(|t| 1.45 - 0.45 * (-t / tau_s).exp()).collect()
}

#[test]
fn t95_of_an_exponential_approach() {
    let t = times();
    for tau_s in [0.1, 0.2, 0.35] {
        let r = exp_runout(&t, tau_s);
        // 95 % of the final advance a_f = 0.45 (1 - e^{-END/T}):
        // 0.45 (1 - e^{-t/T}) = 0.95 a_f  =>  t = -T ln(1 - 0.95 (1 - e^{-END/T})).
        let want = -tau_s * (1.0 - 0.95 * (1.0 - (-END / tau_s).exp())).ln();
        let got = time_to_fraction(&t, &r, 1.0, 0.95).unwrap();
        // Linear interpolation of a convex curve: error ~ DT^2 / (8 T) <= 2e-5 s.
        assert!((got - want).abs() < 1e-4, "T {tau_s}: t95 {got} vs {want}");
        // About T ln 20 when the run is long compared with T.
        if tau_s < 0.3 {
            assert!((got - tau_s * 20f64.ln()).abs() < 0.01 * tau_s);
        }
    }
}

#[test]
fn t95_takes_the_last_crossing_of_a_jittering_front() {
    let t = times();
    let mut r = exp_runout(&t, 0.2);
    // A grain jumps ahead at 0.3 s and falls back: the front passes the threshold early, once.
    let k = (0.3 / DT) as usize;
    r[k] = 1.44;
    let got = time_to_fraction(&t, &r, 1.0, 0.95).unwrap();
    assert!(got > 0.55, "t95 {got} taken from the jump");
    // No advance at all: undefined.
    let flat = vec![1.0; t.len()];
    assert_eq!(time_to_fraction(&t, &flat, 1.0, 0.95), None);
}

#[test]
fn window_means_of_known_functions() {
    let t = times();
    // p = 3 + 10 sin(2 pi t / 0.8): mean over [0, 0.4] is 3 + 20/pi, over [0.4, 1.6] it is 3 - 20/(3 pi).
    let p: Vec<f64> = t
        .iter()
        .map(|t| 3.0 + 10.0 * (2.0 * std::f64::consts::PI * t / 0.8).sin())
        .collect();
    let early = window_mean(&t, &p, 0.0, 0.4).unwrap();
    let late = window_mean(&t, &p, 0.4, 1.6).unwrap();
    // Trapezoidal rule: error = DT^2 mean(p'') / 12; over [0, 0.4] mean(p'') = -617 (2/pi) gives
    // 5.2e-4 Pa, over [0.4, 1.6] a third of that.
    assert!(
        (early - (3.0 + 20.0 / std::f64::consts::PI)).abs() < 1e-3,
        "{early}"
    );
    assert!(
        (late - (3.0 - 20.0 / (3.0 * std::f64::consts::PI))).abs() < 1e-3,
        "{late}"
    );
    // A linear function is integrated exactly, also with window ends between samples.
    let lin: Vec<f64> = t.iter().map(|t| 2.0 * t - 1.0).collect();
    let m = window_mean(&t, &lin, 0.1013, 1.0007).unwrap();
    assert!(
        (m - (2.0 * 0.5 * (0.1013 + 1.0007) - 1.0)).abs() < 1e-12,
        "{m}"
    );
    // The window is clipped to the series, and an empty one is None.
    assert!((window_mean(&t, &lin, 1.0, 99.0).unwrap() - (1.0 + END - 1.0)).abs() < 1e-12);
    assert_eq!(window_mean(&t, &lin, 3.0, 4.0), None);
}

/// Grains on a square lattice of spacing d under the surface h(x) (tops below it).
fn deposit_under(h: impl Fn(f64) -> f64, d: f64, x_end: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let (mut x, mut y, mut dm) = (vec![], vec![], vec![]);
    let mut i = 0;
    while (i as f64 + 0.5) * d < x_end {
        let xc = (i as f64 + 0.5) * d;
        let mut j = 0;
        while (j as f64 + 1.0) * d <= h(xc) {
            x.push(xc);
            y.push((j as f64 + 0.5) * d);
            dm.push(d);
            j += 1;
        }
        i += 1;
    }
    (x, y, dm)
}

#[test]
fn deposit_height_slope_and_flat_top() {
    let d = 0.8e-3;
    // Triangle: 20 mm at the wall down to 0 at 35 mm, slope -4/7.
    let tri = |x: f64| 20e-3 * (1.0 - x / 35e-3);
    let (x, y, dm) = deposit_under(tri, d, 35e-3);
    let s = deposit_shape(&Deposit {
        x_m: &x,
        y_m: &y,
        diameter_m: &dm,
        wall_x_m: 0.0,
        bin_width_m: 2.0 * d,
    })
    .unwrap();
    // The lattice sits below the surface by less than one grain.
    assert!(
        (s.wall_height_m - 20e-3).abs() < 1.5 * d,
        "wall height {}",
        s.wall_height_m
    );
    assert!(
        (s.slope + 4.0 / 7.0).abs() < 0.05 * 4.0 / 7.0,
        "slope {}",
        s.slope
    );
    // The 95 % band reaches 0.05 h / |slope| from the wall on any slope, plus one bin.
    let band = |h: f64, slope: f64| 0.05 * h / slope + 2.0 * d;
    assert!(
        s.plateau_length_m <= band(20e-3, 4.0 / 7.0),
        "triangle plateau {}",
        s.plateau_length_m
    );
    assert_eq!(s.classify(2.0 * d), "triangular");

    // Trapezoid: flat at 16 mm up to 12 mm from the wall, then down to 0 at 40 mm.
    let trap = |x: f64| {
        if x < 12e-3 {
            16e-3
        } else {
            16e-3 * (1.0 - (x - 12e-3) / 28e-3)
        }
    };
    let (x, y, dm) = deposit_under(trap, d, 40e-3);
    let s = deposit_shape(&Deposit {
        x_m: &x,
        y_m: &y,
        diameter_m: &dm,
        wall_x_m: 0.0,
        bin_width_m: 2.0 * d,
    })
    .unwrap();
    assert!((s.wall_height_m - 16e-3).abs() < 1.5 * d);
    assert!(
        (s.slope + 16.0 / 28.0).abs() < 0.05 * 16.0 / 28.0,
        "slope {}",
        s.slope
    );
    let p = s.plateau_length_m;
    assert!(
        p >= 12e-3 - 2.0 * d && p <= 12e-3 + band(16e-3, 16.0 / 28.0),
        "plateau {p}"
    );
    assert!(s.profile.len() >= 20);
    assert_eq!(s.classify(2.0 * d), "trapezoidal");

    assert!(deposit_shape(&Deposit {
        x_m: &[],
        y_m: &[],
        diameter_m: &[],
        wall_x_m: 0.0,
        bin_width_m: d
    })
    .is_none());
}

#[test]
fn summary_of_synthetic_loose_and_dense_collapses() {
    let t = times();
    let d = 0.8e-3;
    // Loose: fast runout to 1.45, negative dip before 0.4 s, then positive (the paper's Fig. 3b).
    let r_loose = exp_runout(&t, 0.15);
    let front: Vec<f64> = r_loose.iter().map(|r| r * 25e-3).collect();
    let p_loose: Vec<f64> = t
        .iter()
        .map(|&t| if t < 0.4 { -5.0 } else { 8.0 })
        .collect();
    let tri = |x: f64| 20e-3 * (1.0 - x / 36e-3);
    let (x, y, dm) = deposit_under(tri, d, 36e-3);
    let dep = Deposit {
        x_m: &x,
        y_m: &y,
        diameter_m: &dm,
        wall_x_m: 0.0,
        bin_width_m: 2.0 * d,
    };
    let s = summarize(
        &CollapseSeries {
            time_s: &t,
            runout: &r_loose,
            front_x_m: Some(&front),
            pore_pressure_pa: Some(&p_loose),
            runout_length_m: 0.025,
            other_fronts_m: &[],
            immobile_share: None,
            face_angle_deg: None,
        },
        Some(&dep),
        0.4,
    );
    assert_eq!(s.final_runout, *r_loose.last().unwrap());
    assert!((s.t95_s.unwrap() - 0.15 * 20f64.ln()).abs() < 1e-3);
    // The step sits between samples 0.4 - DT and 0.4: the early mean is -5 up to the ramp.
    assert!((s.mean_pressure_early_pa.unwrap() + 5.0).abs() < 13.0 * DT / 0.4);
    assert!((s.mean_pressure_late_pa.unwrap() - 8.0).abs() < 1e-12);
    assert_eq!(s.end_time_s, t[t.len() - 1]);
    let md = summary_markdown("collapse-loose", &s, Some(&PaperReference::LOOSE));
    assert!(md.starts_with("# Collapse summary: collapse-loose"));
    // The series rises from 1 to 1.45: a runout distance of 0.45, against the paper's 1.45
    // (its Fig. 3a quantity, (L - L_i)/L_i), whose L/L_i is 2.45.
    assert_eq!(
        s.final_runout_distance,
        r_loose.last().unwrap() - r_loose[0]
    );
    assert!((s.final_runout_distance - 0.45).abs() < 1e-4);
    assert!(md.contains("| final runout L/L_i | 1.450 | 2.45 |"), "{md}");
    assert!(
        md.contains("| final runout distance (L - L_i)/L_i | 0.450 | 1.45 |"),
        "{md}"
    );
    assert!(
        md.contains("final runout distance differs from the paper's by -69.0 %"),
        "{md}"
    );
    assert!(
        md.contains("late excess pore pressure is positive (agrees)"),
        "{md}"
    );
    assert!(
        md.contains("| deposit shape | triangular | triangular |"),
        "{md}"
    );
    assert!(md.lines().count() < 40, "one page");

    // Dense with a loose-like (positive) late pressure: the summary says it differs.
    let r_dense: Vec<f64> = t
        .iter()
        .map(|t| 1.0 + 0.19 * (1.0 - (-t / 0.4).exp()))
        .collect();
    let s = summarize(
        &CollapseSeries {
            time_s: &t,
            runout: &r_dense,
            front_x_m: None,
            pore_pressure_pa: Some(&p_loose),
            runout_length_m: 0.025,
            other_fronts_m: &[],
            immobile_share: None,
            face_angle_deg: None,
        },
        None,
        0.4,
    );
    let md = summary_markdown("collapse-dense", &s, Some(&PaperReference::DENSE));
    assert!(
        md.contains("late excess pore pressure is positive (differs)"),
        "{md}"
    );
    assert!(md.contains("| 1.19 |"));
    // Without pressure or reference, it still writes a page.
    let s = summarize(
        &CollapseSeries {
            time_s: &t,
            runout: &r_dense,
            front_x_m: None,
            pore_pressure_pa: None,
            runout_length_m: 0.025,
            other_fronts_m: &[],
            immobile_share: None,
            face_angle_deg: None,
        },
        None,
        0.4,
    );
    assert!(s.mean_pressure_late_pa.is_none());
    assert!(summary_markdown("x", &s, None).contains("n/a"));
}
