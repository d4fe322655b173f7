//! VTK XML output: the files are well-formed XML with the structure ParaView expects, and the
//! base64 arrays decode (UInt64 byte-count header, little endian) to the values written, for
//! particles (.vtp), the fluid with and without stride or slab (.vti), and the .pvd collection.

use base64::Engine as _;
use lbdem::output::vtk::{
    vti_string, vtp_string, write_vtp, Centering, DataArray, Lattice, MemoryOrder, PvdCollection,
    PvdEntry, Sampling, Values,
};
use std::collections::HashMap;

/// A parsed element: tag name, attributes, text content (for leaf elements).
#[derive(Debug)]
struct Elem {
    name: String,
    attrs: HashMap<String, String>,
    text: String,
}

/// A small XML checker: every start tag is closed in order (well-formed nesting), one root;
/// returns every element in document order.
fn parse_xml(doc: &str) -> Vec<Elem> {
    let body = doc
        .strip_prefix("<?xml version=\"1.0\"?>\n")
        .expect("XML declaration");
    let mut stack: Vec<usize> = Vec::new();
    let mut out: Vec<Elem> = Vec::new();
    let mut rest = body;
    let mut roots = 0;
    while let Some(lt) = rest.find('<') {
        let text = &rest[..lt];
        if let Some(&top) = stack.last() {
            out[top].text.push_str(text.trim());
        } else {
            assert!(text.trim().is_empty(), "text outside the root: {text:?}");
        }
        let gt = rest[lt..].find('>').expect("unclosed tag") + lt;
        let tag = &rest[lt + 1..gt];
        rest = &rest[gt + 1..];
        if let Some(name) = tag.strip_prefix('/') {
            let open = stack.pop().expect("close without open");
            assert_eq!(out[open].name, name, "mismatched close tag");
            continue;
        }
        let self_closing = tag.ends_with('/');
        let tag = tag.trim_end_matches('/');
        let mut parts = tag.splitn(2, ' ');
        let name = parts.next().unwrap().to_string();
        let mut attrs = HashMap::new();
        let mut a = parts.next().unwrap_or("").trim();
        while !a.is_empty() {
            let eq = a.find("=\"").expect("attribute without =\"");
            let key = a[..eq].trim().to_string();
            let end = a[eq + 2..].find('"').expect("unterminated attribute") + eq + 2;
            assert!(
                attrs.insert(key, a[eq + 2..end].to_string()).is_none(),
                "duplicate attribute"
            );
            a = a[end + 1..].trim();
        }
        if stack.is_empty() {
            roots += 1;
        }
        out.push(Elem {
            name,
            attrs,
            text: String::new(),
        });
        if !self_closing {
            stack.push(out.len() - 1);
        }
    }
    assert!(stack.is_empty(), "unclosed elements");
    assert!(rest.trim().is_empty());
    assert_eq!(roots, 1, "one root element");
    out
}

/// Decode a binary DataArray: base64 of (u64 byte count, raw little-endian bytes).
fn decode(e: &Elem) -> Vec<u8> {
    assert_eq!(e.attrs["format"], "binary");
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(e.text.as_bytes())
        .unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    assert_eq!(n, bytes.len() - 8, "header byte count");
    bytes[8..].to_vec()
}
fn f64s(b: &[u8]) -> Vec<f64> {
    b.chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect()
}
fn f32s(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect()
}
fn i64s(b: &[u8]) -> Vec<i64> {
    b.chunks_exact(8)
        .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
        .collect()
}
fn array<'e>(els: &'e [Elem], name: &str) -> &'e Elem {
    els.iter()
        .find(|e| e.name == "DataArray" && e.attrs["Name"] == name)
        .unwrap_or_else(|| panic!("no array {name}"))
}

#[test]
fn particles_vtp_round_trip() {
    let n = 7;
    let pos: Vec<[f64; 3]> = (0..n)
        .map(|i| [i as f64 * 1e-3, 2e-3 + i as f64 * 1e-4, 4e-3])
        .collect();
    let id: Vec<u64> = (0..n as u64).map(|i| 1000 + i).collect();
    let diam = vec![0.8e-3; n];
    let vel: Vec<[f64; 3]> = (0..n).map(|i| [0.1 * i as f64, -0.01, 1.0 / 3.0]).collect();
    let wx: Vec<f32> = (0..n).map(|i| i as f32 * 0.5).collect();
    let wy = vec![1.5f32; n];
    let wz = vec![-2.25f32; n];
    let arrays = [
        DataArray::scalar("id", Values::U64(&id)),
        DataArray::scalar("diameter", Values::F64(&diam)),
        DataArray::vec3_f64("velocity", &vel),
        DataArray::soa(
            "angular_velocity",
            vec![Values::F32(&wx), Values::F32(&wy), Values::F32(&wz)],
        ),
    ];
    let xml = vtp_string(&DataArray::vec3_f64("p", &pos), &arrays).unwrap();
    let els = parse_xml(&xml);
    let root = &els[0];
    assert_eq!(root.name, "VTKFile");
    assert_eq!(root.attrs["type"], "PolyData");
    assert_eq!(root.attrs["header_type"], "UInt64");
    assert_eq!(root.attrs["byte_order"], "LittleEndian");
    let piece = els.iter().find(|e| e.name == "Piece").unwrap();
    assert_eq!(piece.attrs["NumberOfPoints"], n.to_string());
    assert_eq!(piece.attrs["NumberOfVerts"], n.to_string());
    let names: Vec<&str> = els.iter().map(|e| e.name.as_str()).collect();
    for want in ["PolyData", "PointData", "Points", "Verts"] {
        assert!(names.contains(&want), "{want} missing");
    }

    let v = array(&els, "velocity");
    assert_eq!(v.attrs["type"], "Float64");
    assert_eq!(v.attrs["NumberOfComponents"], "3");
    assert_eq!(f64s(&decode(v)), vel.as_flattened());
    let w = array(&els, "angular_velocity");
    assert_eq!(w.attrs["type"], "Float32");
    let wd = f32s(&decode(w));
    for i in 0..n {
        assert_eq!(
            [wd[3 * i], wd[3 * i + 1], wd[3 * i + 2]],
            [wx[i], wy[i], wz[i]]
        );
    }
    let idd = decode(array(&els, "id"));
    assert_eq!(array(&els, "id").attrs["type"], "UInt64");
    assert_eq!(
        idd.chunks_exact(8)
            .map(|c| u64::from_le_bytes(c.try_into().unwrap()))
            .collect::<Vec<_>>(),
        id
    );
    assert_eq!(f64s(&decode(array(&els, "Points"))), pos.as_flattened());
    assert_eq!(
        i64s(&decode(array(&els, "connectivity"))),
        (0..n as i64).collect::<Vec<_>>()
    );
    assert_eq!(
        i64s(&decode(array(&els, "offsets"))),
        (1..=n as i64).collect::<Vec<_>>()
    );

    // The file written is the string, atomically (no temporary left behind).
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("particles_0000000100.vtp");
    write_vtp(&path, &DataArray::vec3_f64("p", &pos), &arrays).unwrap();
    assert_eq!(std::fs::read_to_string(&path).unwrap(), xml);
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);

    // An array of the wrong length is refused.
    let short = vec![1.0; n - 1];
    let bad = vtp_string(
        &DataArray::vec3_f64("p", &pos),
        &[DataArray::scalar("d", Values::F64(&short))],
    );
    assert!(bad.is_err());
}

/// A lattice field with a known value per cell: f = i + 10 j + 100 k.
fn field(l: &Lattice) -> Vec<f32> {
    let [nx, ny, nz] = l.cells;
    let mut f = vec![0.0f32; nx * ny * nz];
    for i in 0..nx {
        for j in 0..ny {
            for k in 0..nz {
                let idx = match l.order {
                    MemoryOrder::XFastest => i + nx * (j + ny * k),
                    MemoryOrder::ZFastest => k + nz * (j + ny * i),
                };
                f[idx] = (i + 10 * j + 100 * k) as f32;
            }
        }
    }
    f
}

fn image_attrs(els: &[Elem]) -> (String, Vec<f64>, Vec<f64>) {
    let img = els.iter().find(|e| e.name == "ImageData").unwrap();
    let piece = els.iter().find(|e| e.name == "Piece").unwrap();
    assert_eq!(piece.attrs["Extent"], img.attrs["WholeExtent"]);
    let nums = |s: &str| {
        s.split(' ')
            .map(|x| x.parse::<f64>().unwrap())
            .collect::<Vec<_>>()
    };
    (
        img.attrs["WholeExtent"].clone(),
        nums(&img.attrs["Origin"]),
        nums(&img.attrs["Spacing"]),
    )
}

#[test]
fn fluid_vti_full_strided_block_and_slab() {
    let dx = 4e-5;
    let l = Lattice {
        cells: [6, 4, 3],
        spacing_m: [dx; 3],
        origin_m: [0.0; 3],
        order: MemoryOrder::ZFastest,
    };
    let p = field(&l);
    let ux: Vec<f32> = p.iter().map(|v| v * 0.5).collect();
    let zero = vec![0.0f32; p.len()];
    let fields = [
        DataArray::scalar("excess_pressure_pa", Values::F32(&p)),
        DataArray::soa(
            "velocity",
            vec![Values::F32(&ux), Values::F32(&zero), Values::F32(&zero)],
        ),
    ];
    let f = |i: usize, j: usize, k: usize| (i + 10 * j + 100 * k) as f32;

    // Every cell as cell data: VTK order (x fastest) regardless of the memory order.
    let els = parse_xml(&vti_string(&l, &Sampling::full(), &fields).unwrap());
    assert_eq!(els[0].attrs["type"], "ImageData");
    assert!(els.iter().any(|e| e.name == "CellData"));
    let (ext, origin, spacing) = image_attrs(&els);
    assert_eq!(ext, "0 6 0 4 0 3");
    assert_eq!(origin, [0.0; 3]);
    assert_eq!(spacing, [dx; 3]);
    let got = f32s(&decode(array(&els, "excess_pressure_pa")));
    let mut want = Vec::new();
    for k in 0..3 {
        for j in 0..4 {
            for i in 0..6 {
                want.push(f(i, j, k));
            }
        }
    }
    assert_eq!(got, want);
    let vel = f32s(&decode(array(&els, "velocity")));
    assert_eq!(vel.len(), 3 * want.len());
    assert!(vel
        .chunks(3)
        .zip(&want)
        .all(|(v, w)| v == [0.5 * w, 0.0, 0.0]));

    // Stride 2 as point data: nodes 0, 2, 4 in x, 0, 2 in y and z, at cell centres.
    let els = parse_xml(&vti_string(&l, &Sampling::strided(2), &fields).unwrap());
    assert!(els.iter().any(|e| e.name == "PointData"));
    let (ext, origin, spacing) = image_attrs(&els);
    assert_eq!(ext, "0 2 0 1 0 1");
    assert!(origin.iter().all(|o| (o - 0.5 * dx).abs() < 1e-18));
    assert!(spacing.iter().all(|s| (s - 2.0 * dx).abs() < 1e-18));
    let got = f32s(&decode(array(&els, "excess_pressure_pa")));
    let mut want = Vec::new();
    for k in [0, 2] {
        for j in [0, 2] {
            for i in [0, 2, 4] {
                want.push(f(i, j, k));
            }
        }
    }
    assert_eq!(got, want);

    // Stride 2 as cell data: means over whole 2x2x2 blocks (the last z layer is dropped); the
    // mean of a linear field over a block is its value at the block centre.
    let s = Sampling {
        region: None,
        stride: 2,
        centering: Centering::Cell,
    };
    let els = parse_xml(&vti_string(&l, &s, &fields).unwrap());
    let (ext, _, _) = image_attrs(&els);
    assert_eq!(ext, "0 3 0 2 0 1");
    let a = array(&els, "excess_pressure_pa");
    assert_eq!(a.attrs["type"], "Float64");
    let got = f64s(&decode(a));
    let mut want = Vec::new();
    for j in 0..2 {
        for i in 0..3 {
            want.push((2 * i) as f64 + 0.5 + 10.0 * ((2 * j) as f64 + 0.5) + 100.0 * 0.5);
        }
    }
    assert_eq!(got.len(), want.len());
    assert!(
        got.iter().zip(&want).all(|(g, w)| (g - w).abs() < 1e-12),
        "{got:?} vs {want:?}"
    );

    // A z slab [1, 2): one layer, origin at its lower face.
    let els = parse_xml(&vti_string(&l, &Sampling::z_slab(&l, 1, 2), &fields).unwrap());
    let (ext, origin, _) = image_attrs(&els);
    assert_eq!(ext, "0 6 0 4 0 1");
    assert!((origin[2] - dx).abs() < 1e-18);
    let got = f32s(&decode(array(&els, "excess_pressure_pa")));
    assert_eq!(got.len(), 24);
    assert_eq!(got[7], f(1, 1, 1));

    // Bad samplings are refused.
    let bad = Sampling {
        region: Some([(0, 6), (0, 4), (2, 9)]),
        stride: 1,
        centering: Centering::Cell,
    };
    assert!(vti_string(&l, &bad, &fields).is_err());
    assert!(vti_string(&l, &Sampling::strided(0), &fields).is_err());
}

#[test]
fn pvd_collection_append_replace_and_resume() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("series.pvd");
    let entry = |t: f64, part: u32, name: &str| PvdEntry {
        time_s: t,
        part,
        name: name.into(),
        file: format!(
            "{name}_{:010}.{}",
            (t * 1e3) as u64,
            if part == 0 { "vtp" } else { "vti" }
        ),
    };
    let mut c = PvdCollection::create(&path);
    for t in [0.0, 0.08, 0.16, 0.24] {
        c.add(entry(t, 0, "particles")).unwrap();
        c.add(entry(t, 1, "fluid")).unwrap();
    }
    // Writing the same time and part again replaces it.
    c.add(entry(0.16, 1, "fluid")).unwrap();
    assert_eq!(c.entries().len(), 8);
    let els = parse_xml(&std::fs::read_to_string(&path).unwrap());
    assert_eq!(els[0].attrs["type"], "Collection");
    let ds: Vec<&Elem> = els.iter().filter(|e| e.name == "DataSet").collect();
    assert_eq!(ds.len(), 8);
    assert_eq!(ds[3].attrs["timestep"], "0.08");
    assert_eq!(ds[3].attrs["part"], "1");
    assert_eq!(ds[3].attrs["file"], "fluid_0000000080.vti");

    // Resume from a checkpoint at 0.1 s: the later entries go; they will be written again.
    let mut c = PvdCollection::open_for_resume(&path, 0.1).unwrap();
    assert_eq!(c.entries().len(), 4);
    assert_eq!(c.entries()[3], entry(0.08, 1, "fluid"));
    c.add(entry(0.16, 0, "particles")).unwrap();
    let els = parse_xml(&std::fs::read_to_string(&path).unwrap());
    assert_eq!(els.iter().filter(|e| e.name == "DataSet").count(), 5);
    // A missing collection resumes empty.
    let c = PvdCollection::open_for_resume(&dir.path().join("none.pvd"), 1.0).unwrap();
    assert!(c.entries().is_empty());
}

#[test]
fn vti_file_is_the_string_written_atomically() {
    use lbdem::output::vtk::write_vti;
    let l = Lattice {
        cells: [8, 5, 4],
        spacing_m: [1e-4; 3],
        origin_m: [1e-3, 0.0, 0.0],
        order: MemoryOrder::XFastest,
    };
    let p = field(&l);
    let fields = [DataArray::scalar("solid_fraction", Values::F32(&p))];
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(lbdem::output::fluid_vti_name(1200));
    assert!(path.ends_with("fluid_0000001200.vti"));
    write_vti(&path, &l, &Sampling::strided(3), &fields).unwrap();
    assert_eq!(
        std::fs::read_to_string(&path).unwrap(),
        vti_string(&l, &Sampling::strided(3), &fields).unwrap()
    );
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        1,
        "no temporary left"
    );
    // A refused write leaves nothing behind.
    let bad = [DataArray::scalar("short", Values::F32(&p[1..]))];
    assert!(write_vti(&dir.path().join("bad.vti"), &l, &Sampling::full(), &bad).is_err());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

/// Throughput of the .vti writer (run with --ignored --nocapture); a measurement, not a check.
#[test]
#[ignore]
fn vti_write_throughput() {
    use lbdem::output::vtk::write_vti;
    let l = Lattice {
        cells: [160, 120, 32],
        spacing_m: [4e-5; 3],
        origin_m: [0.0; 3],
        order: MemoryOrder::XFastest,
    };
    let n = l.cells.iter().product::<usize>();
    let p: Vec<f32> = (0..n).map(|i| i as f32 * 1e-3).collect();
    let fields = [
        DataArray::scalar("excess_pressure_pa", Values::F32(&p)),
        DataArray::soa(
            "velocity",
            vec![Values::F32(&p), Values::F32(&p), Values::F32(&p)],
        ),
        DataArray::scalar("solid_fraction", Values::F32(&p)),
    ];
    let dir = tempfile::tempdir().unwrap();
    for (label, s) in [
        ("full", Sampling::full()),
        ("stride 2 points", Sampling::strided(2)),
        (
            "stride 2 block means",
            Sampling {
                region: None,
                stride: 2,
                centering: Centering::Cell,
            },
        ),
    ] {
        let path = dir.path().join("f.vti");
        let t0 = std::time::Instant::now();
        write_vti(&path, &l, &s, &fields).unwrap();
        let dt = t0.elapsed().as_secs_f64();
        let raw_mb = (n * 5 * 4) as f64 / 1e6;
        let file_mb = std::fs::metadata(&path).unwrap().len() as f64 / 1e6;
        eprintln!("{label}: {n} cells, {raw_mb:.1} MB of lattice fields read in {dt:.3} s = {:.0} MB/s, file {file_mb:.1} MB", raw_mb / dt);
    }
}

/// Writes a small particle file, fluid files and their collection; with LBDEM_VTK_DIR set they
/// are kept there, so an external reader (ParaView, VTK's Python readers) can open them.
#[test]
fn sample_files_for_external_readers() {
    use lbdem::output::vtk::{write_vti, write_vtp};
    let keep = std::env::var_os("LBDEM_VTK_DIR").map(std::path::PathBuf::from);
    let tmp = tempfile::tempdir().unwrap();
    let dir = keep.unwrap_or_else(|| tmp.path().to_path_buf());
    std::fs::create_dir_all(&dir).unwrap();
    let pos: Vec<[f64; 3]> = (0..4).map(|i| [i as f64 * 1e-3, 1e-3, 2e-3]).collect();
    let id: Vec<u64> = (0..4).collect();
    let vel: Vec<[f64; 3]> = (0..4).map(|i| [i as f64, 0.0, -1.0]).collect();
    write_vtp(
        &dir.join("particles_0000000010.vtp"),
        &DataArray::vec3_f64("p", &pos),
        &[
            DataArray::scalar("id", Values::U64(&id)),
            DataArray::vec3_f64("velocity", &vel),
        ],
    )
    .unwrap();
    let l = Lattice {
        cells: [6, 4, 3],
        spacing_m: [1e-3; 3],
        origin_m: [0.0; 3],
        order: MemoryOrder::ZFastest,
    };
    let p = field(&l);
    let fields = [
        DataArray::scalar("excess_pressure_pa", Values::F32(&p)),
        DataArray::soa(
            "velocity",
            vec![Values::F32(&p), Values::F32(&p), Values::F32(&p)],
        ),
    ];
    write_vti(&dir.join("fluid_full.vti"), &l, &Sampling::full(), &fields).unwrap();
    write_vti(
        &dir.join("fluid_stride2.vti"),
        &l,
        &Sampling::strided(2),
        &fields,
    )
    .unwrap();
    let blocks = Sampling {
        region: None,
        stride: 2,
        centering: Centering::Cell,
    };
    write_vti(&dir.join("fluid_blocks2.vti"), &l, &blocks, &fields).unwrap();
    let mut c = PvdCollection::create(&dir.join("series.pvd"));
    c.add(PvdEntry {
        time_s: 0.0,
        part: 0,
        name: "particles".into(),
        file: "particles_0000000010.vtp".into(),
    })
    .unwrap();
    c.add(PvdEntry {
        time_s: 0.0,
        part: 1,
        name: "fluid".into(),
        file: "fluid_full.vti".into(),
    })
    .unwrap();
    assert!(std::fs::read_dir(&dir).unwrap().count() >= 5);
}
