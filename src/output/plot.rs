//! PNG figures drawn with plotters' bitmap backend and an embedded font.
//!
//! A fresh machine has no fonts, so DejaVu Sans (`assets/fonts/DejaVuSans.ttf`, Bitstream Vera
//! licence, redistributable; see `assets/fonts/LICENSE-DejaVu`) is compiled into the binary with
//! `include_bytes!` and registered with `plotters::style::register_font` as `sans-serif`.
//!
//! Figures (the paper's numbering):
//! - [`plot_runout`]: L/L_i against time for several runs, with optional horizontal reference
//!   lines (Fig. 3a; the paper's final runout distances 1.45 loose and 1.19 dense, i.e. L/L_i of
//!   2.45 and 2.19: docs/accuracy.md, "What the paper's runout measures").
//! - [`plot_pore_pressure`]: excess pore pressure against time for several runs (Fig. 3b).
//! - [`plot_snapshot`]: grains in the xy plane as filled circles of their true radius on equal
//!   axes, coloured by xy displacement in the paper's five bins (Fig. 2).
//! - [`plot_xy`]: a generic x-y figure, optionally log-log, with an optional Pareto front
//!   (benchmarks: error against cost).

use super::{OutputError, Result};
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// DejaVu Sans, embedded.
static FONT_TTF: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Register the embedded font as `sans-serif` (once per process).
pub fn ensure_font() -> Result<()> {
    static DONE: OnceLock<bool> = OnceLock::new();
    let ok = *DONE.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT_TTF).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(OutputError::Invalid(
            "embedded DejaVu Sans font failed to load".into(),
        ))
    }
}

/// One named curve: `x` and `y` of equal length.
#[derive(Clone, Copy, Debug)]
pub struct Curve<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Abscissae.
    pub x: &'a [f64],
    /// Ordinates.
    pub y: &'a [f64],
}

/// A horizontal reference line.
#[derive(Clone, Copy, Debug)]
pub struct RefLine<'a> {
    /// Legend label, e.g. "paper, loose (1.45)".
    pub label: &'a str,
    /// Ordinate.
    pub y: f64,
    /// Draw in the colour of this curve (by index); grey when `None`.
    pub color_of: Option<usize>,
}

/// Curve colours, in order (colour-blind-friendly Tableau-like palette).
const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

fn color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

fn plot_err(path: &Path) -> impl Fn(&dyn std::fmt::Display) -> OutputError + '_ {
    move |e| OutputError::Plot {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Options of a line figure.
#[derive(Clone, Copy, Debug)]
pub struct XyPlot<'a> {
    /// Figure title.
    pub title: &'a str,
    /// x-axis label.
    pub x_label: &'a str,
    /// y-axis label.
    pub y_label: &'a str,
    /// Logarithmic x axis (non-positive values are left out).
    pub log_x: bool,
    /// Logarithmic y axis (non-positive values are left out).
    pub log_y: bool,
    /// Draw markers at the data points (and no connecting lines when `lines` is false).
    pub markers: bool,
    /// Connect the points of each curve.
    pub lines: bool,
    /// Mark the Pareto front (smallest y for a given x and smaller) over all curves' points.
    pub pareto: bool,
    /// Legend in the lower right corner instead of the upper right.
    pub legend_bottom: bool,
}

impl Default for XyPlot<'_> {
    fn default() -> Self {
        Self {
            title: "",
            x_label: "x",
            y_label: "y",
            log_x: false,
            log_y: false,
            markers: false,
            lines: true,
            pareto: false,
            legend_bottom: false,
        }
    }
}

/// Indices of the Pareto-optimal points for minimising both x and y (cost and error): no other
/// point has x <= and y <= with one strict. Sorted by increasing x. Non-finite points are ignored.
pub fn pareto_front(x: &[f64], y: &[f64]) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..x.len().min(y.len()))
        .filter(|&i| x[i].is_finite() && y[i].is_finite())
        .collect();
    idx.sort_by(|&a, &b| x[a].total_cmp(&x[b]).then(y[a].total_cmp(&y[b])));
    let mut front = Vec::new();
    let mut best_y = f64::INFINITY;
    for i in idx {
        if y[i] < best_y {
            front.push(i);
            best_y = y[i];
        }
    }
    front
}

fn range_of(vals: impl Iterator<Item = f64>, log: bool) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite() && (!log || *v > 0.0)) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        return None;
    }
    Some(if log {
        let (a, b) = if hi / lo < 1.5 {
            (lo / 1.5, hi * 1.5)
        } else {
            (lo, hi)
        };
        (a / 1.15, b * 1.15)
    } else {
        let span = if hi > lo {
            hi - lo
        } else {
            lo.abs().max(1.0) * 0.1
        };
        (lo - 0.05 * span, hi + 0.05 * span)
    })
}

/// Draw a line figure with any combination of linear and log axes.
#[allow(clippy::too_many_arguments)]
fn draw_lines<X, Y>(
    root: &DrawingArea<BitMapBackend<'_>, Shift>,
    xs: X,
    ys: Y,
    opt: &XyPlot<'_>,
    curves: &[Curve<'_>],
    refs: &[RefLine<'_>],
    x_span: (f64, f64),
    path: &Path,
) -> Result<()>
where
    X: AsRangedCoord<Value = f64>,
    Y: AsRangedCoord<Value = f64>,
    X::CoordDescType: ValueFormatter<f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let e = plot_err(path);
    let mut chart = ChartBuilder::on(root)
        .caption(opt.title, ("sans-serif", 30))
        .margin(20)
        .x_label_area_size(60)
        .y_label_area_size(90)
        .build_cartesian_2d(xs, ys)
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc(opt.x_label)
        .y_desc(opt.y_label)
        .label_style(("sans-serif", 18))
        .axis_desc_style(("sans-serif", 22))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|x| e(&x))?;
    let keep = |v: f64, log: bool| v.is_finite() && (!log || v > 0.0);
    for (i, c) in curves.iter().enumerate() {
        let col = color(i);
        let pts: Vec<(f64, f64)> =
            c.x.iter()
                .zip(c.y)
                .filter(|(x, y)| keep(**x, opt.log_x) && keep(**y, opt.log_y))
                .map(|(x, y)| (*x, *y))
                .collect();
        let style = ShapeStyle::from(&col).stroke_width(3);
        if opt.lines {
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), style))
                .map_err(|x| e(&x))?
                .label(c.label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
        }
        if opt.markers {
            let a = chart
                .draw_series(pts.iter().map(|p| Circle::new(*p, 5, col.filled())))
                .map_err(|x| e(&x))?;
            if !opt.lines {
                a.label(c.label)
                    .legend(move |(x, y)| Circle::new((x + 12, y), 5, col.filled()));
            }
        }
    }
    for r in refs {
        let col = r.color_of.map(color).unwrap_or(RGBColor(120, 120, 120));
        let style = ShapeStyle::from(&col.mix(0.8)).stroke_width(2);
        chart
            .draw_series(DashedLineSeries::new(
                [(x_span.0, r.y), (x_span.1, r.y)],
                10,
                6,
                style,
            ))
            .map_err(|x| e(&x))?
            .label(r.label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
    }
    if opt.pareto {
        let (px, py): (Vec<f64>, Vec<f64>) = curves
            .iter()
            .flat_map(|c| c.x.iter().zip(c.y))
            .filter(|(x, y)| keep(**x, opt.log_x) && keep(**y, opt.log_y))
            .map(|(x, y)| (*x, *y))
            .unzip();
        let front: Vec<(f64, f64)> = pareto_front(&px, &py)
            .into_iter()
            .map(|i| (px[i], py[i]))
            .collect();
        let style = ShapeStyle::from(&BLACK).stroke_width(2);
        chart
            .draw_series(LineSeries::new(front.iter().copied(), style))
            .map_err(|x| e(&x))?
            .label("Pareto front")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
        chart
            .draw_series(
                front
                    .iter()
                    .map(|p| Circle::new(*p, 9, BLACK.stroke_width(2))),
            )
            .map_err(|x| e(&x))?;
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 18))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(if opt.legend_bottom {
            SeriesLabelPosition::LowerRight
        } else {
            SeriesLabelPosition::UpperRight
        })
        .draw()
        .map_err(|x| e(&x))?;
    Ok(())
}

fn line_figure(
    path: &Path,
    opt: &XyPlot<'_>,
    curves: &[Curve<'_>],
    refs: &[RefLine<'_>],
) -> Result<()> {
    ensure_font()?;
    for c in curves {
        if c.x.len() != c.y.len() {
            return Err(OutputError::Invalid(format!(
                "curve `{}`: {} x for {} y values",
                c.label,
                c.x.len(),
                c.y.len()
            )));
        }
    }
    let xr = range_of(curves.iter().flat_map(|c| c.x.iter().copied()), opt.log_x);
    let yr = range_of(
        curves
            .iter()
            .flat_map(|c| c.y.iter().copied())
            .chain(refs.iter().map(|r| r.y)),
        opt.log_y,
    );
    let (Some(xr), Some(yr)) = (xr, yr) else {
        return Err(OutputError::Invalid(format!(
            "{}: nothing to plot",
            path.display()
        )));
    };
    let root = BitMapBackend::new(path, (1200, 800)).into_drawing_area();
    let e = plot_err(path);
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let (x0, x1) = xr;
    let (y0, y1) = yr;
    match (opt.log_x, opt.log_y) {
        (false, false) => draw_lines(&root, x0..x1, y0..y1, opt, curves, refs, xr, path)?,
        (true, false) => draw_lines(
            &root,
            (x0..x1).log_scale(),
            y0..y1,
            opt,
            curves,
            refs,
            xr,
            path,
        )?,
        (false, true) => draw_lines(
            &root,
            x0..x1,
            (y0..y1).log_scale(),
            opt,
            curves,
            refs,
            xr,
            path,
        )?,
        (true, true) => draw_lines(
            &root,
            (x0..x1).log_scale(),
            (y0..y1).log_scale(),
            opt,
            curves,
            refs,
            xr,
            path,
        )?,
    }
    root.present().map_err(|x| e(&x))?;
    Ok(())
}

/// Generic x-y figure (benchmarks: error against cost on log-log axes with `pareto`).
pub fn plot_xy(path: &Path, opt: &XyPlot<'_>, curves: &[Curve<'_>]) -> Result<()> {
    line_figure(path, opt, curves, &[])
}

/// Runout L/L_i against time (s) for several runs on one figure (the paper's Fig. 3a), with
/// optional reference lines such as the paper's final runouts.
pub fn plot_runout(path: &Path, runs: &[Curve<'_>], refs: &[RefLine<'_>]) -> Result<()> {
    let opt = XyPlot {
        title: "Runout",
        x_label: "time (s)",
        y_label: "runout L/L\u{1d62}",
        legend_bottom: true,
        ..Default::default()
    };
    line_figure(path, &opt, runs, refs)
}

/// Excess pore pressure (Pa) against time (s) for several runs (the paper's Fig. 3b); a grey
/// dashed line marks zero.
pub fn plot_pore_pressure(path: &Path, runs: &[Curve<'_>], probe_label: &str) -> Result<()> {
    let title = format!("Excess pore pressure {probe_label}");
    let opt = XyPlot {
        title: &title,
        x_label: "time (s)",
        y_label: "excess pore pressure (Pa)",
        ..Default::default()
    };
    line_figure(
        path,
        &opt,
        runs,
        &[RefLine {
            label: "zero",
            y: 0.0,
            color_of: None,
        }],
    )
}

/// Grains for a snapshot: centre x, y (m), diameter (m) and xy displacement since the fork (m).
#[derive(Clone, Copy, Debug)]
pub struct Grains<'a> {
    /// Centre x (m).
    pub x_m: &'a [f64],
    /// Centre y (m).
    pub y_m: &'a [f64],
    /// Diameter (m).
    pub diameter_m: &'a [f64],
    /// Magnitude of the xy displacement since the fork (m).
    pub displacement_xy_m: &'a [f64],
}

/// The paper's displacement bins (Fig. 2), in units of the grain diameter d: upper bounds of
/// bins 0..3; bin 4 is everything above 20 d.
pub const DISPLACEMENT_BIN_UPPER_D: [f64; 4] = [1.0, 5.0, 10.0, 20.0];

/// Colours of the five bins: black, red, green, blue, pink.
pub const DISPLACEMENT_BIN_COLORS: [RGBColor; 5] = [
    RGBColor(0, 0, 0),
    RGBColor(220, 20, 20),
    RGBColor(20, 170, 20),
    RGBColor(20, 60, 230),
    RGBColor(255, 105, 180),
];

/// Bin (0..=4) of an xy displacement for grain diameter `d_m`: <= d, <= 5d, <= 10d, <= 20d, > 20d.
pub fn displacement_bin(displacement_m: f64, d_m: f64) -> usize {
    DISPLACEMENT_BIN_UPPER_D
        .iter()
        .position(|&k| displacement_m <= k * d_m)
        .unwrap_or(DISPLACEMENT_BIN_UPPER_D.len())
}

/// What a snapshot shows.
#[derive(Clone, Copy, Debug)]
pub struct Snapshot<'a> {
    /// Case name shown in the title ("loose", "dense").
    pub name: &'a str,
    /// Simulated time (s) shown in the title.
    pub time_s: f64,
    /// Grain diameter d (m) for the bins.
    pub d_m: f64,
    /// x range shown (m), for instance the tank.
    pub x_range_m: (f64, f64),
    /// y range shown (m); the figure height follows from equal aspect.
    pub y_range_m: (f64, f64),
    /// Figure width in pixels.
    pub width_px: u32,
}

/// Grains in the xy plane as filled circles of their true radius on equal axes, coloured by
/// xy displacement in the paper's five bins, with a legend and the time in the title (Fig. 2).
/// Axes are in mm.
pub fn plot_snapshot(path: &Path, g: &Grains<'_>, s: &Snapshot<'_>) -> Result<()> {
    ensure_font()?;
    let n = g.x_m.len();
    if g.y_m.len() != n || g.diameter_m.len() != n || g.displacement_xy_m.len() != n {
        return Err(OutputError::Invalid(
            "snapshot grain arrays differ in length".into(),
        ));
    }
    let (x0, x1) = (s.x_range_m.0 * 1e3, s.x_range_m.1 * 1e3);
    let (y0, y1) = (s.y_range_m.0 * 1e3, s.y_range_m.1 * 1e3);
    if !(x1 > x0 && y1 > y0 && s.d_m > 0.0 && s.width_px >= 200) {
        return Err(OutputError::Invalid(format!(
            "bad snapshot ranges or size {s:?}"
        )));
    }
    // Fixed decorations (pixels): margin 20 each side, caption about 50, x labels 60, y labels 70.
    let (margin, caption, xlab, ylab) = (20u32, 50u32, 60u32, 70u32);
    let plot_w = s.width_px.saturating_sub(2 * margin + ylab).max(100);
    let plot_h = ((plot_w as f64) * (y1 - y0) / (x1 - x0)).round().max(60.0) as u32;
    let height = plot_h + 2 * margin + caption + xlab;
    let root = BitMapBackend::new(path, (s.width_px, height)).into_drawing_area();
    let e = plot_err(path);
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let title = format!("{}  t = {:.3} s", s.name, s.time_s);
    let build = |yr: (f64, f64)| {
        ChartBuilder::on(&root)
            .caption(&title, ("sans-serif", 30))
            .margin(margin)
            .x_label_area_size(xlab)
            .y_label_area_size(ylab)
            .build_cartesian_2d(x0..x1, yr.0..yr.1)
    };
    // Measure the plotting area, then stretch the y range so that mm per pixel is equal on both
    // axes (the caption's exact height depends on the font).
    let (w_px, h_px) = build((y0, y1))
        .map_err(|x| e(&x))?
        .plotting_area()
        .dim_in_pixel();
    let mm_per_px = (x1 - x0) / w_px.max(1) as f64;
    let y1_eq = y0 + mm_per_px * h_px.max(1) as f64;
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let mut chart = build((y0, y1_eq)).map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc("x (mm)")
        .y_desc("y (mm)")
        .label_style(("sans-serif", 18))
        .axis_desc_style(("sans-serif", 22))
        .disable_mesh()
        .draw()
        .map_err(|x| e(&x))?;
    let labels = [
        "\u{2264} d",
        "\u{2264} 5d",
        "\u{2264} 10d",
        "\u{2264} 20d",
        "> 20d",
    ];
    for (bin, (label, col)) in labels.iter().zip(DISPLACEMENT_BIN_COLORS).enumerate() {
        let circles = (0..n)
            .filter(|&i| displacement_bin(g.displacement_xy_m[i], s.d_m) == bin)
            .map(|i| {
                // Nearest whole pixel (plotters draws integer radii).
                let r_px = (0.5 * g.diameter_m[i] * 1e3 / mm_per_px).round().max(1.0) as u32;
                Circle::new((g.x_m[i] * 1e3, g.y_m[i] * 1e3), r_px, col.filled())
            });
        chart
            .draw_series(circles)
            .map_err(|x| e(&x))?
            .label(*label)
            .legend(move |(x, y)| Circle::new((x + 10, y), 7, col.filled()));
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 18))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|x| e(&x))?;
    root.present().map_err(|x| e(&x))?;
    Ok(())
}

/// The paper's final runouts as reference lines, coloured like the dense and loose curves
/// at the given indices. Yang et al.'s Fig. 3a gives the runout distance (L - L_i)/L_i, 1.19
/// dense and 1.45 loose; the lines are drawn on this figure's L/L_i axis, at 2.19 and 2.45.
pub fn paper_runout_lines(dense: Option<usize>, loose: Option<usize>) -> Vec<RefLine<'static>> {
    vec![
        RefLine {
            label: "paper, dense (L - L_i = 1.19 L_i)",
            y: 2.19,
            color_of: dense,
        },
        RefLine {
            label: "paper, loose (L - L_i = 1.45 L_i)",
            y: 2.45,
            color_of: loose,
        },
    ]
}

/// The time-series figures of one or more runs (for example the dense and the loose collapse)
/// into `plots_dir`: `runout.png` from the `runout` column with `refs`, `pore_pressure.png`
/// from `pore_pressure_0`, and `pore_pressure_<k>.png` for further probes. A figure is skipped
/// when no run has its column. `probe_labels[k]` names probe k in the title, e.g.
/// "at (4, 3.8, 4) mm". Returns the files written.
pub fn plot_run_series(
    plots_dir: &Path,
    runs: &[(&str, &super::series::Series)],
    refs: &[RefLine<'_>],
    probe_labels: &[&str],
) -> Result<Vec<std::path::PathBuf>> {
    use super::series::{PORE_PRESSURE_PREFIX, RUNOUT, TIME};
    std::fs::create_dir_all(plots_dir).map_err(super::io_err(plots_dir))?;
    let mut written = Vec::new();
    // Owned columns per run: (label, time, values) for a column name.
    let columns = |name: &str| -> Vec<(String, Vec<f64>, Vec<f64>)> {
        runs.iter()
            .filter_map(|(label, s)| Some((label.to_string(), s.column(TIME)?, s.column(name)?)))
            .collect()
    };
    let runout = columns(RUNOUT);
    if !runout.is_empty() {
        let c: Vec<Curve<'_>> = runout
            .iter()
            .map(|(l, t, y)| Curve { label: l, x: t, y })
            .collect();
        let path = plots_dir.join("runout.png");
        plot_runout(&path, &c, refs)?;
        written.push(path);
    }
    let probes = runs
        .iter()
        .map(|(_, s)| s.pore_pressure_columns().len())
        .max()
        .unwrap_or(0);
    for k in 0..probes {
        let cols = columns(&format!("{PORE_PRESSURE_PREFIX}{k}"));
        if cols.is_empty() {
            continue;
        }
        let c: Vec<Curve<'_>> = cols
            .iter()
            .map(|(l, t, y)| Curve { label: l, x: t, y })
            .collect();
        let name = if k == 0 {
            "pore_pressure.png".to_string()
        } else {
            format!("pore_pressure_{k}.png")
        };
        let path = plots_dir.join(name);
        let where_ = probe_labels
            .get(k)
            .map(|s| s.to_string())
            .unwrap_or_else(|| format!("(probe {k})"));
        plot_pore_pressure(&path, &c, &where_)?;
        written.push(path);
    }
    Ok(written)
}
