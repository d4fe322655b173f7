//! PNG plots: written, decodable, the right size, not blank, with text drawn by the embedded
//! font; the snapshot draws grains at their true radius on equal axes in the paper's five
//! displacement colours; the Pareto front is the set of non-dominated points.
//!
//! Set LBDEM_PLOT_DIR to keep the PNGs for a look.

use lbdem::output::plot::{
    displacement_bin, pareto_front, plot_pore_pressure, plot_runout, plot_snapshot, plot_xy, Curve,
    Grains, RefLine, Snapshot, XyPlot, DISPLACEMENT_BIN_COLORS,
};
use std::path::PathBuf;

fn out_dir() -> (Option<tempfile::TempDir>, PathBuf) {
    match std::env::var_os("LBDEM_PLOT_DIR") {
        Some(d) => {
            std::fs::create_dir_all(&d).unwrap();
            (None, PathBuf::from(d))
        }
        None => {
            let t = tempfile::tempdir().unwrap();
            let p = t.path().to_path_buf();
            (Some(t), p)
        }
    }
}

fn load(path: &std::path::Path) -> image::RgbImage {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
    image::load_from_memory_with_format(&bytes, image::ImageFormat::Png)
        .unwrap()
        .to_rgb8()
}

fn count(img: &image::RgbImage, f: impl Fn(&image::Rgb<u8>) -> bool) -> usize {
    img.pixels().filter(|p| f(p)).count()
}

/// Dark pixels (text, axes) in the top band where the title is.
fn title_ink(img: &image::RgbImage) -> usize {
    let mut n = 0;
    for y in 0..50.min(img.height()) {
        for x in 0..img.width() {
            if img.get_pixel(x, y).0.iter().all(|&c| c < 100) {
                n += 1;
            }
        }
    }
    n
}

fn times(n: usize, end: f64) -> Vec<f64> {
    (0..n).map(|i| end * i as f64 / (n - 1) as f64).collect()
}

#[test]
fn runout_and_pore_pressure_figures() {
    let (_keep, dir) = out_dir();
    let t = times(477, 1.904);
    let loose: Vec<f64> = t
        .iter()
        .map(|t| 1.0 + 0.45 * (1.0 - (-t / 0.2).exp()))
        .collect();
    let dense: Vec<f64> = t
        .iter()
        .map(|t| 1.0 + 0.19 * (1.0 - (-(t / 0.5).powi(2)).exp()))
        .collect();
    let runs = [
        Curve {
            label: "dense",
            x: &t,
            y: &dense,
        },
        Curve {
            label: "loose",
            x: &t,
            y: &loose,
        },
    ];
    let refs = [
        RefLine {
            label: "paper dense 1.19",
            y: 1.19,
            color_of: Some(0),
        },
        RefLine {
            label: "paper loose 1.45",
            y: 1.45,
            color_of: Some(1),
        },
    ];
    let path = dir.join("runout.png");
    plot_runout(&path, &runs, &refs).unwrap();
    let img = load(&path);
    assert_eq!(img.dimensions(), (1200, 800));
    // Both curve colours are present in quantity, and the title was drawn with the font.
    let c0 = count(&img, |p| p.0 == [31, 119, 180]);
    let c1 = count(&img, |p| p.0 == [214, 39, 40]);
    assert!(c0 > 1000 && c1 > 1000, "curve pixels {c0} {c1}");
    assert!(title_ink(&img) > 200, "title ink {}", title_ink(&img));
    let white = count(&img, |p| p.0 == [255, 255, 255]);
    assert!(white < img.len() / 3 * 98 / 100, "nearly blank image");

    let pl: Vec<f64> = t
        .iter()
        .map(|t| 40.0 * (t / 0.1).sin() * (-t).exp() + 5.0)
        .collect();
    let pd: Vec<f64> = t.iter().map(|t| -30.0 * (1.0 - (-t / 0.3).exp())).collect();
    let path = dir.join("pore_pressure.png");
    plot_pore_pressure(
        &path,
        &[
            Curve {
                label: "dense",
                x: &t,
                y: &pd,
            },
            Curve {
                label: "loose",
                x: &t,
                y: &pl,
            },
        ],
        "at (4, 3.8, 4) mm",
    )
    .unwrap();
    let img = load(&path);
    assert!(count(&img, |p| p.0 == [31, 119, 180]) > 1000);
    assert!(title_ink(&img) > 200);

    // Mismatched lengths and empty data are errors, not panics.
    assert!(plot_runout(
        &dir.join("bad.png"),
        &[Curve {
            label: "x",
            x: &t,
            y: &t[..3]
        }],
        &[]
    )
    .is_err());
    assert!(plot_runout(&dir.join("bad.png"), &[], &[]).is_err());
}

#[test]
fn snapshot_true_radius_equal_aspect_and_bins() {
    let (_keep, dir) = out_dir();
    let d = 0.8e-3;
    // A column of grains on a square lattice, displacement growing with x + y so every bin occurs.
    let (mut x, mut y, mut dm, mut disp) = (vec![], vec![], vec![], vec![]);
    for i in 0..31 {
        for j in 0..25 {
            x.push((i as f64 + 0.5) * d);
            y.push((j as f64 + 0.5) * d);
            dm.push(d);
            disp.push((i + j) as f64 / 55.0 * 30.0 * d);
        }
    }
    // Two big reference grains, far apart, for the scale and the aspect.
    for cx in [40e-3, 70e-3] {
        x.push(cx);
        y.push(15e-3);
        dm.push(6e-3);
        disp.push(0.0);
    }
    let g = Grains {
        x_m: &x,
        y_m: &y,
        diameter_m: &dm,
        displacement_xy_m: &disp,
    };
    let s = Snapshot {
        name: "loose",
        time_s: 0.224,
        d_m: d,
        x_range_m: (0.0, 0.08),
        y_range_m: (0.0, 0.03),
        width_px: 1600,
    };
    let path = dir.join("snapshot_0.224.png");
    plot_snapshot(&path, &g, &s).unwrap();
    let img = load(&path);
    assert_eq!(img.width(), 1600);
    for (b, c) in DISPLACEMENT_BIN_COLORS.iter().enumerate() {
        let n = count(&img, |p| p.0 == [c.0, c.1, c.2]);
        assert!(n > 100, "bin {b} colour has {n} pixels");
    }
    assert!(title_ink(&img) > 200);

    // Black runs through the centre row of the big grains: their centres give pixels per mm,
    // and the horizontal and vertical extents must both be 6 mm.
    let black = |x: u32, y: u32| img.get_pixel(x, y).0 == [0, 0, 0];
    // Runs of black pixels along a row, wider than 20 px and narrower than the axis line.
    let runs_on = |yy: u32| {
        let mut r = vec![];
        let mut start = None;
        for xx in 700..img.width() {
            match (black(xx, yy), start) {
                (true, None) => start = Some(xx),
                (false, Some(s0)) => {
                    r.push((s0, xx));
                    start = None
                }
                _ => {}
            }
        }
        r.into_iter()
            .filter(|(a, b)| b - a > 20 && b - a < 400)
            .collect::<Vec<(u32, u32)>>()
    };
    // The row through the centres is where the grains are widest.
    let row = (0..img.height())
        .filter(|&yy| runs_on(yy).len() == 2)
        .max_by_key(|&yy| runs_on(yy)[0].1 - runs_on(yy)[0].0)
        .expect("a row through both big grains");
    let runs = runs_on(row);
    assert_eq!(runs.len(), 2, "two big grains on row {row}: {runs:?}");
    let centre = |(a, b): (u32, u32)| 0.5 * (a + b) as f64;
    let px_per_mm = (centre(runs[1]) - centre(runs[0])) / 30.0;
    let width_mm = (runs[0].1 - runs[0].0) as f64 / px_per_mm;
    let cx = centre(runs[0]).round() as u32;
    // The contiguous black run of the centre column through the centre row.
    let top = (0..=row)
        .rev()
        .take_while(|&yy| black(cx, yy))
        .last()
        .unwrap();
    let bottom = (row..img.height())
        .take_while(|&yy| black(cx, yy))
        .last()
        .unwrap();
    let height_mm = (bottom - top + 1) as f64 / px_per_mm;
    // Rasterisation: the radius is rounded to whole pixels and plotters' filled circle is one
    // pixel shorter at each end of its centre column than of its centre row: 2 px in all.
    let tol = 2.0 / px_per_mm;
    assert!(
        (width_mm - 6.0).abs() < tol,
        "width {width_mm} mm, {px_per_mm} px/mm"
    );
    assert!((height_mm - 6.0).abs() < tol, "height {height_mm} mm");

    // Bins follow the paper: <= d, <= 5d, <= 10d, <= 20d, > 20d.
    assert_eq!(displacement_bin(0.0, d), 0);
    assert_eq!(displacement_bin(d, d), 0);
    assert_eq!(displacement_bin(1.01 * d, d), 1);
    assert_eq!(displacement_bin(5.0 * d, d), 1);
    assert_eq!(displacement_bin(10.0 * d, d), 2);
    assert_eq!(displacement_bin(20.0 * d, d), 3);
    assert_eq!(displacement_bin(20.5 * d, d), 4);
}

#[test]
fn pareto_front_and_log_log_plot() {
    // cost, error: (1, 5) (2, 3) (3, 4) (4, 1) (5, 1) (0.5, 9) -> front 5, 0, 1, 3.
    let cost = [1.0, 2.0, 3.0, 4.0, 5.0, 0.5, f64::NAN];
    let err = [5.0, 3.0, 4.0, 1.0, 1.0, 9.0, 0.1];
    assert_eq!(pareto_front(&cost, &err), [5, 0, 1, 3]);

    let (_keep, dir) = out_dir();
    let c1: Vec<f64> = (0..6).map(|i| 10f64.powf(i as f64 * 0.6)).collect();
    let e1: Vec<f64> = c1.iter().map(|c| 0.3 / c.powf(0.66)).collect();
    let c2: Vec<f64> = c1.iter().map(|c| c * 1.7).collect();
    let e2: Vec<f64> = c1.iter().map(|c| 0.1 / c.powf(0.5)).collect();
    let path = dir.join("bench_error_vs_cost.png");
    let opt = XyPlot {
        title: "Accuracy vs cost",
        x_label: "cost (core s)",
        y_label: "relative error",
        log_x: true,
        log_y: true,
        markers: true,
        lines: false,
        pareto: true,
        legend_bottom: false,
    };
    plot_xy(
        &path,
        &opt,
        &[
            Curve {
                label: "BGK",
                x: &c1,
                y: &e1,
            },
            Curve {
                label: "TRT",
                x: &c2,
                y: &e2,
            },
        ],
    )
    .unwrap();
    let img = load(&path);
    assert!(count(&img, |p| p.0 == [31, 119, 180]) > 200);
    assert!(count(&img, |p| p.0 == [214, 39, 40]) > 200);
    assert!(title_ink(&img) > 200);
}

#[test]
fn run_series_figures_from_series_files() {
    use lbdem::output::plot::{paper_runout_lines, plot_run_series};
    use lbdem::output::series::{read_series, SeriesLayout, SeriesWriter};
    let (_keep, dir) = out_dir();
    let layout = SeriesLayout {
        runout: true,
        probes: 2,
        ..Default::default()
    };
    let cols = layout.columns();
    let mut series = Vec::new();
    for (name, final_r, p) in [("dense", 1.19, -20.0), ("loose", 1.45, 15.0)] {
        let path = dir.join(format!("series_{name}.csv"));
        let mut w = SeriesWriter::create(&path, &cols).unwrap();
        for k in 0..200 {
            let t = k as f64 * 0.01;
            let r = final_r - (final_r - 1.0) * (-t / 0.3).exp();
            w.write_row(&[t, k as f64, r, r * 0.025, p * (1.0 - (-t).exp()), 0.5 * p])
                .unwrap();
        }
        drop(w);
        series.push((name, read_series(&path).unwrap()));
    }
    let runs: Vec<(&str, &lbdem::output::series::Series)> =
        series.iter().map(|(n, s)| (*n, s)).collect();
    let plots = dir.join("plots");
    let written = plot_run_series(
        &plots,
        &runs,
        &paper_runout_lines(Some(0), Some(1)),
        &["at (4, 3.8, 4) mm"],
    )
    .unwrap();
    let names: Vec<String> = written
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        ["runout.png", "pore_pressure.png", "pore_pressure_1.png"]
    );
    for p in &written {
        let img = load(p);
        assert!(
            count(&img, |q| q.0 == [214, 39, 40]) > 500,
            "{}",
            p.display()
        );
    }
}

/// Time to draw a snapshot of the paper's 12000 grains (run with --ignored --nocapture).
#[test]
#[ignore]
fn snapshot_timing_paper_size() {
    let (_keep, dir) = out_dir();
    let d = 0.8e-3;
    // 12000 grains, 31 per row: a 25 mm wide column (overlapping rows, only drawing is timed).
    let x: Vec<f64> = (0..12000).map(|k| ((k % 31) as f64 + 0.5) * d).collect();
    let y: Vec<f64> = (0..12000)
        .map(|k| ((k / 31) as f64 * 0.05 + 0.5) * d)
        .collect();
    let dm = vec![d; 12000];
    let disp: Vec<f64> = (0..12000).map(|k| k as f64 / 12000.0 * 30.0 * d).collect();
    let g = Grains {
        x_m: &x,
        y_m: &y,
        diameter_m: &dm,
        displacement_xy_m: &disp,
    };
    let s = Snapshot {
        name: "timing",
        time_s: 1.904,
        d_m: d,
        x_range_m: (0.0, 0.08),
        y_range_m: (0.0, 0.03),
        width_px: 1600,
    };
    let t0 = std::time::Instant::now();
    plot_snapshot(&dir.join("snapshot_timing.png"), &g, &s).unwrap();
    eprintln!(
        "snapshot of 12000 grains: {:.3} s",
        t0.elapsed().as_secs_f64()
    );
}
