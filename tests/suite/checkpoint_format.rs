//! Checkpoint container: round trips, typed errors, corruption and truncation detection,
//! atomic writes and failed writes.

use lbdem::checkpoint::{
    Checkpoint, CheckpointError, CheckpointWriter, Filter, Header, Lineage, SectionKind, Setting,
    WriteOptions, FORMAT_VERSION,
};
use lbdem::testing::fluid as bench;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Contact {
    i: u32,
    j: u32,
    spring: [f64; 3],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Clock {
    step: u64,
    time_s: f64,
    contacts: Vec<Contact>,
    removed_walls: Vec<String>,
    rng: rand_chacha::ChaCha8Rng,
}

fn clock() -> Clock {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let _: u64 = rng.random();
    Clock {
        step: 1234,
        time_s: 0.125,
        contacts: vec![
            Contact {
                i: 0,
                j: 3,
                spring: [1e-9, -2e-10, 0.0],
            },
            Contact {
                i: 2,
                j: 5,
                spring: [f64::MIN_POSITIVE / 4.0, -0.0, 3.5],
            },
        ],
        removed_walls: vec!["gate".into()],
        rng,
    }
}

fn header() -> Header {
    let mut h = Header::new("deposition-loose", 1234, 0.125);
    // Fixed, so that headers built at different instants compare equal.
    h.created_unix_s = 1_700_000_000;
    h.lineage_time_s = 2.125;
    h.job_text = "name = \"deposition-loose\"\n[time]\nend = 1.0\n".into();
    h.state_hash = 0xdead_beef_1234_5678;
    h.lineage = Some(Lineage {
        parent_hash: 42,
        parent_path: "runs/parent/checkpoints/final.lbdem".into(),
        parent_job_name: "parent".into(),
        parent_step: 99,
        parent_time_s: 2.0,
    });
    h.extra.push(("grid".into(), "40x30x8".into()));
    h
}

/// f32 values including the awkward ones: signed zero, infinities, NaN payloads, subnormals.
fn f32_data(n: usize) -> Vec<f32> {
    let mut v: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin() * 1e-3).collect();
    v.extend([
        -0.0,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::from_bits(0x7fc0_1234),
        f32::MIN_POSITIVE / 8.0,
    ]);
    v
}

fn f64_data(n: usize) -> Vec<f64> {
    let mut v: Vec<f64> = (0..n).map(|i| 1.0 + (i as f64).sqrt() * 1e-12).collect();
    v.extend([-0.0, f64::from_bits(0x7ff8_0000_0000_beef), 5e-324]);
    v
}

fn write_sample(path: &Path, n: usize, opts: &WriteOptions) -> lbdem::checkpoint::WriteStats {
    let f = f32_data(n);
    let d = f64_data(n);
    let mut w = CheckpointWriter::new(header());
    w.add_serde("clock", &clock()).unwrap();
    w.add_f32("lbm.f", &f);
    w.add_f64("dem.x", &d);
    w.add_f64("empty", &[]);
    w.add_bytes("blob", b"opaque bytes");
    w.write_atomic(path, opts).unwrap()
}

fn bits32(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}
fn bits64(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Reads everything the sample holds and compares it bitwise.
fn read_and_compare(c: &Checkpoint, n: usize) -> Result<(), CheckpointError> {
    c.verify()?;
    let k: Clock = c.read_serde("clock")?;
    let f = c.read_f32("lbm.f")?;
    let d = c.read_f64("dem.x")?;
    let e = c.read_f64("empty")?;
    let b = c.read_bytes("blob")?;
    assert_eq!(c.header(), &with_version(header()));
    assert_eq!(k, clock());
    assert_eq!(bits32(&f), bits32(&f32_data(n)));
    assert_eq!(bits64(&d), bits64(&f64_data(n)));
    assert!(e.is_empty());
    assert_eq!(b, b"opaque bytes");
    Ok(())
}

fn with_version(mut h: Header) -> Header {
    h.format_version = FORMAT_VERSION;
    h
}

#[test]
fn round_trip_bitwise_with_and_without_shuffle() {
    let dir = tempfile::tempdir().unwrap();
    for shuffle in [true, false] {
        for threads in [1, 2] {
            let path = dir.path().join(format!("s{shuffle}-t{threads}.lbdem"));
            let opts = WriteOptions {
                zstd_level: 3,
                threads,
                filters: shuffle,
            };
            let stats = write_sample(&path, 5000, &opts);
            let c = Checkpoint::open(&path).unwrap();
            read_and_compare(&c, 5000).unwrap();
            assert_eq!(stats.file_hash, c.file_hash());
            assert_eq!(stats.stored_bytes, std::fs::metadata(&path).unwrap().len());
            assert_eq!(
                stats.raw_bytes,
                c.sections().iter().map(|s| s.raw_bytes).sum::<u64>()
            );
            let f = c.sections().iter().find(|s| s.name == "lbm.f").unwrap();
            assert_eq!(f.kind, SectionKind::F32);
            let expect = if shuffle {
                Filter::Shuffle
            } else {
                Filter::None
            };
            assert_eq!(f.filter, expect);
            assert_eq!(f.raw_bytes, 4 * 5005);
            assert_eq!(c.header().extra("grid"), Some("40x30x8"));
        }
    }
}

#[test]
fn multi_frame_sections_round_trip_and_bytes_do_not_depend_on_threads() {
    // 196608 cells x 19 directions: 29.9 MB in f64 (2 frames of 16 MiB), 14.9 MB in f32.
    let dir = tempfile::tempdir().unwrap();
    let f64s = bench::fluid_in_motion([64, 64, 48], 3);
    let f32s = bench::to_f32(&f64s);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let mut files = Vec::new();
    // The third file gives the same arrays as 19 parts (a padded lattice's packed directions):
    // a frame boundary falls inside a part, so one frame is gathered across two parts.
    for (threads, parts) in [(1, false), (2, false), (2, true)] {
        let path = dir.path().join(format!("big{threads}{parts}.lbdem"));
        let mut h = Header::new("big", 1, 0.0);
        h.created_unix_s = 0;
        let mut w = CheckpointWriter::new(h);
        if parts {
            w.add_f64_parts("f64", f64s.chunks(f64s.len() / 19).collect());
            w.add_f32_parts("f32", f32s.chunks(f32s.len() / 19).collect());
        } else {
            w.add_f64("f64", &f64s);
            w.add_f32("f32", &f32s);
        }
        let opts = WriteOptions {
            zstd_level: 3,
            threads,
            filters: true,
        };
        pool.install(|| w.write_atomic(&path, &opts)).unwrap();
        let c = Checkpoint::open(&path).unwrap();
        c.verify().unwrap();
        assert_eq!(c.section("f64").unwrap().frame_bytes.len(), 2);
        assert_eq!(c.section("f32").unwrap().frame_bytes.len(), 1);
        let (a, b) = pool.install(|| (c.read_f64("f64").unwrap(), c.read_f32("f32").unwrap()));
        assert_eq!(bits64(&a), bits64(&f64s));
        assert_eq!(bits32(&b), bits32(&f32s));
        files.push(std::fs::read(&path).unwrap());
    }
    assert!(
        files[0] == files[1],
        "file bytes depend on the thread count"
    );
    assert!(
        files[0] == files[2],
        "a section given in parts is stored differently"
    );
}

#[test]
fn typed_errors_for_missing_and_mistyped_sections_and_duplicates() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.lbdem");
    write_sample(&path, 10, &WriteOptions::default());
    let c = Checkpoint::open(&path).unwrap();
    assert!(matches!(
        c.read_f32("nope"),
        Err(CheckpointError::NoSuchSection { .. })
    ));
    assert!(matches!(
        c.read_f64("lbm.f"),
        Err(CheckpointError::WrongKind {
            expected: SectionKind::F64,
            found: SectionKind::F32,
            ..
        })
    ));
    assert!(matches!(
        c.read_serde::<Clock>("lbm.f"),
        Err(CheckpointError::WrongKind { .. })
    ));
    // A serde section read as the wrong type is an error, not garbage.
    assert!(c.read_serde::<Vec<String>>("clock").is_err());

    let mut w = CheckpointWriter::new(Header::new("dup", 0, 0.0));
    w.add_f32("x", &[1.0]);
    w.add_f64("x", &[1.0]);
    let dup = dir.path().join("dup.lbdem");
    let e = w.write_atomic(&dup, &WriteOptions::default()).unwrap_err();
    assert!(matches!(e, CheckpointError::DuplicateSection { .. }), "{e}");
    assert!(!dup.exists());
}

#[test]
fn wrong_magic_and_newer_version_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.lbdem");
    write_sample(&path, 10, &WriteOptions::default());
    let bytes = std::fs::read(&path).unwrap();

    let other = dir.path().join("other.lbdem");
    std::fs::write(
        &other,
        b"PK\x03\x04 a zip file, not a checkpoint at all.......",
    )
    .unwrap();
    let e = Checkpoint::open(&other).unwrap_err();
    assert!(matches!(e, CheckpointError::NotACheckpoint { .. }), "{e}");
    assert!(e.to_string().contains("not an lbdem checkpoint"), "{e}");

    // A file from a future version: same prefix shape, version 2, valid header checksum.
    let mut newer = bytes.clone();
    newer[8..12].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
    let header_len = u64::from_le_bytes(newer[16..24].try_into().unwrap()) as usize;
    let end = 24 + header_len;
    let sum = xxhash_rust::xxh3::xxh3_64(&newer[..end]);
    newer[end..end + 8].copy_from_slice(&sum.to_le_bytes());
    let newer_path = dir.path().join("newer.lbdem");
    std::fs::write(&newer_path, &newer).unwrap();
    let e = Checkpoint::open(&newer_path).unwrap_err();
    match &e {
        CheckpointError::UnsupportedVersion {
            found, supported, ..
        } => {
            assert_eq!(*found, FORMAT_VERSION + 1);
            assert_eq!(*supported, FORMAT_VERSION);
        }
        other => panic!("expected UnsupportedVersion, got {other}"),
    }
    assert!(
        e.to_string()
            .contains(&format!("format version {}", FORMAT_VERSION + 1)),
        "{e}"
    );
}

/// Opens and reads everything; `Ok` only if every check passed and every value is bitwise right.
fn load_all(path: &Path, n: usize) -> Result<(), CheckpointError> {
    let c = Checkpoint::open(path)?;
    // Every read must fail on its own too (not only verify): check each independently.
    let reads: [Result<(), CheckpointError>; 5] = [
        c.read_serde::<Clock>("clock")
            .map(|k| assert_eq!(k, clock())),
        c.read_f32("lbm.f")
            .map(|f| assert_eq!(bits32(&f), bits32(&f32_data(n)))),
        c.read_f64("dem.x")
            .map(|d| assert_eq!(bits64(&d), bits64(&f64_data(n)))),
        c.read_f64("empty").map(|e| assert!(e.is_empty())),
        c.read_bytes("blob").map(|b| assert_eq!(b, b"opaque bytes")),
    ];
    let verify = c.verify();
    let any_read_failed = reads.iter().any(|r| r.is_err());
    // verify fails exactly when some section fails its checksum.
    assert_eq!(
        verify.is_err(),
        any_read_failed,
        "verify and reads disagree"
    );
    for r in reads {
        r?;
    }
    assert_eq!(c.header(), &with_version(header()));
    verify
}

#[test]
fn every_flipped_byte_is_detected() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.lbdem");
    let n = 300;
    write_sample(&path, n, &WriteOptions::default());
    load_all(&path, n).unwrap();
    let good = std::fs::read(&path).unwrap();
    let bad = dir.path().join("bad.lbdem");
    let mut detected = 0;
    // Every byte position, alternating the flipped bit (low bit, high bit, middle bit).
    for pos in 0..good.len() {
        let mut b = good.clone();
        b[pos] ^= [0x01u8, 0x80, 0x10][pos % 3];
        std::fs::write(&bad, &b).unwrap();
        match load_all(&bad, n) {
            Ok(()) => panic!("flip at byte {pos} of {} was not detected", good.len()),
            Err(_) => detected += 1,
        }
    }
    assert_eq!(detected, good.len());
    assert!(good.len() > 1000, "sample too small to be meaningful");
}

#[test]
fn every_truncation_is_detected() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.lbdem");
    let n = 300;
    write_sample(&path, n, &WriteOptions::default());
    let good = std::fs::read(&path).unwrap();
    let bad = dir.path().join("cut.lbdem");
    for len in 0..good.len() {
        std::fs::write(&bad, &good[..len]).unwrap();
        let e = load_all(&bad, n).expect_err("truncation not detected");
        assert!(
            matches!(
                e,
                CheckpointError::Truncated { .. }
                    | CheckpointError::Corrupt { .. }
                    | CheckpointError::NotACheckpoint { .. }
            ),
            "length {len}: {e}"
        );
    }
    // Appended garbage is also rejected (the end marker is no longer last).
    let mut longer = good.clone();
    longer.extend_from_slice(b"xx");
    std::fs::write(&bad, &longer).unwrap();
    assert!(load_all(&bad, n).is_err());
}

fn temp_files(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-"))
        .collect()
}

#[test]
fn write_replaces_atomically_and_leaves_no_temp_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ckpt-0000000001.lbdem");
    let mut w = CheckpointWriter::new(Header::new("a", 1, 0.0));
    w.add_f64("x", &[1.0, 2.0]);
    let first = w.write_atomic(&path, &WriteOptions::default()).unwrap();
    let mut w = CheckpointWriter::new(Header::new("a", 2, 0.5));
    w.add_f64("x", &[3.0]);
    let second = w.write_atomic(&path, &WriteOptions::default()).unwrap();
    assert_ne!(first.file_hash, second.file_hash);
    let c = Checkpoint::open(&path).unwrap();
    assert_eq!(c.header().step, 2);
    assert_eq!(c.read_f64("x").unwrap(), vec![3.0]);
    assert!(temp_files(dir.path()).is_empty());
}

#[test]
fn write_into_missing_folder_names_path_and_os_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("no/such/dir/final.lbdem");
    let mut w = CheckpointWriter::new(Header::new("a", 1, 0.0));
    w.add_f64("x", &[1.0]);
    let e = w.write_atomic(&path, &WriteOptions::default()).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, CheckpointError::Write { .. }), "{msg}");
    assert!(msg.contains(&path.display().to_string()), "{msg}");
    assert!(msg.contains("No such file or directory"), "{msg}");
}

const CHILD_ENV: &str = "LBDEM_TEST_DISK_FULL_DIR";

/// Run in a child process by `failed_write_keeps_previous_checkpoint`: with a 64 KiB
/// file-size limit (RLIMIT_FSIZE, which makes writes fail like a full disk), overwriting a
/// checkpoint with a 1.6 MB one must fail. Does nothing in a normal test run.
#[test]
fn disk_full_child() {
    let Ok(dir) = std::env::var(CHILD_ENV) else {
        return;
    };
    let dir = Path::new(&dir);
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
        let lim = libc::rlimit {
            rlim_cur: 64 << 10,
            rlim_max: 64 << 10,
        };
        assert_eq!(libc::setrlimit(libc::RLIMIT_FSIZE, &lim), 0);
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let noise: Vec<f64> = (0..200_000).map(|_| rng.random()).collect();
    let mut w = CheckpointWriter::new(Header::new("big", 2, 1.0));
    w.add_f64("noise", &noise);
    let e = w
        .write_atomic(&dir.join("ckpt-0000000001.lbdem"), &WriteOptions::default())
        .expect_err("write beyond the file-size limit succeeded");
    println!("CHILD-ERROR: {e}");
}

#[test]
fn failed_write_keeps_previous_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ckpt-0000000001.lbdem");
    let mut w = CheckpointWriter::new(Header::new("small", 1, 0.5));
    w.add_f64("x", &[1.0, 2.0, 3.0]);
    w.write_atomic(&path, &WriteOptions::default()).unwrap();
    let before = std::fs::read(&path).unwrap();

    let out = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "checkpoint_format::disk_full_child",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "child failed: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = stdout
        .lines()
        .find_map(|l| l.split_once("CHILD-ERROR: ").map(|(_, e)| e))
        .unwrap_or_else(|| panic!("no error line in child output: {stdout}"));
    assert!(line.contains(&path.display().to_string()), "{line}");
    assert!(line.contains("File too large"), "{line}");
    assert!(line.contains("previous checkpoint is intact"), "{line}");
    // The old file is byte-identical and loads; no temporary file is left.
    assert_eq!(std::fs::read(&path).unwrap(), before);
    let c = Checkpoint::open(&path).unwrap();
    c.verify().unwrap();
    assert_eq!(c.read_f64("x").unwrap(), vec![1.0, 2.0, 3.0]);
    assert!(
        temp_files(dir.path()).is_empty(),
        "{:?}",
        temp_files(dir.path())
    );
}

/// The distributions of a lattice (19 fields) round-trip bitwise through the lattice filter
/// with each named setting, at 1 and 2 threads and with frames of several planes, and the
/// file's bytes do not depend on the thread count; the filter stores a fluid in motion in
/// fewer bytes than the byte shuffle alone.
#[test]
fn lattice_sections_round_trip_bitwise_with_every_setting() {
    let dir = tempfile::tempdir().unwrap();
    // 96 x 80 x 70 cells: one frame per field; and one f64 field of 256 x 256 x 40 cells
    // (21 MB), cut into two frames of whole planes.
    let n = [96, 80, 70];
    let cells = n[0] * n[1] * n[2];
    let f64s = bench::fluid_in_motion(n, 4);
    let f32s = bench::to_f32(&f64s);
    let nb = [256, 256, 40];
    let big: Vec<f64> = (0..nb[0] * nb[1] * nb[2])
        .map(|i| {
            let (x, y, z) = (i % 256, i / 256 % 256, i / 65536);
            1e-3 * ((x as f64 * 0.05).sin() + (y as f64 * 0.03).cos() * (z as f64 * 0.1).sin())
                + 1e-9 * ((i * 7919) % 1000) as f64
        })
        .collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let mut sizes = Vec::new();
    for setting in [Setting::Small, Setting::Fast] {
        let mut files = Vec::new();
        for threads in [1, 2] {
            let path = dir.path().join(format!("{setting:?}-{threads}.lbdem"));
            let mut h = Header::new("lattice", 1, 0.0);
            h.created_unix_s = 0;
            let mut w = CheckpointWriter::new(h);
            w.add_f32_lattice("f32", n, f32s.chunks(cells).collect());
            w.add_f64_lattice("f64", n, f64s.chunks(cells).collect());
            w.add_f64_lattice("big", nb, vec![&big]);
            let opts = WriteOptions {
                threads,
                ..WriteOptions::of(setting)
            };
            let stats = pool.install(|| w.write_atomic(&path, &opts)).unwrap();
            let c = Checkpoint::open(&path).unwrap();
            c.verify().unwrap();
            let s = c.section("f32").unwrap();
            assert_eq!(s.filter, Filter::Lattice { n: [96, 80, 70] });
            assert_eq!(s.frame_bytes.len(), 19);
            assert_eq!(c.section("big").unwrap().frame_raw, vec![16 << 20, 4 << 20]);
            let (a, b, g) = pool.install(|| {
                (
                    c.read_f32("f32").unwrap(),
                    c.read_f64("f64").unwrap(),
                    c.read_f64("big").unwrap(),
                )
            });
            assert_eq!(bits32(&a), bits32(&f32s));
            assert_eq!(bits64(&b), bits64(&f64s));
            assert_eq!(bits64(&g), bits64(&big));
            sizes.push((setting, s.stored_bytes, stats.raw_bytes));
            files.push(std::fs::read(&path).unwrap());
        }
        assert!(
            files[0] == files[1],
            "{setting:?}: bytes depend on the thread count"
        );
    }
    // The same field with the byte shuffle only (format version 1's way).
    let path = dir.path().join("shuffle.lbdem");
    let mut w = CheckpointWriter::new(Header::new("shuffle", 1, 0.0));
    w.add_f32("f32", &f32s);
    w.write_atomic(&path, &WriteOptions::of(Setting::Small))
        .unwrap();
    let shuffled = Checkpoint::open(&path)
        .unwrap()
        .section("f32")
        .unwrap()
        .stored_bytes;
    let small = sizes[0].1;
    let fast = sizes[2].1;
    assert!(small < fast, "small {small} >= fast {fast}");
    assert!(
        (small as f64) < 0.9 * shuffled as f64,
        "lattice {small} vs shuffle {shuffled}"
    );
}

/// A lattice section whose table names dimensions that contradict its frames is corrupt, even
/// with a valid table checksum (the checksums cannot catch a writer's own mistake).
#[test]
fn a_lattice_frame_list_that_does_not_fit_the_dimensions_is_corrupt() {
    let dir = tempfile::tempdir().unwrap();
    let n = [8, 6, 5];
    let f: Vec<f32> = (0..19 * 240).map(|i| (i as f32).sin()).collect();
    let path = dir.path().join("a.lbdem");
    let mut w = CheckpointWriter::new(Header::new("a", 1, 0.0));
    w.add_f32_lattice("f", n, f.chunks(240).collect());
    w.write_atomic(&path, &WriteOptions::default()).unwrap();
    let c = Checkpoint::open(&path).unwrap();
    assert_eq!(bits32(&c.read_f32("f").unwrap()), bits32(&f));
    // Rewrite the table with 8 x 6 x 10 cells per field and a valid checksum.
    let bytes = std::fs::read(&path).unwrap();
    let len = bytes.len();
    let word = |i: usize| {
        u64::from_le_bytes(
            bytes[len - 32 + 8 * i..len - 24 + 8 * i]
                .try_into()
                .unwrap(),
        )
    };
    let (off, tlen) = (word(0), word(1) as usize);
    let cfg = bincode::config::standard();
    let (mut table, _): (Vec<lbdem::checkpoint::SectionInfo>, _) =
        bincode::serde::decode_from_slice(&bytes[off as usize..off as usize + tlen], cfg).unwrap();
    table[0].filter = Filter::Lattice { n: [8, 6, 10] };
    let t = bincode::serde::encode_to_vec(&table, cfg).unwrap();
    let mut h = xxhash_rust::xxh3::Xxh3::new();
    h.update(&t);
    h.update(&off.to_le_bytes());
    h.update(&(t.len() as u64).to_le_bytes());
    let sum = h.digest();
    let mut bad = bytes[..off as usize].to_vec();
    bad.extend_from_slice(&t);
    bad.extend_from_slice(&off.to_le_bytes());
    bad.extend_from_slice(&(t.len() as u64).to_le_bytes());
    bad.extend_from_slice(&sum.to_le_bytes());
    bad.extend_from_slice(b"LBDEMEND");
    let bad_path = dir.path().join("bad.lbdem");
    std::fs::write(&bad_path, bad).unwrap();
    let e = Checkpoint::open(&bad_path).unwrap_err();
    assert!(e.to_string().contains("inconsistent frame list"), "{e}");
}

/// A checkpoint of format version 1 (written by lbdem before the lattice filter:
/// tests/fixtures/format-v1-step10.lbdem, step 10 of tests/fixtures/format-v1.toml) still
/// opens, verifies and restores to the state its header's hash names.
#[test]
fn a_version_1_checkpoint_still_opens_and_restores() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/format-v1-step10.lbdem");
    let c = Checkpoint::open(&path).unwrap();
    assert_eq!(c.header().format_version, 1);
    c.verify().unwrap();
    assert_eq!(c.section("fluid_f32").unwrap().filter, Filter::Shuffle);
    let s = lbdem::sim::State::from_checkpoint_any(&c).unwrap();
    assert_eq!(s.state_hash(), c.header().state_hash);
    assert_eq!(c.header().state_hash, 0xa5d13a42c1bb47f8);
}
