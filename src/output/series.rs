//! `runs/<name>/series.csv`: one row per output time, columns fixed when the run starts.
//!
//! Columns (docs/design.md, "Run folder"), in this order, each present only when the scene has
//! the quantity:
//! `time` (s, simulated time of this job), `step` (fluid or DEM step count), `runout`
//! (x_front / L_i), `front_x` (m), `kinetic_energy` (J, particles), `max_speed` (m/s, largest
//! grain speed), `packing_fraction`, `pore_pressure_0..` (Pa, excess pore pressure at each
//! probe), `mass_drift` (relative change of the total fluid mass), then any extra named columns.
//! [`SeriesLayout::columns`] builds that list.
//!
//! Resume safety: [`SeriesWriter::open_for_resume`] keeps the header and the
//! rows with `time <= resume_time_s`, drops the rest (rows written after the checkpoint the run
//! resumes from, and a half-written last row of a killed run), rewrites the file atomically and
//! appends from there; the writer also refuses a row whose time is not after the last one kept.
//! So after any number of resumes each output time appears exactly once.
//!
//! Numbers are written in Rust's shortest round-trip form (`{}` or `{:e}` of `f64`, both
//! exact on parsing back), integers without a decimal point. Each row goes to the OS in one
//! `write` call as soon as it is complete (no user-space buffering), so a killed run loses at most
//! the row in flight; rows are not fsynced (the checkpoint is the durable record).

use super::{io_err, write_atomic, OutputError, Result};
use std::fmt::Write as _;
use std::fs::{File, OpenOptions};
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// Name of the time column (s); always the first column.
pub const TIME: &str = "time";
/// Name of the step column.
pub const STEP: &str = "step";
/// Runout x_front / L_i.
pub const RUNOUT: &str = "runout";
/// Raw x of the front (m).
pub const FRONT_X: &str = "front_x";
/// Particle kinetic energy (J).
pub const KINETIC_ENERGY: &str = "kinetic_energy";
/// Largest grain speed (m/s).
pub const MAX_SPEED: &str = "max_speed";
/// Packing fraction of the column.
pub const PACKING_FRACTION: &str = "packing_fraction";
/// Prefix of the excess pore pressure columns (Pa), `pore_pressure_0`, `pore_pressure_1`...
pub const PORE_PRESSURE_PREFIX: &str = "pore_pressure_";
/// Relative drift of the total fluid mass.
pub const MASS_DRIFT: &str = "mass_drift";

/// Which quantities a scene has; turns into the ordered column list.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SeriesLayout {
    /// `runout` and `front_x` (a scene with a runout length).
    pub runout: bool,
    /// `kinetic_energy` and `max_speed` (a scene with particles).
    pub particles: bool,
    /// `packing_fraction`.
    pub packing_fraction: bool,
    /// Number of pore-pressure probes (`pore_pressure_0..`).
    pub probes: usize,
    /// `mass_drift` (a scene with a fluid).
    pub fluid: bool,
    /// Extra named columns, appended in this order.
    pub extra: Vec<String>,
}

impl SeriesLayout {
    /// The column names in file order; `time` and `step` always come first.
    pub fn columns(&self) -> Vec<String> {
        let mut c = vec![TIME.to_string(), STEP.to_string()];
        if self.runout {
            c.push(RUNOUT.into());
            c.push(FRONT_X.into());
        }
        if self.particles {
            c.push(KINETIC_ENERGY.into());
            c.push(MAX_SPEED.into());
        }
        if self.packing_fraction {
            c.push(PACKING_FRACTION.into());
        }
        for i in 0..self.probes {
            c.push(format!("{PORE_PRESSURE_PREFIX}{i}"));
        }
        if self.fluid {
            c.push(MASS_DRIFT.into());
        }
        c.extend(self.extra.iter().cloned());
        c
    }
}

/// Appends rows to a `series.csv`.
#[derive(Debug)]
pub struct SeriesWriter {
    path: PathBuf,
    file: File,
    columns: Vec<String>,
    last_time_s: Option<f64>,
    line: String,
}

fn validate_columns(columns: &[String]) -> Result<()> {
    if columns.first().map(String::as_str) != Some(TIME) {
        return Err(OutputError::Invalid(format!(
            "series columns must start with `{TIME}`, got {columns:?}"
        )));
    }
    for (i, c) in columns.iter().enumerate() {
        if c.is_empty() || c.contains([',', '\n', '\r', '"']) {
            return Err(OutputError::Invalid(format!(
                "bad series column name {c:?}"
            )));
        }
        if columns[..i].contains(c) {
            return Err(OutputError::Invalid(format!(
                "duplicate series column {c:?}"
            )));
        }
    }
    Ok(())
}

/// Format a value so that parsing it back gives the same `f64` bits (NaN aside).
pub fn format_value(v: f64, out: &mut String) {
    // `write!` into a `String` cannot fail, so its `Ok(())` is dropped.
    if v.is_finite() && v == v.trunc() && v.abs() < 1e15 {
        // Integers (step counts, 0) without exponent or decimal point; `-0` keeps its sign.
        let _ = write!(out, "{v}");
    } else if v.is_finite() && (1e-4..1e15).contains(&v.abs()) {
        let _ = write!(out, "{v}");
    } else {
        // Shortest round-trip digits in scientific form; also NaN and inf (parsed back by Rust).
        let _ = write!(out, "{v:e}");
    }
}

impl SeriesWriter {
    /// Create (or truncate) `path` and write the header. The header is written atomically.
    pub fn create(path: &Path, columns: &[String]) -> Result<Self> {
        validate_columns(columns)?;
        let header = format!("{}\n", columns.join(","));
        write_atomic(path, header.as_bytes())?;
        Self::open_append(path, columns, None)
    }

    /// Continue a series after a resume from a checkpoint at `resume_time_s`.
    ///
    /// Keeps the header and every complete row with `time <= resume_time_s`, drops the rest,
    /// rewrites the file atomically, and appends after it. A missing file is created. Errors
    /// with [`OutputError::HeaderMismatch`] when the header differs from `columns`, and with
    /// [`OutputError::Parse`] when a row before the last one is malformed.
    pub fn open_for_resume(path: &Path, columns: &[String], resume_time_s: f64) -> Result<Self> {
        validate_columns(columns)?;
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Self::create(path, columns)
            }
            Err(e) => {
                return Err(OutputError::Io {
                    path: path.to_path_buf(),
                    source: e,
                })
            }
        };
        let expected = columns.join(",");
        let mut lines = text.split_inclusive('\n');
        let header = lines.next().unwrap_or("");
        let found = header.trim_end_matches(['\n', '\r']);
        if found != expected {
            return Err(OutputError::HeaderMismatch {
                path: path.to_path_buf(),
                found: found.to_string(),
                expected,
            });
        }
        let mut kept = format!("{expected}\n");
        let mut last_time_s = None;
        let all: Vec<&str> = lines.collect();
        for (k, raw) in all.iter().enumerate() {
            let is_last = k + 1 == all.len();
            let complete = raw.ends_with('\n');
            match parse_row(raw.trim_end_matches(['\n', '\r']), columns.len()) {
                Some(row) if complete => {
                    let t = row[0];
                    // A later row can never be kept after a dropped one: times increase.
                    if t <= resume_time_s && last_time_s.is_none_or(|l| t > l) {
                        kept.push_str(raw);
                        last_time_s = Some(t);
                    }
                }
                // The row in flight when a run was killed: drop it.
                _ if is_last => {}
                _ => {
                    return Err(OutputError::Parse {
                        path: path.to_path_buf(),
                        line: k + 2,
                        message: format!("malformed series row {raw:?}"),
                    })
                }
            }
        }
        write_atomic(path, kept.as_bytes())?;
        Self::open_append(path, columns, last_time_s)
    }

    fn open_append(path: &Path, columns: &[String], last_time_s: Option<f64>) -> Result<Self> {
        let file = OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(io_err(path))?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
            columns: columns.to_vec(),
            last_time_s,
            line: String::with_capacity(32 * columns.len()),
        })
    }

    /// The columns, in file order.
    pub fn columns(&self) -> &[String] {
        &self.columns
    }

    /// Time of the last row in the file, if any.
    pub fn last_time_s(&self) -> Option<f64> {
        self.last_time_s
    }

    /// Append one row (`values[0]` is the time) and hand it to the OS at once.
    ///
    /// Returns `Ok(false)` without writing when the row's time is not after the last row's (a
    /// row the run already wrote before it was stopped and resumed), `Ok(true)` when written.
    pub fn write_row(&mut self, values: &[f64]) -> Result<bool> {
        if values.len() != self.columns.len() {
            return Err(OutputError::Invalid(format!(
                "series row has {} values for {} columns",
                values.len(),
                self.columns.len()
            )));
        }
        let t = values[0];
        if !t.is_finite() {
            return Err(OutputError::Invalid(format!(
                "series time {t} is not finite"
            )));
        }
        if self.last_time_s.is_some_and(|l| t <= l) {
            return Ok(false);
        }
        self.line.clear();
        for (i, &v) in values.iter().enumerate() {
            if i > 0 {
                self.line.push(',');
            }
            format_value(v, &mut self.line);
        }
        self.line.push('\n');
        self.file
            .write_all(self.line.as_bytes())
            .map_err(io_err(&self.path))?;
        self.last_time_s = Some(t);
        Ok(true)
    }
}

fn parse_row(line: &str, ncols: usize) -> Option<Vec<f64>> {
    let row: Vec<f64> = line
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .ok()?;
    (row.len() == ncols).then_some(row)
}

/// A series read back from a file: column names and rows of values.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Series {
    /// Column names, in file order.
    pub columns: Vec<String>,
    /// Rows, each with one value per column.
    pub rows: Vec<Vec<f64>>,
}

impl Series {
    /// Index of a column by name.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.columns.iter().position(|c| c == name)
    }

    /// The values of one column, in row order.
    pub fn column(&self, name: &str) -> Option<Vec<f64>> {
        let i = self.index(name)?;
        Some(self.rows.iter().map(|r| r[i]).collect())
    }

    /// Names of the `pore_pressure_N` columns, in probe order.
    pub fn pore_pressure_columns(&self) -> Vec<String> {
        self.columns
            .iter()
            .filter(|c| c.starts_with(PORE_PRESSURE_PREFIX))
            .cloned()
            .collect()
    }
}

/// Read a `series.csv`. A half-written last row (a run killed mid-write: no final newline, or
/// malformed) is skipped; a malformed row before it is an error.
pub fn read_series(path: &Path) -> Result<Series> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let mut lines = text.lines();
    let header = lines.next().ok_or_else(|| OutputError::Parse {
        path: path.to_path_buf(),
        line: 1,
        message: "empty series file".into(),
    })?;
    let columns: Vec<String> = header.split(',').map(|s| s.trim().to_string()).collect();
    let mut body: Vec<&str> = lines.collect();
    // A last line without its newline is a row cut short by a kill, even if it parses.
    if !text.ends_with('\n') && !body.is_empty() {
        body.pop();
    }
    let mut rows = Vec::with_capacity(body.len());
    for (k, l) in body.iter().enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        match parse_row(l, columns.len()) {
            Some(r) => rows.push(r),
            None if k + 1 == body.len() => {}
            None => {
                return Err(OutputError::Parse {
                    path: path.to_path_buf(),
                    line: k + 2,
                    message: format!("malformed series row {l:?}"),
                })
            }
        }
    }
    Ok(Series { columns, rows })
}
