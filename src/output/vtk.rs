//! VTK XML files for ParaView: particles as PolyData (`.vtp`), the fluid as ImageData
//! (`.vti`), and a `.pvd` time collection.
//!
//! Encoding: every `DataArray` is `format="binary"` inline, i.e. base64 of a little-endian
//! `UInt64` byte count followed by the raw little-endian values, encoded as one base64 stream
//! (the VTK XML file format, "inline binary, uncompressed"; `header_type="UInt64"`). This keeps
//! files about 4/3 of the raw size, needs no appended section, and is read by ParaView and by
//! VTK's own readers. The writer is hand-written rather than the `vtkio` crate (0.7 is a
//! release candidate and pulls in its own XML stack) because only writing is needed.
//!
//! Fluid fields are taken on the full lattice in a stated memory order ([`MemoryOrder`]) and
//! written for a [`Sampling`]: a sub-box of cells (for instance a z slab) and a stride. With
//! point data the values are the lattice nodes themselves (nodes sit at cell centres,
//! x_i = origin + (i + 1/2) dx); with cell data and stride k each output cell is the mean over
//! a k x k x k block of lattice cells, so the picture keeps the true geometry.

use super::{io_err, write_atomic, AtomicFile, OutputError, Result};
use std::fmt::Write as _;
use std::io::{self, Write};
use std::path::Path;

/// Values of one array: a borrowed slice of one element type.
#[derive(Clone, Copy, Debug)]
pub enum Values<'a> {
    /// `Float32`.
    F32(&'a [f32]),
    /// `Float64`.
    F64(&'a [f64]),
    /// `Int32`.
    I32(&'a [i32]),
    /// `UInt32`.
    U32(&'a [u32]),
    /// `Int64`.
    I64(&'a [i64]),
    /// `UInt64`.
    U64(&'a [u64]),
}

impl Values<'_> {
    fn len(&self) -> usize {
        match self {
            Values::F32(v) => v.len(),
            Values::F64(v) => v.len(),
            Values::I32(v) => v.len(),
            Values::U32(v) => v.len(),
            Values::I64(v) => v.len(),
            Values::U64(v) => v.len(),
        }
    }
    fn vtk_type(&self) -> &'static str {
        match self {
            Values::F32(_) => "Float32",
            Values::F64(_) => "Float64",
            Values::I32(_) => "Int32",
            Values::U32(_) => "UInt32",
            Values::I64(_) => "Int64",
            Values::U64(_) => "UInt64",
        }
    }
    fn elem_bytes(&self) -> usize {
        match self {
            Values::F32(_) | Values::I32(_) | Values::U32(_) => 4,
            _ => 8,
        }
    }
    fn push_le(&self, i: usize, out: &mut Vec<u8>) {
        match self {
            Values::F32(v) => out.extend_from_slice(&v[i].to_le_bytes()),
            Values::F64(v) => out.extend_from_slice(&v[i].to_le_bytes()),
            Values::I32(v) => out.extend_from_slice(&v[i].to_le_bytes()),
            Values::U32(v) => out.extend_from_slice(&v[i].to_le_bytes()),
            Values::I64(v) => out.extend_from_slice(&v[i].to_le_bytes()),
            Values::U64(v) => out.extend_from_slice(&v[i].to_le_bytes()),
        }
    }
    fn as_f64(&self, i: usize) -> f64 {
        match self {
            Values::F32(v) => v[i] as f64,
            Values::F64(v) => v[i],
            Values::I32(v) => v[i] as f64,
            Values::U32(v) => v[i] as f64,
            Values::I64(v) => v[i] as f64,
            Values::U64(v) => v[i] as f64,
        }
    }
    fn same_type(&self, other: &Values<'_>) -> bool {
        std::mem::discriminant(self) == std::mem::discriminant(other)
    }
}

#[derive(Clone, Debug)]
enum Storage<'a> {
    /// `ncomp` values per tuple, stored one tuple after another.
    Interleaved(Values<'a>, usize),
    /// One slice per component, all of one type.
    Soa(Vec<Values<'a>>),
}

/// A named array of tuples (a scalar or a vector per point, cell or particle).
#[derive(Clone, Debug)]
pub struct DataArray<'a> {
    name: &'a str,
    storage: Storage<'a>,
}

impl<'a> DataArray<'a> {
    /// One value per tuple.
    pub fn scalar(name: &'a str, values: Values<'a>) -> Self {
        Self {
            name,
            storage: Storage::Interleaved(values, 1),
        }
    }
    /// `components` values per tuple, interleaved (x0 y0 z0 x1 y1 z1 ...): for example the
    /// flattening of a `&[[f64; 3]]` (`as_flattened()`).
    pub fn interleaved(name: &'a str, values: Values<'a>, components: usize) -> Self {
        Self {
            name,
            storage: Storage::Interleaved(values, components),
        }
    }
    /// A vector given as one slice per component (structure of arrays), all of one type.
    pub fn soa(name: &'a str, components: Vec<Values<'a>>) -> Self {
        Self {
            name,
            storage: Storage::Soa(components),
        }
    }
    /// A 3-vector array from `&[[f64; 3]]`.
    pub fn vec3_f64(name: &'a str, v: &'a [[f64; 3]]) -> Self {
        Self::interleaved(name, Values::F64(v.as_flattened()), 3)
    }

    /// The array's name.
    pub fn name(&self) -> &str {
        self.name
    }

    /// Components per tuple.
    pub fn components(&self) -> usize {
        match &self.storage {
            Storage::Interleaved(_, c) => *c,
            Storage::Soa(v) => v.len(),
        }
    }

    /// Number of tuples, after checking that the storage is consistent.
    fn tuples(&self) -> Result<usize> {
        let bad = |m: String| OutputError::Invalid(format!("array `{}`: {m}", self.name));
        if self.name.is_empty() || self.name.contains(['"', '<', '>', '&']) {
            return Err(bad("name must be non-empty and free of XML specials".into()));
        }
        match &self.storage {
            Storage::Interleaved(v, c) => {
                if *c == 0 || v.len() % c != 0 {
                    return Err(bad(format!("{} values for {c} components", v.len())));
                }
                Ok(v.len() / c)
            }
            Storage::Soa(cs) => {
                let first = cs.first().ok_or_else(|| bad("no components".into()))?;
                if cs
                    .iter()
                    .any(|c| c.len() != first.len() || !c.same_type(first))
                {
                    return Err(bad("components differ in length or type".into()));
                }
                Ok(first.len())
            }
        }
    }

    fn first_values(&self) -> Values<'a> {
        match &self.storage {
            Storage::Interleaved(v, _) => *v,
            Storage::Soa(cs) => cs[0],
        }
    }

    /// Component `c` of tuple `t` as f64 (for block means).
    fn get_f64(&self, t: usize, c: usize) -> f64 {
        match &self.storage {
            Storage::Interleaved(v, n) => v.as_f64(t * n + c),
            Storage::Soa(cs) => cs[c].as_f64(t),
        }
    }

    fn push_tuple_le(&self, t: usize, out: &mut Vec<u8>) {
        match &self.storage {
            Storage::Interleaved(v, n) => (0..*n).for_each(|c| v.push_le(t * n + c, out)),
            Storage::Soa(cs) => cs.iter().for_each(|v| v.push_le(t, out)),
        }
    }
}

/// Writes `<DataArray ...>base64</DataArray>` for the given raw little-endian bytes: base64 of
/// the UInt64 byte count followed by the bytes, as one stream.
fn push_data_array<W: Write>(
    w: &mut W,
    vtk_type: &str,
    name: &str,
    ncomp: usize,
    raw: &[u8],
) -> io::Result<()> {
    write!(
        w,
        "        <DataArray type=\"{vtk_type}\" Name=\"{name}\" NumberOfComponents=\"{ncomp}\" format=\"binary\">"
    )?;
    {
        let mut enc =
            base64::write::EncoderWriter::new(&mut *w, &base64::engine::general_purpose::STANDARD);
        enc.write_all(&(raw.len() as u64).to_le_bytes())?;
        enc.write_all(raw)?;
        enc.finish()?;
    }
    w.write_all(b"</DataArray>\n")
}

/// All tuples of `a`, in order, as a data array.
fn push_full<W: Write>(w: &mut W, a: &DataArray<'_>, n: usize) -> io::Result<()> {
    let v = a.first_values();
    let mut raw = Vec::with_capacity(n * a.components() * v.elem_bytes());
    (0..n).for_each(|t| a.push_tuple_le(t, &mut raw));
    push_data_array(w, v.vtk_type(), a.name, a.components(), &raw)
}

fn to_string(bytes: Vec<u8>) -> String {
    String::from_utf8(bytes).expect("VTK XML is ASCII")
}

const HEADER: &str = "<?xml version=\"1.0\"?>\n";

/// Write particles (or any point cloud) as a VTK PolyData file: one vertex per particle,
/// `positions` with 3 components (m), and point-data arrays with one tuple per particle
/// (id, diameter, velocity, angular_velocity, displacement_xy, hydro_force, contact_force...).
/// In ParaView, a Glyph filter (sphere, scale by `diameter`) draws the grains. Written
/// atomically, streamed (one array's raw bytes in memory at a time).
pub fn write_vtp(
    path: &Path,
    positions: &DataArray<'_>,
    point_data: &[DataArray<'_>],
) -> Result<()> {
    let n = check_vtp(positions, point_data)?;
    let mut f = AtomicFile::create(path)?;
    emit_vtp(f.writer(), n, positions, point_data).map_err(io_err(path))?;
    f.commit()
}

/// The `.vtp` document as a string (see [`write_vtp`]).
pub fn vtp_string(positions: &DataArray<'_>, point_data: &[DataArray<'_>]) -> Result<String> {
    let n = check_vtp(positions, point_data)?;
    let mut out = Vec::new();
    emit_vtp(&mut out, n, positions, point_data).expect("writing to memory");
    Ok(to_string(out))
}

fn check_vtp(positions: &DataArray<'_>, point_data: &[DataArray<'_>]) -> Result<usize> {
    let n = positions.tuples()?;
    if positions.components() != 3 {
        return Err(OutputError::Invalid("positions need 3 components".into()));
    }
    for a in point_data {
        let m = a.tuples()?;
        if m != n {
            return Err(OutputError::Invalid(format!(
                "array `{}` has {m} tuples for {n} points",
                a.name
            )));
        }
    }
    Ok(n)
}

fn emit_vtp<W: Write>(
    w: &mut W,
    n: usize,
    positions: &DataArray<'_>,
    point_data: &[DataArray<'_>],
) -> io::Result<()> {
    w.write_all(HEADER.as_bytes())?;
    w.write_all(b"<VTKFile type=\"PolyData\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">\n")?;
    w.write_all(b"  <PolyData>\n")?;
    writeln!(w, "    <Piece NumberOfPoints=\"{n}\" NumberOfVerts=\"{n}\" NumberOfLines=\"0\" NumberOfStrips=\"0\" NumberOfPolys=\"0\">")?;
    w.write_all(b"      <PointData>\n")?;
    for a in point_data {
        push_full(w, a, n)?;
    }
    w.write_all(b"      </PointData>\n      <Points>\n")?;
    push_full(
        w,
        &DataArray {
            name: "Points",
            storage: positions.storage.clone(),
        },
        n,
    )?;
    w.write_all(b"      </Points>\n      <Verts>\n")?;
    let conn: Vec<i64> = (0..n as i64).collect();
    let offs: Vec<i64> = (1..=n as i64).collect();
    push_full(w, &DataArray::scalar("connectivity", Values::I64(&conn)), n)?;
    push_full(w, &DataArray::scalar("offsets", Values::I64(&offs)), n)?;
    w.write_all(b"      </Verts>\n    </Piece>\n  </PolyData>\n</VTKFile>\n")
}

/// Memory order of a lattice field given to [`write_vti`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MemoryOrder {
    /// index = x + nx (y + ny z) (VTK's own order).
    XFastest,
    /// index = z + nz (y + ny x).
    ZFastest,
}

/// The lattice: cells, spacing and origin of its lower corner.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lattice {
    /// Cells along x, y, z.
    pub cells: [usize; 3],
    /// Cell size along x, y, z (m).
    pub spacing_m: [f64; 3],
    /// Position of the lower corner of cell (0, 0, 0) (m).
    pub origin_m: [f64; 3],
    /// Memory order of the field arrays.
    pub order: MemoryOrder,
}

impl Lattice {
    fn index(&self, i: usize, j: usize, k: usize) -> usize {
        let [nx, ny, nz] = self.cells;
        match self.order {
            MemoryOrder::XFastest => i + nx * (j + ny * k),
            MemoryOrder::ZFastest => k + nz * (j + ny * i),
        }
    }
    fn len(&self) -> usize {
        self.cells.iter().product()
    }
}

/// Where fields are sampled: values at nodes, or means over cells.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Centering {
    /// `PointData` at the sampled lattice nodes (cell centres).
    Point,
    /// `CellData`: each output cell is the mean of a stride^3 block of lattice cells.
    Cell,
}

/// Which part of the lattice to write, and how densely.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sampling {
    /// Half-open cell range [lo, hi) per axis; `None` for the whole lattice.
    pub region: Option<[(usize, usize); 3]>,
    /// Every `stride`-th cell (>= 1).
    pub stride: usize,
    /// Point or cell data.
    pub centering: Centering,
}

impl Sampling {
    /// Every cell, as cell data.
    pub fn full() -> Self {
        Self {
            region: None,
            stride: 1,
            centering: Centering::Cell,
        }
    }
    /// Every `k`-th node, as point data.
    pub fn strided(k: usize) -> Self {
        Self {
            region: None,
            stride: k,
            centering: Centering::Point,
        }
    }
    /// Cells with z in [z0, z1), every cell, as cell data (a slab through a periodic depth).
    pub fn z_slab(lattice: &Lattice, z0: usize, z1: usize) -> Self {
        let [nx, ny, _] = lattice.cells;
        Self {
            region: Some([(0, nx), (0, ny), (z0, z1)]),
            stride: 1,
            centering: Centering::Cell,
        }
    }
}

/// The output grid of a sampling: sampled lattice indices per axis and the VTK geometry.
struct OutGrid {
    /// First lattice index of each output sample/block per axis.
    starts: [Vec<usize>; 3],
    /// VTK WholeExtent upper bounds (points).
    extent: [usize; 3],
    origin: [f64; 3],
    spacing: [f64; 3],
}

fn out_grid(l: &Lattice, s: &Sampling) -> Result<OutGrid> {
    if s.stride == 0 {
        return Err(OutputError::Invalid("stride must be >= 1".into()));
    }
    let region = s
        .region
        .unwrap_or([(0, l.cells[0]), (0, l.cells[1]), (0, l.cells[2])]);
    let mut starts: [Vec<usize>; 3] = Default::default();
    let mut extent = [0; 3];
    let mut origin = [0.0; 3];
    let mut spacing = [0.0; 3];
    for a in 0..3 {
        let (lo, hi) = region[a];
        if lo >= hi || hi > l.cells[a] {
            return Err(OutputError::Invalid(format!(
                "region [{lo}, {hi}) on axis {a} is empty or outside 0..{}",
                l.cells[a]
            )));
        }
        let k = s.stride;
        spacing[a] = l.spacing_m[a] * k as f64;
        match s.centering {
            Centering::Point => {
                starts[a] = (lo..hi).step_by(k).collect();
                // Points at node positions, cell centres.
                origin[a] = l.origin_m[a] + (lo as f64 + 0.5) * l.spacing_m[a];
                extent[a] = starts[a].len() - 1;
            }
            Centering::Cell => {
                // Whole blocks only: a trailing partial block is left out.
                let nblocks = (hi - lo) / k;
                if nblocks == 0 {
                    return Err(OutputError::Invalid(format!(
                        "stride {k} exceeds region [{lo}, {hi}) on axis {a}"
                    )));
                }
                starts[a] = (0..nblocks).map(|b| lo + b * k).collect();
                origin[a] = l.origin_m[a] + lo as f64 * l.spacing_m[a];
                extent[a] = nblocks;
            }
        }
    }
    Ok(OutGrid {
        starts,
        extent,
        origin,
        spacing,
    })
}

/// Write lattice fields as VTK ImageData (`.vti`), for example `excess_pressure_pa`,
/// `velocity` (m/s) and `solid_fraction`. Each field has one tuple per lattice cell in
/// `lattice.order`. Written atomically, streamed (one sampled array in memory at a time).
pub fn write_vti(
    path: &Path,
    lattice: &Lattice,
    sampling: &Sampling,
    fields: &[DataArray<'_>],
) -> Result<()> {
    let g = check_vti(lattice, sampling, fields)?;
    let mut f = AtomicFile::create(path)?;
    emit_vti(f.writer(), &g, lattice, sampling, fields).map_err(io_err(path))?;
    f.commit()
}

/// The `.vti` document as a string (see [`write_vti`]).
pub fn vti_string(
    lattice: &Lattice,
    sampling: &Sampling,
    fields: &[DataArray<'_>],
) -> Result<String> {
    let g = check_vti(lattice, sampling, fields)?;
    let mut out = Vec::new();
    emit_vti(&mut out, &g, lattice, sampling, fields).expect("writing to memory");
    Ok(to_string(out))
}

fn check_vti(lattice: &Lattice, sampling: &Sampling, fields: &[DataArray<'_>]) -> Result<OutGrid> {
    let g = out_grid(lattice, sampling)?;
    let n = lattice.len();
    for f in fields {
        let m = f.tuples()?;
        if m != n {
            return Err(OutputError::Invalid(format!(
                "field `{}` has {m} tuples for {n} lattice cells",
                f.name
            )));
        }
    }
    Ok(g)
}

fn emit_vti<W: Write>(
    w: &mut W,
    g: &OutGrid,
    lattice: &Lattice,
    sampling: &Sampling,
    fields: &[DataArray<'_>],
) -> io::Result<()> {
    let [ex, ey, ez] = g.extent;
    let extent = format!("0 {ex} 0 {ey} 0 {ez}");
    w.write_all(HEADER.as_bytes())?;
    w.write_all(b"<VTKFile type=\"ImageData\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">\n")?;
    writeln!(
        w,
        "  <ImageData WholeExtent=\"{extent}\" Origin=\"{:e} {:e} {:e}\" Spacing=\"{:e} {:e} {:e}\">",
        g.origin[0], g.origin[1], g.origin[2], g.spacing[0], g.spacing[1], g.spacing[2]
    )?;
    writeln!(w, "    <Piece Extent=\"{extent}\">")?;
    let (open, close) = match sampling.centering {
        Centering::Point => ("      <PointData>\n", "      </PointData>\n"),
        Centering::Cell => ("      <CellData>\n", "      </CellData>\n"),
    };
    w.write_all(open.as_bytes())?;
    let k = sampling.stride;
    let nout = g.starts.iter().map(Vec::len).product::<usize>();
    let block_mean = sampling.centering == Centering::Cell && k > 1;
    let inv = 1.0 / (k * k * k) as f64;
    for f in fields {
        let v = f.first_values();
        let nc = f.components();
        let vtk_type = if block_mean { "Float64" } else { v.vtk_type() };
        let mut raw = Vec::with_capacity(nout * nc * if block_mean { 8 } else { v.elem_bytes() });
        let mut acc = vec![0.0f64; nc];
        for &k0 in &g.starts[2] {
            for &j0 in &g.starts[1] {
                for &i0 in &g.starts[0] {
                    if !block_mean {
                        f.push_tuple_le(lattice.index(i0, j0, k0), &mut raw);
                        continue;
                    }
                    acc.iter_mut().for_each(|a| *a = 0.0);
                    for kk in k0..k0 + k {
                        for jj in j0..j0 + k {
                            for ii in i0..i0 + k {
                                let t = lattice.index(ii, jj, kk);
                                for (c, a) in acc.iter_mut().enumerate() {
                                    *a += f.get_f64(t, c);
                                }
                            }
                        }
                    }
                    acc.iter()
                        .for_each(|a| raw.extend_from_slice(&(a * inv).to_le_bytes()));
                }
            }
        }
        push_data_array(w, vtk_type, f.name, nc, &raw)?;
    }
    w.write_all(close.as_bytes())?;
    w.write_all(b"    </Piece>\n  </ImageData>\n</VTKFile>\n")
}

/// One dataset of a `.pvd` collection.
#[derive(Clone, Debug, PartialEq)]
pub struct PvdEntry {
    /// Simulated time (s).
    pub time_s: f64,
    /// Part index: datasets of one time with different parts are shown together
    /// (for example 0 = particles, 1 = fluid).
    pub part: u32,
    /// Block name shown by ParaView (`particles`, `fluid`).
    pub name: String,
    /// File path relative to the `.pvd`.
    pub file: String,
}

/// A `.pvd` time collection, rewritten atomically after each added dataset.
#[derive(Clone, Debug)]
pub struct PvdCollection {
    path: std::path::PathBuf,
    entries: Vec<PvdEntry>,
}

impl PvdCollection {
    /// Start a new collection at `path` (nothing is written until [`PvdCollection::add`]).
    pub fn create(path: &Path) -> Self {
        Self {
            path: path.to_path_buf(),
            entries: Vec::new(),
        }
    }

    /// Continue a collection after a resume at `resume_time_s`: entries with a later time are
    /// dropped (their files will be written again) and the file is rewritten. A missing
    /// file gives an empty collection.
    pub fn open_for_resume(path: &Path, resume_time_s: f64) -> Result<Self> {
        let entries = match std::fs::read_to_string(path) {
            Ok(t) => parse_pvd(path, &t)?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => {
                return Err(OutputError::Io {
                    path: path.to_path_buf(),
                    source: e,
                })
            }
        };
        let mut c = Self {
            path: path.to_path_buf(),
            entries: entries
                .into_iter()
                .filter(|e| e.time_s <= resume_time_s)
                .collect(),
        };
        c.write()?;
        Ok(c)
    }

    /// The entries, in time order.
    pub fn entries(&self) -> &[PvdEntry] {
        &self.entries
    }

    /// Add (or replace, for the same time and part) a dataset and rewrite the file atomically.
    pub fn add(&mut self, entry: PvdEntry) -> Result<()> {
        if entry.file.contains(['"', '<', '>', '&']) || entry.name.contains(['"', '<', '>', '&']) {
            return Err(OutputError::Invalid(format!(
                "pvd entry {entry:?} has XML specials"
            )));
        }
        self.entries
            .retain(|e| !(e.time_s == entry.time_s && e.part == entry.part));
        self.entries.push(entry);
        self.entries
            .sort_by(|a, b| a.time_s.total_cmp(&b.time_s).then(a.part.cmp(&b.part)));
        self.write()
    }

    fn write(&mut self) -> Result<()> {
        let mut xml = String::from(HEADER);
        xml.push_str("<VTKFile type=\"Collection\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">\n  <Collection>\n");
        for e in &self.entries {
            let mut t = String::new();
            super::series::format_value(e.time_s, &mut t);
            // Into a `String`: cannot fail.
            let _ = writeln!(
                xml,
                "    <DataSet timestep=\"{t}\" group=\"\" part=\"{}\" name=\"{}\" file=\"{}\"/>",
                e.part, e.name, e.file
            );
        }
        xml.push_str("  </Collection>\n</VTKFile>\n");
        write_atomic(&self.path, xml.as_bytes())
    }
}

fn attr<'t>(tag: &'t str, key: &str) -> Option<&'t str> {
    let pat = format!(" {key}=\"");
    let start = tag.find(&pat)? + pat.len();
    let len = tag[start..].find('"')?;
    Some(&tag[start..start + len])
}

fn parse_pvd(path: &Path, text: &str) -> Result<Vec<PvdEntry>> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let Some(pos) = line.find("<DataSet ") else {
            continue;
        };
        let tag = &line[pos..];
        let bad = |m: &str| OutputError::Parse {
            path: path.to_path_buf(),
            line: n + 1,
            message: m.into(),
        };
        let time_s = attr(tag, "timestep")
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| bad("DataSet without a numeric timestep"))?;
        let part = attr(tag, "part").and_then(|s| s.parse().ok()).unwrap_or(0);
        let name = attr(tag, "name").unwrap_or("").to_string();
        let file = attr(tag, "file")
            .ok_or_else(|| bad("DataSet without file"))?
            .to_string();
        out.push(PvdEntry {
            time_s,
            part,
            name,
            file,
        });
    }
    Ok(out)
}
