//! One-page Markdown summary of a column collapse, from its series and final grain positions,
//! next to the paper's values (Yang, Jing, Kwok & Sobral; docs/validation.md, "The paper's column
//! collapse").
//!
//! Definitions (all over plain data, no physics):
//! - final runout: the last value of `runout` (L/L_i); the final runout distance is its advance
//!   over the first value, (L - L_i)/L_i, the quantity the paper's Fig. 3a reports (1.45 loose,
//!   1.19 dense; why it must be this and not L/L_i: docs/accuracy.md, "What the paper's runout
//!   measures").
//! - time to 95 %: the runout distance is the front's advance L - L_i (as in the column-collapse
//!   literature, e.g. Lube et al. 2005); t95 is the first time after which (L - L_i) stays at
//!   or above 95 % of its final value, interpolated linearly between samples. Robust to a front
//!   that jitters before it settles.
//! - mean excess pore pressure over [t0, t1]: the time average (trapezoidal rule, with the
//!   series interpolated at the window ends) of `pore_pressure_0`, in Pa.
//! - deposit shape: the grains are binned in x (bins of `bin_width_m`, 2 d by default), the
//!   surface height in a bin is the highest grain top (y + r) in it; the height at the left wall
//!   is that of the first bin; the slope is the least-squares slope of the surface over the
//!   bins whose height lies between 10 % and 90 % of the wall height (the sloping face); the
//!   plateau length is the distance from the wall over which the surface stays above 95 % of the
//!   wall height. A triangular deposit (paper: loose) has almost no plateau, a trapezoidal one
//!   (paper: dense) a plateau of several grain diameters.

use std::fmt::Write as _;

/// The paper's results for one case.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PaperReference {
    /// "loose" or "dense".
    pub case: &'static str,
    /// Final normalised runout distance (L - L_i)/L_i read from Fig. 3a. The paper calls it
    /// "the runout distance, normalized by the initial column length"; a triangular deposit no
    /// taller than the 20 mm column that held the column's grains could not end at L = 1.45 L_i
    /// (docs/accuracy.md), so it is the advance beyond the gate, as in Lube et al. (2005).
    pub final_runout_distance: f64,
    /// Sign of the excess pore pressure after 0.4 s (+1 loose, -1 dense).
    pub late_pressure_sign: f64,
    /// Final deposit shape in words.
    pub deposit_shape: &'static str,
    /// Initial packing fraction.
    pub packing_fraction: f64,
}

impl PaperReference {
    /// Loose column: phi_i = 0.565, final runout about 1.45, positive pore pressure (after a
    /// short negative dip before 0.4 s), triangular deposit.
    pub const LOOSE: Self = Self {
        case: "loose",
        final_runout_distance: 1.45,
        late_pressure_sign: 1.0,
        deposit_shape: "triangular",
        packing_fraction: 0.565,
    };
    /// Dense column: phi_i = 0.621, final runout about 1.19, negative pore pressure,
    /// trapezoidal deposit.
    pub const DENSE: Self = Self {
        case: "dense",
        final_runout_distance: 1.19,
        late_pressure_sign: -1.0,
        deposit_shape: "trapezoidal",
        packing_fraction: 0.621,
    };
}

/// Last value of a series (NaN when empty).
pub fn final_value(values: &[f64]) -> f64 {
    values.last().copied().unwrap_or(f64::NAN)
}

/// First time after which `values - baseline` stays at or above `fraction` of its final value,
/// linearly interpolated between samples. `None` when the series is empty, lengths differ or the
/// final advance is not positive.
pub fn time_to_fraction(
    time_s: &[f64],
    values: &[f64],
    baseline: f64,
    fraction: f64,
) -> Option<f64> {
    if time_s.len() != values.len() || values.is_empty() {
        return None;
    }
    let final_adv = final_value(values) - baseline;
    if final_adv.is_nan() || final_adv <= 0.0 {
        return None;
    }
    let thr = baseline + fraction * final_adv;
    // Last sample below the threshold; the crossing is between it and the next one.
    match values.iter().rposition(|&v| v < thr) {
        None => Some(time_s[0]),
        Some(k) if k + 1 == values.len() => None,
        Some(k) => {
            let (t0, t1, v0, v1) = (time_s[k], time_s[k + 1], values[k], values[k + 1]);
            Some(t0 + (thr - v0) / (v1 - v0) * (t1 - t0))
        }
    }
}

/// `values` at time `t`, linearly interpolated between samples (`time_s` increasing, not
/// empty); clamped to the first and last value outside the series.
pub fn interp(time_s: &[f64], values: &[f64], t: f64) -> f64 {
    let k = time_s.partition_point(|&x| x < t);
    if k == 0 {
        return values[0];
    }
    if k == time_s.len() {
        return values[k - 1];
    }
    let (t0, t1) = (time_s[k - 1], time_s[k]);
    if t1 == t0 {
        return values[k];
    }
    values[k - 1] + (values[k] - values[k - 1]) * (t - t0) / (t1 - t0)
}

/// Time average of `values` over [t0, t1] by the trapezoidal rule, interpolating linearly at
/// the ends of the window; the window is clipped to the series. `None` when it is empty.
pub fn window_mean(time_s: &[f64], values: &[f64], t0: f64, t1: f64) -> Option<f64> {
    if time_s.len() != values.len() || time_s.len() < 2 {
        return None;
    }
    let a = t0.max(time_s[0]);
    let b = t1.min(time_s[time_s.len() - 1]);
    if b <= a {
        return None;
    }
    let mut pts = vec![(a, interp(time_s, values, a))];
    pts.extend(
        time_s
            .iter()
            .zip(values)
            .filter(|(t, _)| **t > a && **t < b)
            .map(|(t, v)| (*t, *v)),
    );
    pts.push((b, interp(time_s, values, b)));
    let integral: f64 = pts
        .windows(2)
        .map(|w| 0.5 * (w[0].1 + w[1].1) * (w[1].0 - w[0].0))
        .sum();
    Some(integral / (b - a))
}

/// Final grain positions for the deposit shape.
#[derive(Clone, Copy, Debug)]
pub struct Deposit<'a> {
    /// Centre x (m).
    pub x_m: &'a [f64],
    /// Centre y (m), measured from the bed.
    pub y_m: &'a [f64],
    /// Diameter (m).
    pub diameter_m: &'a [f64],
    /// x of the left wall (m).
    pub wall_x_m: f64,
    /// Width of the x bins of the surface profile (m), 2 d is a good choice.
    pub bin_width_m: f64,
}

/// Shape of a deposit (see the module notes for the definitions).
#[derive(Clone, Debug, PartialEq)]
pub struct DepositShape {
    /// Surface height in the bin at the wall (m).
    pub wall_height_m: f64,
    /// Least-squares slope dh/dx of the sloping face (negative when the surface falls away from
    /// the wall); NaN with fewer than two bins on the face.
    pub slope: f64,
    /// Distance from the wall over which the surface stays above 95 % of the wall height (m).
    pub plateau_length_m: f64,
    /// Surface profile: (bin centre x (m), height (m)); empty bins have height 0.
    pub profile: Vec<(f64, f64)>,
}

/// Surface profile, wall height, slope and plateau of a deposit. `None` with no grains or a
/// non-positive bin width.
pub fn deposit_shape(d: &Deposit<'_>) -> Option<DepositShape> {
    let n = d.x_m.len();
    if n == 0
        || d.y_m.len() != n
        || d.diameter_m.len() != n
        || d.bin_width_m.is_nan()
        || d.bin_width_m <= 0.0
    {
        return None;
    }
    let x_max = d
        .x_m
        .iter()
        .zip(d.diameter_m)
        .map(|(x, dm)| x + 0.5 * dm)
        .fold(f64::MIN, f64::max);
    let nbins = (((x_max - d.wall_x_m) / d.bin_width_m).ceil() as usize).max(1);
    let mut h = vec![0.0f64; nbins];
    for i in 0..n {
        let b = ((d.x_m[i] - d.wall_x_m) / d.bin_width_m).floor();
        if b >= 0.0 && (b as usize) < nbins {
            let top = d.y_m[i] + 0.5 * d.diameter_m[i];
            h[b as usize] = h[b as usize].max(top);
        }
    }
    let profile: Vec<(f64, f64)> = h
        .iter()
        .enumerate()
        .map(|(b, &hb)| (d.wall_x_m + (b as f64 + 0.5) * d.bin_width_m, hb))
        .collect();
    let h_wall = h[0];
    let plateau_bins = h.iter().take_while(|&&hb| hb >= 0.95 * h_wall).count();
    let face: Vec<(f64, f64)> = profile
        .iter()
        .copied()
        .filter(|&(_, hb)| hb >= 0.1 * h_wall && hb <= 0.9 * h_wall)
        .collect();
    let slope = if face.len() >= 2 {
        let m = face.len() as f64;
        let mx = face.iter().map(|p| p.0).sum::<f64>() / m;
        let my = face.iter().map(|p| p.1).sum::<f64>() / m;
        let sxy: f64 = face.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
        let sxx: f64 = face.iter().map(|p| (p.0 - mx) * (p.0 - mx)).sum();
        sxy / sxx
    } else {
        f64::NAN
    };
    Some(DepositShape {
        wall_height_m: h_wall,
        slope,
        plateau_length_m: plateau_bins as f64 * d.bin_width_m,
        profile,
    })
}

impl DepositShape {
    /// "trapezoidal" when the flat top is longer than a sloping face alone gives (the 95 % band
    /// reaches 0.05 h / |slope| from the wall, plus two bins of rasterisation), "triangular"
    /// otherwise, "undetermined" without a slope.
    pub fn classify(&self, bin_width_m: f64) -> &'static str {
        if !self.slope.is_finite() || self.slope >= 0.0 {
            return "undetermined";
        }
        let band = 0.05 * self.wall_height_m / -self.slope + 2.0 * bin_width_m;
        if self.plateau_length_m > band {
            "trapezoidal"
        } else {
            "triangular"
        }
    }
}

/// The numbers of a collapse summary.
#[derive(Clone, Debug, PartialEq)]
pub struct CollapseSummary {
    /// Final runout L/L_i.
    pub final_runout: f64,
    /// Final runout distance (L - L_i)/L_i: `final_runout` less the first runout value.
    pub final_runout_distance: f64,
    /// Final front x (m), when known.
    pub final_front_x_m: Option<f64>,
    /// Time to 95 % of the final runout distance (s).
    pub t95_s: Option<f64>,
    /// Mean excess pore pressure over [0, split] (Pa).
    pub mean_pressure_early_pa: Option<f64>,
    /// Mean excess pore pressure over [split, end] (Pa).
    pub mean_pressure_late_pa: Option<f64>,
    /// The split time of the two pressure windows (s), 0.4 in the paper.
    pub split_time_s: f64,
    /// End time of the series (s).
    pub end_time_s: f64,
    /// Runout L/L_i at 0.08 s and 0.2 s (the paper's first snapshot, and the early flow).
    pub runout_at_s: Vec<(f64, f64)>,
    /// Final runout distance by each other front definition: (column name, value).
    pub runout_distance_by_front: Vec<(String, f64)>,
    /// Smallest and largest excess pore pressure (Pa).
    pub pressure_range_pa: Option<(f64, f64)>,
    /// Share of grains with xy-displacement <= d (the paper's Fig. 2 black class) at each of
    /// the snapshot times: (time, share).
    pub immobile_share_at_s: Vec<(f64, f64)>,
    /// Angle of the sloping face (deg) at 0.08 s.
    pub face_angle_early_deg: Option<f64>,
    /// Deposit shape, when grain positions were given.
    pub deposit: Option<DepositShape>,
    /// Its classification ([`DepositShape::classify`]).
    pub deposit_class: Option<&'static str>,
}

/// Inputs of [`summarize`]: columns of the series (equal lengths).
#[derive(Clone, Copy, Debug)]
pub struct CollapseSeries<'a> {
    /// Time (s).
    pub time_s: &'a [f64],
    /// Runout L/L_i.
    pub runout: &'a [f64],
    /// Front x (m), optional.
    pub front_x_m: Option<&'a [f64]>,
    /// Excess pore pressure at the paper's probe (Pa), optional.
    pub pore_pressure_pa: Option<&'a [f64]>,
    /// L_i (m), for the other front definitions.
    pub runout_length_m: f64,
    /// The other front definitions (column name, x in m).
    pub other_fronts_m: &'a [(String, Vec<f64>)],
    /// The share of grains that moved at most one diameter (Fig. 2 black class), optional.
    pub immobile_share: Option<&'a [f64]>,
    /// Angle of the deposit face (deg), optional.
    pub face_angle_deg: Option<&'a [f64]>,
}

/// The paper's Fig. 2 snapshot times (s).
pub const SNAPSHOT_TIMES_S: [f64; 5] = [0.08, 0.224, 0.384, 0.624, 1.904];

/// `values` at `t` when the series reaches that time (NaN samples skipped).
/// The samples whose value is finite (a probe with no fluid node writes NaN), as (times,
/// values).
fn finite_samples(time_s: &[f64], values: &[f64]) -> (Vec<f64>, Vec<f64>) {
    time_s
        .iter()
        .zip(values)
        .filter(|(_, v)| v.is_finite())
        .map(|(t, v)| (*t, *v))
        .unzip()
}

fn at_time(time_s: &[f64], values: &[f64], t: f64) -> Option<f64> {
    let end = *time_s.last()?;
    if t > end + 1e-9 || time_s.len() != values.len() {
        return None;
    }
    let (ts, vs) = finite_samples(time_s, values);
    (!ts.is_empty()).then(|| interp(&ts, &vs, t))
}

/// Compute the summary numbers. The runout distance baseline is the first runout value (1 for
/// a column that starts at L_i); `split_time_s` is 0.4 s in the paper.
pub fn summarize(
    s: &CollapseSeries<'_>,
    deposit: Option<&Deposit<'_>>,
    split_time_s: f64,
) -> CollapseSummary {
    let end = final_value(s.time_s);
    let baseline = s.runout.first().copied().unwrap_or(f64::NAN);
    let finite = |v: &[f64]| finite_samples(s.time_s, v);
    let (early, late) = match s.pore_pressure_pa {
        Some(p) => {
            let (t, v) = finite(p);
            (
                window_mean(&t, &v, 0.0, split_time_s),
                window_mean(&t, &v, split_time_s, end),
            )
        }
        None => (None, None),
    };
    let pressure_range_pa = s.pore_pressure_pa.and_then(|p| {
        let (_, v) = finite(p);
        (!v.is_empty()).then(|| {
            (
                v.iter().copied().fold(f64::INFINITY, f64::min),
                v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            )
        })
    });
    let runout_distance_by_front = s
        .other_fronts_m
        .iter()
        .filter(|(_, x)| !x.is_empty())
        .map(|(name, x)| (name.clone(), (final_value(x) - x[0]) / s.runout_length_m))
        .collect();
    let runout_at_s = [0.08, 0.2]
        .iter()
        .filter_map(|&t| at_time(s.time_s, s.runout, t).map(|v| (t, v)))
        .collect();
    let immobile_share_at_s = s.immobile_share.map_or(Vec::new(), |v| {
        SNAPSHOT_TIMES_S
            .iter()
            .filter_map(|&t| at_time(s.time_s, v, t).map(|x| (t, x)))
            .collect()
    });
    let face_angle_early_deg = s.face_angle_deg.and_then(|v| at_time(s.time_s, v, 0.08));
    CollapseSummary {
        runout_at_s,
        runout_distance_by_front,
        pressure_range_pa,
        immobile_share_at_s,
        face_angle_early_deg,
        final_runout: final_value(s.runout),
        final_runout_distance: final_value(s.runout) - baseline,
        final_front_x_m: s.front_x_m.map(final_value),
        t95_s: time_to_fraction(s.time_s, s.runout, baseline, 0.95),
        mean_pressure_early_pa: early,
        mean_pressure_late_pa: late,
        split_time_s,
        end_time_s: end,
        deposit_class: deposit.and_then(|d| deposit_shape(d).map(|s| s.classify(d.bin_width_m))),
        deposit: deposit.and_then(deposit_shape),
    }
}

fn opt(v: Option<f64>, prec: usize) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.prec$}"),
        _ => "n/a".into(),
    }
}

fn sign_word(v: f64) -> &'static str {
    if v > 0.0 {
        "positive"
    } else if v < 0.0 {
        "negative"
    } else {
        "zero"
    }
}

/// The one-page Markdown summary of run `run_name`, with the paper's values alongside when
/// `paper` is given.
pub fn summary_markdown(
    run_name: &str,
    s: &CollapseSummary,
    paper: Option<&PaperReference>,
) -> String {
    // `writeln!` into a `String` cannot fail, so its `Ok(())` is dropped throughout.
    let mut m = String::new();
    let _ = writeln!(m, "# Collapse summary: {run_name}\n");
    if let Some(p) = paper {
        let _ = writeln!(
            m,
            "Compared with the paper's {} case (Yang, Jing, Kwok & Sobral; initial packing fraction {}).\n",
            p.case, p.packing_fraction
        );
    }
    let _ = writeln!(m, "Simulated time: {:.4} s.\n", s.end_time_s);
    let _ = writeln!(m, "| quantity | this run | paper |\n|---|---|---|");
    let pv = |f: &dyn Fn(&PaperReference) -> String| paper.map(f).unwrap_or_else(|| "-".into());
    let _ = writeln!(
        m,
        "| final runout distance (L - L_i)/L_i | {:.3} | {} |",
        s.final_runout_distance,
        pv(&|p| format!("{:.2}", p.final_runout_distance))
    );
    let _ = writeln!(
        m,
        "| final runout L/L_i | {:.3} | {} |",
        s.final_runout,
        pv(&|p| format!("{:.2}", 1.0 + p.final_runout_distance))
    );
    if !s.runout_distance_by_front.is_empty() {
        let band: Vec<String> = s
            .runout_distance_by_front
            .iter()
            .map(|(n, v)| format!("{n} {v:.3}"))
            .collect();
        let _ = writeln!(
            m,
            "| final runout distance by the other front definitions | {} | not stated |",
            band.join(", ")
        );
    }
    if let Some(fx) = s.final_front_x_m {
        let _ = writeln!(m, "| final front x (mm) | {:.2} | - |", fx * 1e3);
    }
    for (t, v) in &s.runout_at_s {
        let _ = writeln!(m, "| runout L/L_i at {t} s | {v:.3} | - |");
    }
    if let Some(a) = s.face_angle_early_deg {
        let _ = writeln!(
            m,
            "| face angle at 0.08 s (deg) | {a:.1} | {} |",
            pv(&|p| if p.late_pressure_sign < 0.0 {
                "rectangular (90)".into()
            } else {
                "-".into()
            })
        );
    }
    if !s.immobile_share_at_s.is_empty() {
        let times: Vec<String> = s
            .immobile_share_at_s
            .iter()
            .map(|(t, _)| format!("{t}"))
            .collect();
        let vals: Vec<String> = s
            .immobile_share_at_s
            .iter()
            .map(|(_, v)| format!("{v:.2}"))
            .collect();
        let _ = writeln!(
            m,
            "| share of grains moved <= d (Fig. 2 black) at {} s | {} | Fig. 2 |",
            times.join(" / "),
            vals.join(" / ")
        );
    }
    let _ = writeln!(
        m,
        "| time to 95 % of the runout distance (s) | {} | not stated |",
        opt(s.t95_s, 3)
    );
    let early_label = format!("mean excess pore pressure 0-{} s (Pa)", s.split_time_s);
    let late_label = format!(
        "mean excess pore pressure {}-{:.3} s (Pa)",
        s.split_time_s, s.end_time_s
    );
    let _ = writeln!(
        m,
        "| {early_label} | {} | {} |",
        opt(s.mean_pressure_early_pa, 3),
        pv(&|p| if p.late_pressure_sign > 0.0 {
            "short negative dip".into()
        } else {
            "negative".into()
        })
    );
    let _ = writeln!(
        m,
        "| {late_label} | {} | {} |",
        opt(s.mean_pressure_late_pa, 3),
        pv(&|p| sign_word(p.late_pressure_sign).into())
    );
    if let Some((lo, hi)) = s.pressure_range_pa {
        let _ = writeln!(
            m,
            "| excess pore pressure, smallest / largest (Pa) | {lo:.2} / {hi:.2} | - |"
        );
    }
    if let Some(d) = &s.deposit {
        let _ = writeln!(
            m,
            "| deposit height at the left wall (mm) | {:.2} | - |",
            d.wall_height_m * 1e3
        );
        let angle = (-d.slope).atan().to_degrees();
        let _ = writeln!(
            m,
            "| slope of the deposit face dh/dx | {} ({} deg) | - |",
            opt(Some(d.slope), 3),
            opt(Some(angle), 1)
        );
        let _ = writeln!(
            m,
            "| flat top from the wall (mm) | {:.2} | - |",
            d.plateau_length_m * 1e3
        );
        let _ = writeln!(
            m,
            "| deposit shape | {} | {} |",
            s.deposit_class.unwrap_or("n/a"),
            pv(&|p| p.deposit_shape.into())
        );
    }
    m.push('\n');
    if let Some(p) = paper {
        let mut checks = Vec::new();
        if let Some(late) = s.mean_pressure_late_pa {
            let ok = late * p.late_pressure_sign > 0.0;
            checks.push(format!(
                "- late excess pore pressure is {} ({}), paper: {}",
                sign_word(late),
                if ok { "agrees" } else { "differs" },
                sign_word(p.late_pressure_sign)
            ));
        }
        let rel = (s.final_runout_distance - p.final_runout_distance) / p.final_runout_distance;
        checks.push(format!(
            "- final runout distance differs from the paper's by {:+.1} %",
            100.0 * rel
        ));
        let _ = writeln!(m, "{}\n", checks.join("\n"));
    }
    m.push_str(
        "Definitions: runout = x_front / L_i, runout distance = (x_front - L_i) / L_i (the paper's \
         Fig. 3a quantity); t95 = first time after which L - L_i stays above 95 % of \
         its final value; the front is where the deposit's thickness falls below one diameter, the \
         other definitions (99th percentile of the leading edges, gap rule, foremost grain) give the \
         band (docs/observables.md); pressures are time averages at probe 0 against the reference \
         probe, over the rows where it read fluid nodes; deposit height = highest grain top \
         in the bin at the wall; slope = least-squares fit of the surface between 10 % and 90 % of the \
         wall height; flat top = distance over which the surface stays above 95 % of the wall height.\n",
    );
    m
}
