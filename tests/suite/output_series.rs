//! series.csv: columns from the scene, exact round trip of values, and resume trimming so that
//! each output time appears exactly once after any number of resumes.

use lbdem::output::series::{format_value, read_series, SeriesLayout, SeriesWriter};
use lbdem::output::OutputError;
use proptest::prelude::*;
use std::io::Write;

fn collapse_layout() -> SeriesLayout {
    SeriesLayout {
        runout: true,
        particles: true,
        packing_fraction: true,
        probes: 2,
        fluid: true,
        extra: vec!["gate_force".into()],
    }
}

#[test]
fn columns_follow_the_scene() {
    let c = collapse_layout().columns();
    assert_eq!(
        c,
        [
            "time",
            "step",
            "runout",
            "front_x",
            "kinetic_energy",
            "max_speed",
            "packing_fraction",
            "pore_pressure_0",
            "pore_pressure_1",
            "mass_drift",
            "gate_force"
        ]
    );
    // A dry DEM scene without runout has no fluid columns.
    let dry = SeriesLayout {
        particles: true,
        ..Default::default()
    }
    .columns();
    assert_eq!(dry, ["time", "step", "kinetic_energy", "max_speed"]);
}

/// The row the writer would produce for output number k.
fn row(k: u64, ncols: usize) -> Vec<f64> {
    let t = k as f64 * 0.004;
    let mut r = vec![t, (k * 1000) as f64];
    r.extend((2..ncols).map(|c| (t * c as f64).sin() * 10f64.powi(c as i32 - 6)));
    r
}

#[test]
fn resume_keeps_each_time_once() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("series.csv");
    let cols = collapse_layout().columns();
    let n = cols.len();

    // Uninterrupted reference run: outputs 0..=100.
    let ref_path = dir.path().join("ref.csv");
    let mut w = SeriesWriter::create(&ref_path, &cols).unwrap();
    for k in 0..=100 {
        assert!(w.write_row(&row(k, n)).unwrap());
    }
    drop(w);
    let reference = read_series(&ref_path).unwrap();

    // Interrupted run: it wrote past its checkpoint each time before being killed, and one
    // kill left a half-written row.
    let mut w = SeriesWriter::create(&path, &cols).unwrap();
    for k in 0..=37 {
        w.write_row(&row(k, n)).unwrap();
    }
    drop(w);
    // Checkpoint was at output 30: resume there and run to 70, then a kill mid-row.
    let mut w = SeriesWriter::open_for_resume(&path, &cols, row(30, n)[0]).unwrap();
    assert_eq!(w.last_time_s(), Some(row(30, n)[0]));
    // The runner writes the row at the checkpoint time again: it is not duplicated.
    assert!(!w.write_row(&row(30, n)).unwrap());
    for k in 31..=70 {
        assert!(w.write_row(&row(k, n)).unwrap());
    }
    drop(w);
    std::fs::OpenOptions::new()
        .append(true)
        .open(&path)
        .unwrap()
        .write_all(b"0.2840000000000000,71000,1.2")
        .unwrap();
    // Resume from a checkpoint at output 64, then at 64 again (a resume that died at once).
    for _ in 0..2 {
        let w = SeriesWriter::open_for_resume(&path, &cols, row(64, n)[0]).unwrap();
        drop(w);
    }
    let mut w = SeriesWriter::open_for_resume(&path, &cols, row(64, n)[0]).unwrap();
    for k in 64..=100 {
        w.write_row(&row(k, n)).unwrap();
    }
    drop(w);

    let got = read_series(&path).unwrap();
    assert_eq!(got.columns, cols);
    assert_eq!(got.rows.len(), 101);
    // Bitwise equal to the uninterrupted series: each time once, values round-trip exactly.
    assert_eq!(got, reference);
    for (k, r) in got.rows.iter().enumerate() {
        let want = row(k as u64, n);
        assert!(
            r.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits()),
            "row {k}"
        );
    }
    assert_eq!(got.column("step").unwrap()[100], 100_000.0);
    assert_eq!(
        got.pore_pressure_columns(),
        ["pore_pressure_0", "pore_pressure_1"]
    );
    // The step column is written as an integer.
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(
        text.lines().nth(2).unwrap().starts_with("0.004,1000,"),
        "{text}"
    );
}

#[test]
fn header_mismatch_is_an_error_and_leaves_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("series.csv");
    let cols = collapse_layout().columns();
    let mut w = SeriesWriter::create(&path, &cols).unwrap();
    w.write_row(&row(0, cols.len())).unwrap();
    drop(w);
    let before = std::fs::read(&path).unwrap();
    let other = SeriesLayout {
        particles: true,
        ..Default::default()
    }
    .columns();
    match SeriesWriter::open_for_resume(&path, &other, 1.0) {
        Err(OutputError::HeaderMismatch {
            found, expected, ..
        }) => {
            assert_eq!(found, cols.join(","));
            assert_eq!(expected, other.join(","));
        }
        r => panic!("expected a header mismatch, got {r:?}"),
    }
    assert_eq!(std::fs::read(&path).unwrap(), before);
}

#[test]
fn bad_rows_and_columns_are_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("series.csv");
    let cols = collapse_layout().columns();
    let mut w = SeriesWriter::create(&path, &cols).unwrap();
    assert!(matches!(
        w.write_row(&[0.0, 1.0]),
        Err(OutputError::Invalid(_))
    ));
    let mut nan_t = row(1, cols.len());
    nan_t[0] = f64::NAN;
    assert!(matches!(w.write_row(&nan_t), Err(OutputError::Invalid(_))));
    assert!(SeriesWriter::create(&path, &["step".to_string()]).is_err());
    assert!(SeriesWriter::create(&path, &["time".to_string(), "a,b".to_string()]).is_err());
    // A malformed row in the middle of a file is reported with its line.
    std::fs::write(&path, format!("{}\n0,0,x\n{}\n", "time,step,v", "1,1,1")).unwrap();
    let three: Vec<String> = ["time", "step", "v"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    match SeriesWriter::open_for_resume(&path, &three, 5.0) {
        Err(OutputError::Parse { line, .. }) => assert_eq!(line, 2),
        r => panic!("expected a parse error, got {r:?}"),
    }
    assert!(matches!(
        read_series(&path),
        Err(OutputError::Parse { line: 2, .. })
    ));
}

proptest! {
    /// Every finite or special f64 is written so that parsing gives the same bits.
    #[test]
    fn values_round_trip(bits in any::<u64>()) {
        let v = f64::from_bits(bits);
        let mut s = String::new();
        format_value(v, &mut s);
        let back: f64 = s.parse().unwrap();
        if v.is_nan() {
            prop_assert!(back.is_nan());
        } else {
            prop_assert_eq!(back.to_bits(), v.to_bits(), "{} -> {}", v, s);
        }
    }
}

#[test]
fn half_written_last_row_is_dropped_on_resume() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("series.csv");
    let three: Vec<String> = ["time", "step", "v"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    // "2,5,1.25\n" was cut after "2,5,1": it parses, but has no newline, so it is incomplete.
    std::fs::write(&path, "time,step,v\n0,0,0.5\n1,1,0.75\n2,5,1").unwrap();
    // The reader used by plots skips it too.
    assert_eq!(read_series(&path).unwrap().rows.len(), 2);
    let mut w = SeriesWriter::open_for_resume(&path, &three, 10.0).unwrap();
    assert_eq!(w.last_time_s(), Some(1.0));
    assert!(w.write_row(&[2.0, 5.0, 1.25]).unwrap());
    drop(w);
    assert_eq!(
        std::fs::read_to_string(&path).unwrap(),
        "time,step,v\n0,0,0.5\n1,1,0.75\n2,5,1.25\n"
    );
}
