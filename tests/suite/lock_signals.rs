//! Stop signals and deadlines: the first signal sets the flag with its reason, a second one
//! exits at once with code 75; SLURM_JOB_END_TIME turns into a deadline with a margin.

use lbdem::run::signals::{
    deadline_from_end_time, deadline_passed, earliest, DeadlineError, StopReason, StopSignals,
    EXIT_STOPPED,
};
use std::process::Command;
use std::time::{Duration, UNIX_EPOCH};

const CHILD_ENV: &str = "LBDEM_TEST_SIGNAL_CHILD";

/// Run in a child process: installs the handlers, raises SIGTERM (flag set, no exit),
/// then SIGUSR1 (must exit 75 at once). Does nothing in a normal test run.
#[test]
fn second_signal_child() {
    if std::env::var(CHILD_ENV).is_err() {
        return;
    }
    let s = StopSignals::install().unwrap();
    assert_eq!(s.stop_requested(), None);
    unsafe { libc::raise(libc::SIGTERM) };
    println!("FIRST {:?}", s.stop_requested());
    s.request(StopReason::Deadline); // the first reason is kept
    println!("KEPT {:?}", s.stop_requested());
    unsafe { libc::raise(libc::SIGUSR1) };
    println!("NOT-EXITED");
}

#[test]
fn second_signal_exits_at_once_with_75() {
    let out = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "lock_signals::second_signal_child",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, "1")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(EXIT_STOPPED), "{stdout}");
    assert!(stdout.contains("FIRST Some(Sigterm)"), "{stdout}");
    assert!(stdout.contains("KEPT Some(Sigterm)"), "{stdout}");
    assert!(!stdout.contains("NOT-EXITED"), "{stdout}");
}

#[test]
fn sigusr1_sets_the_stop_flag_in_process() {
    let s = StopSignals::install().unwrap();
    assert_eq!(s.stop_requested(), None);
    // SAFETY: raising a signal that has a handler installed.
    assert_eq!(unsafe { libc::raise(libc::SIGUSR1) }, 0);
    // raise() delivers to the calling thread before returning.
    assert_eq!(s.stop_requested(), Some(StopReason::Sigusr1));
    assert_eq!(s.stop_requested().unwrap().to_string(), "SIGUSR1");
    // Deliberately no second signal here: it would end the test process.
}

#[test]
fn slurm_end_time_becomes_a_deadline_with_margin() {
    let d = deadline_from_end_time("1700000300", Duration::from_secs(300)).unwrap();
    assert_eq!(d, UNIX_EPOCH + Duration::from_secs(1_700_000_000));
    let d2 = deadline_from_end_time(" 1700000300\n", Duration::from_secs(0)).unwrap();
    assert_eq!(d2, UNIX_EPOCH + Duration::from_secs(1_700_000_300));
    assert_eq!(
        deadline_from_end_time("soon", Duration::ZERO),
        Err(DeadlineError::BadSlurmEndTime {
            value: "soon".into()
        })
    );
    assert!(deadline_from_end_time("-5", Duration::ZERO).is_err());
    // A margin longer than the epoch offset clamps instead of panicking.
    assert_eq!(
        deadline_from_end_time("10", Duration::from_secs(60)).unwrap(),
        UNIX_EPOCH
    );
    assert_eq!(earliest(Some(d), Some(d2)), Some(d));
    assert_eq!(earliest(None, Some(d2)), Some(d2));
    assert_eq!(earliest(None, None), None);
    assert!(deadline_passed(Some(d), d));
    assert!(!deadline_passed(Some(d2), d));
    assert!(!deadline_passed(None, d2));
}
