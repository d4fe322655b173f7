//! Checkpoint folder policy: names, newest-first listing, newest valid (skipping corrupt and
//! truncated files with a warning), and pruning.

use lbdem::checkpoint::{
    checkpoint_file_name, list_checkpoints, newest_valid, newest_valid_report,
    parse_checkpoint_file_name, prune, CheckpointError, CheckpointSlot, CheckpointWriter, Header,
    WriteOptions, FINAL_FILE_NAME,
};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

fn write(dir: &Path, name: &str, step: u64) -> PathBuf {
    let path = dir.join(name);
    let mut w = CheckpointWriter::new(Header::new("job", step, step as f64 * 0.01));
    let data: Vec<f64> = (0..2000)
        .map(|i| (i as f64 * 0.1).cos() + step as f64)
        .collect();
    w.add_f64("x", &data);
    w.write_atomic(&path, &WriteOptions::default()).unwrap();
    path
}

fn names(paths: &[PathBuf]) -> Vec<String> {
    paths
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect()
}

#[test]
fn file_names_parse_back() {
    assert_eq!(checkpoint_file_name(42), "ckpt-0000000042.lbdem");
    assert_eq!(FINAL_FILE_NAME, "final.lbdem");
    for step in [0, 7, 9_999_999_999, 12_345_678_901] {
        assert_eq!(
            parse_checkpoint_file_name(&checkpoint_file_name(step)),
            Some(CheckpointSlot::Periodic(step))
        );
    }
    assert_eq!(
        parse_checkpoint_file_name("final.lbdem"),
        Some(CheckpointSlot::Final)
    );
    for bad in [
        "ckpt-42.lbdem",
        "ckpt-00000000x2.lbdem",
        ".ckpt-0000000042.lbdem.tmp-12-0",
        "ckpt-0000000042.lbdem.bak",
        "final.lbdem~",
        "series.csv",
    ] {
        assert_eq!(parse_checkpoint_file_name(bad), None, "{bad}");
    }
}

#[test]
fn list_is_newest_first_and_ignores_other_files() {
    let dir = tempfile::tempdir().unwrap();
    assert!(list_checkpoints(&dir.path().join("missing")).is_empty());
    for step in [5, 100, 20] {
        write(dir.path(), &checkpoint_file_name(step), step);
    }
    write(dir.path(), FINAL_FILE_NAME, 120);
    std::fs::write(
        dir.path().join(".ckpt-0000000200.lbdem.tmp-1-0"),
        b"partial",
    )
    .unwrap();
    std::fs::write(dir.path().join("notes.txt"), b"x").unwrap();
    assert_eq!(
        names(&list_checkpoints(dir.path())),
        vec![
            "final.lbdem",
            "ckpt-0000000100.lbdem",
            "ckpt-0000000020.lbdem",
            "ckpt-0000000005.lbdem"
        ]
    );
}

/// A tracing writer into a shared buffer, to check the warnings.
#[derive(Clone, Default)]
struct Buf(Arc<Mutex<Vec<u8>>>);
impl std::io::Write for Buf {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

#[test]
fn newest_valid_skips_corrupt_and_truncated_with_warnings() {
    let dir = tempfile::tempdir().unwrap();
    let oldest = write(dir.path(), &checkpoint_file_name(5), 5);
    let middle = write(dir.path(), &checkpoint_file_name(20), 20);
    let newest = write(dir.path(), &checkpoint_file_name(100), 100);
    // Flip one byte in the middle of the newest (inside a payload), cut the middle one short.
    let mut b = std::fs::read(&newest).unwrap();
    let mid = b.len() / 2;
    b[mid] ^= 0x40;
    std::fs::write(&newest, &b).unwrap();
    let m = std::fs::read(&middle).unwrap();
    std::fs::write(&middle, &m[..m.len() - 100]).unwrap();
    // A leftover temp file with a higher step is ignored.
    std::fs::write(
        dir.path().join(".ckpt-0000000500.lbdem.tmp-9-0"),
        b"LBDEMCKP",
    )
    .unwrap();

    let buf = Buf::default();
    let sink = buf.clone();
    let subscriber = tracing_subscriber::fmt()
        .with_writer(move || sink.clone())
        .with_ansi(false)
        .finish();
    let report =
        tracing::subscriber::with_default(subscriber, || newest_valid_report(dir.path()).unwrap());
    let (path, c) = report.found.expect("the oldest is valid");
    assert_eq!(path, oldest);
    assert_eq!(c.header().step, 5);
    assert_eq!(c.read_f64("x").unwrap()[0], 1.0 + 5.0);
    assert_eq!(report.skipped.len(), 2);
    assert_eq!(report.skipped[0].0, newest);
    assert!(
        matches!(report.skipped[0].1, CheckpointError::SectionChecksum { .. }),
        "{}",
        report.skipped[0].1
    );
    assert_eq!(report.skipped[1].0, middle);
    assert!(
        matches!(report.skipped[1].1, CheckpointError::Truncated { .. }),
        "{}",
        report.skipped[1].1
    );
    let log = String::from_utf8(buf.0.lock().unwrap().clone()).unwrap();
    assert!(log.contains("WARN"), "{log}");
    assert!(
        log.contains("ckpt-0000000100.lbdem") && log.contains("checksum"),
        "{log}"
    );
    assert!(
        log.contains("ckpt-0000000020.lbdem") && log.contains("truncated"),
        "{log}"
    );
}

#[test]
fn no_valid_checkpoint_gives_none_and_touches_nothing() {
    let dir = tempfile::tempdir().unwrap();
    assert!(newest_valid(&dir.path().join("missing")).unwrap().is_none());
    let a = write(dir.path(), &checkpoint_file_name(1), 1);
    std::fs::write(&a, b"LBDEMCKP garbage").unwrap();
    let f = dir.path().join(FINAL_FILE_NAME);
    std::fs::write(&f, b"").unwrap();
    let before: Vec<Vec<u8>> = [&a, &f].iter().map(|p| std::fs::read(p).unwrap()).collect();
    assert!(newest_valid(dir.path()).unwrap().is_none());
    let report = newest_valid_report(dir.path()).unwrap();
    assert_eq!(report.skipped.len(), 2);
    let after: Vec<Vec<u8>> = [&a, &f].iter().map(|p| std::fs::read(p).unwrap()).collect();
    assert_eq!(before, after);
}

#[test]
fn prune_keeps_newest_and_final_and_removes_temp_files() {
    let dir = tempfile::tempdir().unwrap();
    for step in 1..=6 {
        write(dir.path(), &checkpoint_file_name(step * 10), step * 10);
    }
    write(dir.path(), FINAL_FILE_NAME, 70);
    let tmp = dir.path().join(".final.lbdem.tmp-77-3");
    std::fs::write(&tmp, b"partial").unwrap();
    let r = prune(dir.path(), 3).unwrap();
    assert_eq!(
        names(&r.removed),
        vec![
            "ckpt-0000000030.lbdem",
            "ckpt-0000000020.lbdem",
            "ckpt-0000000010.lbdem"
        ]
    );
    assert_eq!(r.temp_removed, vec![tmp.clone()]);
    assert!(!tmp.exists());
    assert_eq!(
        names(&list_checkpoints(dir.path())),
        vec![
            "final.lbdem",
            "ckpt-0000000060.lbdem",
            "ckpt-0000000050.lbdem",
            "ckpt-0000000040.lbdem"
        ]
    );
    // keep = 0 still keeps the newest periodic checkpoint.
    prune(dir.path(), 0).unwrap();
    assert_eq!(
        names(&list_checkpoints(dir.path())),
        vec!["final.lbdem", "ckpt-0000000060.lbdem"]
    );
}
