//! Slurm for real: a one-node cluster on localhost (munged, slurmctld and slurmd, each started
//! by this test from its own configuration, key and socket in a temporary folder, and stopped
//! at its end, on failure too), driven by the scripts of README.md's "Slurm" section,
//! `scripts/slurm/lbdem.sbatch` and `scripts/slurm/ensemble.sbatch`, submitted as they are:
//!
//! - a small coupled deposition under `--time=1 --signal=B:USR1@55`: Slurm's own warning stops
//!   its runs, and after the first the test preempts one with `scancel --batch --signal=USR1`;
//!   each time lbdem checkpoints and exits 75 and the script requeues the job, which resumes,
//!   until it finishes with the state hash of an uninterrupted run;
//! - a fork ensemble as a job array waiting on the deposition (`--dependency=afterok`): three
//!   collapses of one template with different friction, each in its own run folder, forking
//!   the one deposition; one task preempted while it runs, resumed bitwise.
//!
//! Its own harness (`harness = false`) so that the log it prints, every preemption, exit code,
//! requeue, resume and hash, shows in `cargo test` output. It needs root and Debian's
//! slurmctld, slurmd, slurm-client and munge (`.ci/run` installs them); without them it says
//! why and skips, unless LBDEM_REQUIRE_SLURM=1 (set by `.ci/run`) makes that a failure.

#[path = "suite/common/mod.rs"]
mod common;
use common::*;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The programs the cluster needs.
const PROGRAMS: [&str; 8] = [
    "munged",
    "slurmctld",
    "slurmd",
    "sbatch",
    "squeue",
    "scontrol",
    "scancel",
    "sinfo",
];

/// The node's name in the test's slurm.conf.
const NODE: &str = "lbdemnode";

/// The coupled deposition: 20 grains settling through a fluid behind a gate, `@END@` s of
/// simulated time, chosen by [`deposition_end`] to last about [`DEPOSITION_WALL`] on one core.
const DEPOSITION: &str = r#"name = "deposition"
[domain]
size = [0.004, 0.006, 0.004]
periodic = [false, false, true]
gravity = [0.0, -9.81, 0.0]

[fluid]
density = 1000.0
viscosity = 0.01
cells_per_diameter = 4
max_velocity = 0.05
probes = [[0.002, 0.001, 0.002]]

[particles]
diameter = 0.8e-3
density = 2500.0
youngs_modulus = 1.0e7
poisson_ratio = 0.24
restitution = 0.65
friction = 0.4
dem_substeps = "auto"

[particles.insert]
region = { min = [0.0, 0.0, 0.0], max = [0.002, 0.006, 0.004] }
count = 20
seed = 5

[[walls]]
name = "gate"
point = [0.002, 0.0, 0.0]
normal = [-1.0, 0.0, 0.0]

[time]
end = @END@

[checkpoint]
every = 5.0
keep = 2

[output]
series_every = 0.5
"#;

/// The ensemble's template: the collapse of the deposited column, forked from the deposition,
/// gate removed at once, friction @VALUE@, 3 s.
const TEMPLATE: &str = r#"name = "collapse-mu-@VALUE@"
[start]
from = "deposition.toml"

[fluid]
density = 1000.0
viscosity = 0.01
cells_per_diameter = 4
max_velocity = 0.05
probes = [[0.002, 0.001, 0.002]]

[particles]
diameter = 0.8e-3
density = 2500.0
youngs_modulus = 1.0e7
poisson_ratio = 0.24
restitution = 0.65
friction = @VALUE@
dem_substeps = "auto"

[[walls]]
name = "gate"
point = [0.002, 0.0, 0.0]
normal = [-1.0, 0.0, 0.0]
remove_at = 0.0

[time]
end = 3.0

[checkpoint]
every = 0.5
keep = 2

[output]
series_every = 0.5
"#;

/// The deposition's wall time on one core: longer than the 27 s after which Slurm's first
/// warning comes (slurmctld looks at time limits every 30 s from its start, and the job starts
/// about 3 s after it), so that the warning stops its first run, with room for the test's own
/// preemption of the next: at 40 s a host that ran 1.5 times faster after the calibration than
/// during it left 0.4 s to the run after the first requeue, which ended before the test's
/// preemption 2 s in (2026-12-25).
const DEPOSITION_WALL: f64 = 60.0;

/// The deposition's simulated end (s), scaled so that it takes [`DEPOSITION_WALL`] on one
/// core at the speed of a short run of it here and now, within 30 to 120 s: a faster machine
/// must not finish the first run before Slurm's warning.
fn deposition_end() -> f64 {
    let dir = tempfile::tempdir().unwrap();
    let job = write(
        dir.path(),
        "calibrate.toml",
        &DEPOSITION.replace("@END@", "100.0"),
    );
    let t = Instant::now();
    let o = run(
        &job,
        &dir.path().join("runs"),
        &["--threads", "1", "--until", "2.0"],
    );
    assert_eq!(code(&o), 75, "calibration: {}", text(&o));
    let speed = 2.0 / t.elapsed().as_secs_f64();
    (DEPOSITION_WALL * speed).clamp(30.0, 120.0).round()
}

/// The ensemble's friction values, one per array task.
const FRICTIONS: [&str; 3] = ["0.2", "0.4", "0.6"];

/// The array task the test preempts.
const PREEMPTED_TASK: usize = 1;

/// The whole test's wall-clock limit; it takes about 80 s on the 2-core CI machine.
const LIMIT: Duration = Duration::from_secs(240);

fn main() {
    let start = Instant::now();
    let log = Log::new(start);
    match prerequisites() {
        Ok(()) => {}
        Err(why) if std::env::var("LBDEM_REQUIRE_SLURM").is_ok_and(|v| v == "1") => {
            eprintln!("slurm test: cannot run, and LBDEM_REQUIRE_SLURM=1: {why}");
            std::process::exit(1);
        }
        Err(why) => {
            println!("slurm test: skipped: {why}");
            return;
        }
    }
    readme_shows_the_scripts();
    log.line("README.md shows scripts/slurm/lbdem.sbatch and ensemble.sbatch verbatim");
    // Before the cluster starts: its first time-limit check comes 30 s after slurmctld's start.
    let end = deposition_end();
    log.line(&format!(
        "deposition: {end} s of simulated time, about {DEPOSITION_WALL} s on one core at the speed of its first 2 s here"
    ));
    let cluster = Cluster::start(&log);
    scenario(&cluster, &log, end);
    drop(cluster);
    log.line(&format!(
        "slurm test: passed in {:.0} s",
        start.elapsed().as_secs_f64()
    ));
    log.save();
}

/// Why the cluster cannot be had here, if it cannot.
fn prerequisites() -> Result<(), String> {
    if !cfg!(target_os = "linux") {
        return Err("Linux only".into());
    }
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Err("not root: slurmd starts the jobs as their user and needs root".into());
    }
    let missing: Vec<&str> = PROGRAMS
        .iter()
        .copied()
        .filter(|p| which(p).is_none())
        .collect();
    if !missing.is_empty() {
        return Err(format!(
            "{} not installed (Debian: apt-get install slurmctld slurmd slurm-client munge)",
            missing.join(", ")
        ));
    }
    Ok(())
}

/// A program's path: in PATH, or in the sbin folders a root PATH may lack.
fn which(program: &str) -> Option<PathBuf> {
    let path = std::env::var("PATH").unwrap_or_default();
    let found = path
        .split(':')
        .chain(["/usr/sbin", "/sbin", "/usr/local/sbin"])
        .map(|d| Path::new(d).join(program))
        .find(|p| p.is_file());
    found
}

/// The README's Slurm section holds each script byte for byte, so what the test submits is
/// what a reader copies.
fn readme_shows_the_scripts() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    for s in ["lbdem.sbatch", "ensemble.sbatch"] {
        let script = std::fs::read_to_string(root.join("scripts/slurm").join(s)).unwrap();
        assert!(
            readme.contains(&format!("```sh\n{script}```\n")),
            "README.md must show scripts/slurm/{s} verbatim in a ```sh block"
        );
    }
}

/// The test's log: printed as it goes (with seconds since the start), kept for a copy under
/// the target folder.
struct Log {
    start: Instant,
    lines: std::sync::Mutex<Vec<String>>,
}

impl Log {
    fn new(start: Instant) -> Log {
        Log {
            start,
            lines: std::sync::Mutex::new(Vec::new()),
        }
    }

    fn line(&self, text: &str) {
        let l = format!("[{:6.1} s] {text}", self.start.elapsed().as_secs_f64());
        // A closed stdout must not fail the test (nor skip the cluster's shutdown).
        let mut out = std::io::stdout();
        let _ = writeln!(out, "{l}").and_then(|_| out.flush());
        self.lines.lock().unwrap().push(l);
    }

    /// Writes the log to `target/slurm-test.log` (or CARGO_TARGET_TMPDIR's parent).
    fn save(&self) {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
        let path = dir.parent().unwrap_or(&dir).join("slurm-test.log");
        let text = self.lines.lock().unwrap().join("\n") + "\n";
        if std::fs::write(&path, text).is_ok() {
            println!("log written to {}", path.display());
        }
    }
}

/// A one-node Slurm cluster of this test's own daemons. Dropping it cancels its jobs, stops
/// the daemons and ends whatever they left running.
struct Cluster {
    dir: tempfile::TempDir,
    conf: PathBuf,
    daemons: Vec<(&'static str, Child)>,
}

impl Cluster {
    fn start(log: &Log) -> Cluster {
        let dir = tempfile::Builder::new()
            .prefix("lbdem-slurm-")
            .tempdir()
            .unwrap();
        let d = dir.path().to_path_buf();
        let conf = d.join("slurm.conf");
        let mut cluster = Cluster {
            dir,
            conf: conf.clone(),
            daemons: Vec::new(),
        };
        for sub in ["munge", "state", "spool", "log"] {
            std::fs::create_dir(d.join(sub)).unwrap();
        }
        set_mode(&d.join("munge"), 0o700);
        // munged refuses a key shorter than 32 bytes or readable by others.
        let mut key = vec![0u8; 1024];
        std::fs::File::open("/dev/urandom")
            .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut key))
            .unwrap();
        let key_file = d.join("munge/munge.key");
        std::fs::write(&key_file, key).unwrap();
        set_mode(&key_file, 0o600);
        let socket = d.join("munge/munge.socket");
        let m = |f: &str| format!("{}", d.join("munge").join(f).display());
        cluster.spawn(
            "munged",
            &[
                "--foreground".into(),
                "--force".into(),
                format!("--socket={}", socket.display()),
                format!("--key-file={}", key_file.display()),
                format!("--log-file={}", m("munged.log")),
                format!("--pid-file={}", m("munged.pid")),
                format!("--seed-file={}", m("munged.seed")),
            ],
        );
        cluster.wait_for("munged's socket", Duration::from_secs(15), || {
            socket.exists()
        });

        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .unwrap()
            .trim()
            .split('.')
            .next()
            .unwrap()
            .to_string();
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let p = |f: &str| format!("{}", d.join(f).display());
        // cred_expire also sets how long a requeued job waits before it may start again (120 s
        // by default); sched_interval=1 lets the scheduler start it as soon as it may.
        let text = format!(
            "ClusterName=lbdemtest
SlurmctldHost={host}(127.0.0.1)
SlurmctldPort={ctld_port}
SlurmdPort={d_port}
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket={socket},cred_expire=5
CredType=cred/munge
StateSaveLocation={state}
SlurmdSpoolDir={spool}
SlurmctldPidFile={ctld_pid}
SlurmdPidFile={d_pid}
SlurmctldLogFile={ctld_log}
SlurmdLogFile={d_log}
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/builtin
SchedulerParameters=sched_interval=1
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
ReturnToService=2
NodeName={NODE} NodeAddr=127.0.0.1 CPUs={cpus} State=UNKNOWN
PartitionName=test Nodes={NODE} Default=YES MaxTime=INFINITE State=UP
",
            ctld_port = free_port(),
            d_port = free_port(),
            socket = socket.display(),
            state = p("state"),
            spool = p("spool"),
            ctld_pid = p("slurmctld.pid"),
            d_pid = p("slurmd.pid"),
            ctld_log = p("log/slurmctld.log"),
            d_log = p("log/slurmd.log"),
        );
        std::fs::write(&conf, text).unwrap();
        let f = format!("{}", conf.display());
        cluster.spawn(
            "slurmctld",
            &["-D".into(), "-i".into(), "-f".into(), f.clone()],
        );
        cluster.wait_for("slurmctld", Duration::from_secs(30), || {
            cluster.slurm("scontrol", &["ping"]).status.success()
        });
        cluster.spawn(
            "slurmd",
            &["-D".into(), "-N".into(), NODE.into(), "-f".into(), f],
        );
        cluster.wait_for("the node to be idle", Duration::from_secs(30), || {
            let o = cluster.slurm("sinfo", &["-h", "-o", "%T"]);
            String::from_utf8_lossy(&o.stdout).trim() == "idle"
        });
        log.line(&format!(
            "cluster up: munged, slurmctld and slurmd on {host}, one node of {cpus} CPUs, configuration in {}",
            conf.display()
        ));
        cluster
    }

    /// Starts a daemon in the foreground, its output in log/<name>.out.
    fn spawn(&mut self, name: &'static str, args: &[String]) {
        let out = std::fs::File::create(self.dir.path().join(format!("log/{name}.out"))).unwrap();
        let err = out.try_clone().unwrap();
        let child = Command::new(which(name).unwrap())
            .args(args)
            .env("SLURM_CONF", &self.conf)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        self.daemons.push((name, child));
    }

    /// Polls `ready` until it holds; panics with the daemons' logs after `limit`.
    fn wait_for(&self, what: &str, limit: Duration, mut ready: impl FnMut() -> bool) {
        let t = Instant::now();
        while !ready() {
            if t.elapsed() > limit {
                panic!("waited {limit:?} for {what}\n{}", self.daemon_logs());
            }
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// The tails of the daemons' logs, for a failure's message.
    fn daemon_logs(&self) -> String {
        let mut s = String::new();
        for f in [
            "log/munged.out",
            "log/slurmctld.out",
            "log/slurmd.out",
            "log/slurmctld.log",
            "log/slurmd.log",
        ] {
            let text = std::fs::read_to_string(self.dir.path().join(f)).unwrap_or_default();
            let lines: Vec<&str> = text.lines().collect();
            let tail = lines[lines.len().saturating_sub(15)..].join("\n");
            s += &format!("--- {f}\n{tail}\n");
        }
        s
    }

    /// Runs a Slurm client command against this cluster, with the built lbdem first in PATH
    /// (a batch job inherits the environment of its submission).
    fn slurm(&self, program: &str, args: &[&str]) -> Output {
        let bin_dir = bin().parent().unwrap().to_path_buf();
        let path = format!(
            "{}:{}",
            bin_dir.display(),
            std::env::var("PATH").unwrap_or_default()
        );
        Command::new(which(program).unwrap())
            .args(args)
            .env("SLURM_CONF", &self.conf)
            .env("PATH", path)
            .stdin(Stdio::null())
            .output()
            .unwrap_or_else(|e| panic!("{program}: {e}"))
    }

    /// `sbatch --parsable ARGS`: the job id.
    fn sbatch(&self, args: &[&str]) -> String {
        let o = self.slurm("sbatch", &[&["--parsable"], args].concat());
        assert!(o.status.success(), "sbatch {args:?}: {}", text(&o));
        let id = String::from_utf8_lossy(&o.stdout).trim().to_string();
        id.split(';').next().unwrap().to_string()
    }

    /// `scontrol show job ID`'s `KEY=value` for `key`.
    fn job_field(&self, id: &str, key: &str) -> String {
        let o = self.slurm("scontrol", &["show", "job", id]);
        let t = String::from_utf8_lossy(&o.stdout).to_string();
        t.split_whitespace()
            .find_map(|w| w.strip_prefix(&format!("{key}=")).map(str::to_string))
            .unwrap_or_default()
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        // Cancel every job of this cluster and give the batch steps time to end.
        let _ = self.slurm("scancel", &["--user=root", "--quiet"]);
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(15) {
            let o = self.slurm("squeue", &["-h"]);
            if !o.status.success() || o.stdout.is_empty() {
                break;
            }
            std::thread::sleep(Duration::from_millis(300));
        }
        for (_, child) in self.daemons.iter_mut().rev() {
            stop(child);
        }
        // slurmstepd and the jobs' processes are not the daemons' children once started;
        // they are this cluster's by their SLURM_CONF.
        let mark = format!("SLURM_CONF={}", self.conf.display());
        for pid in processes_with_env(&mark) {
            // SAFETY: kill has no memory effects; the pid was read from /proc just now.
            unsafe {
                libc::kill(pid, libc::SIGKILL);
            }
        }
    }
}

/// A child process that is killed if still running when dropped, so that a failed assertion
/// leaves no reference run behind.
struct Guarded(Option<Child>);

impl Guarded {
    /// The child's output once it has exited (then it is no longer held).
    fn finished(&mut self) -> Option<Output> {
        let c = self.0.as_mut()?;
        c.try_wait().unwrap()?;
        Some(self.0.take().unwrap().wait_with_output().unwrap())
    }
}

impl Drop for Guarded {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// SIGTERM, then SIGKILL after 10 s, and reap.
fn stop(child: &mut Child) {
    // SAFETY: kill has no memory effects.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGTERM);
    }
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(10) {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = child.kill();
    let _ = child.wait();
}

/// The processes whose environment holds `entry` (other than this one).
fn processes_with_env(entry: &str) -> Vec<i32> {
    let me = std::process::id() as i32;
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    dir.filter_map(|e| e.ok()?.file_name().to_str()?.parse::<i32>().ok())
        .filter(|&pid| pid != me)
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/environ"))
                .is_ok_and(|env| env.split(|&b| b == 0).any(|v| v == entry.as_bytes()))
        })
        .collect()
}

fn set_mode(path: &Path, mode: u32) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).unwrap();
}

/// A TCP port free on localhost now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// What a batch job's output file says: the lines of its runs that matter.
#[derive(Default, Debug)]
struct JobOut {
    /// `lbdem exited with N`, in order.
    exits: Vec<i32>,
    /// Whether the last run has started lbdem's run loop (its pool line is out).
    running: bool,
    /// The interesting lines, to print.
    lines: Vec<String>,
}

fn read_job_out(path: &Path) -> JobOut {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let mut out = JobOut::default();
    for l in text.lines() {
        let keep = [
            ", restart ",
            "lbdem exited with",
            "stopped by",
            "resuming from",
            "forking",
            "starting fresh",
            "running it first",
            "finished at",
            "DUE TO JOB REQUEUE",
            "ERROR",
            "error:",
        ];
        if !keep.iter().any(|k| l.contains(k)) {
            continue;
        }
        if let Some(c) = l.split("lbdem exited with ").nth(1) {
            out.exits.push(c.trim().parse().unwrap_or(-1));
            out.running = false;
        }
        if l.contains("resuming from") || l.contains("starting fresh") {
            out.running = true;
        }
        // lbdem's log lines carry a timestamp and level: keep the message.
        let short = l
            .split_once(" INFO ")
            .map_or(l.to_string(), |(_, m)| m.to_string());
        out.lines.push(short);
    }
    out
}

/// One batch job as the test follows it: its output file, the lines printed so far, and the
/// run (counted from 0) the test preempted, if any.
struct Tracked {
    name: String,
    id: String,
    out: PathBuf,
    printed: usize,
    exits_seen: usize,
    /// Stops: (run, by the test's scancel rather than Slurm's warning).
    stops: Vec<(usize, bool)>,
    preempted_run: Option<usize>,
    running_since: Option<Instant>,
}

impl Tracked {
    fn new(name: String, id: String, out: PathBuf) -> Tracked {
        Tracked {
            name,
            id,
            out,
            printed: 0,
            exits_seen: 0,
            stops: Vec::new(),
            preempted_run: None,
            running_since: None,
        }
    }

    /// Reads the output file, logs its new lines and which signal stopped each run; returns
    /// what it says.
    fn poll(&mut self, log: &Log) -> JobOut {
        let o = read_job_out(&self.out);
        for l in &o.lines[self.printed..] {
            log.line(&format!("{}: {l}", self.name));
        }
        self.printed = o.lines.len();
        while self.exits_seen < o.exits.len() {
            let run = self.exits_seen;
            let code = o.exits[run];
            if code == 75 {
                let by_test = self.preempted_run == Some(run);
                self.stops.push((run, by_test));
                log.line(&format!(
                    "{}: run {run} stopped by {}, exit 75: the script requeues the job",
                    self.name,
                    if by_test {
                        "the test's scancel --batch --signal=USR1"
                    } else {
                        "Slurm's --signal=B:USR1@55 warning"
                    }
                ));
            }
            self.exits_seen += 1;
            self.running_since = None;
        }
        if o.running && self.running_since.is_none() {
            self.running_since = Some(Instant::now());
        }
        o
    }

    /// Preempts the current run once it has run for `after`, unless the test preempted an
    /// earlier one; with `after_slurm`, only after Slurm's warning has stopped a run.
    ///
    /// Slurm's warning is not to the second (slurmctld looks at time limits every 30 s, and
    /// may signal up to a minute early), so it may stop any run, even one the test meant to
    /// preempt: the test then preempts the next run.
    fn preempt_once(&mut self, cluster: &Cluster, log: &Log, after: Duration, after_slurm: bool) {
        if self.preempted_run.is_some() || (after_slurm && !self.stops.iter().any(|s| !s.1)) {
            return;
        }
        if self.running_since.is_some_and(|t| t.elapsed() >= after) {
            let run = self.exits_seen;
            // To the batch shell only, as Slurm's `--signal=B:USR1` warning is sent.
            let o = cluster.slurm("scancel", &["--batch", "--signal=USR1", &self.id]);
            assert!(o.status.success(), "scancel: {}", text(&o));
            log.line(&format!(
                "{}: run {run} preempted with `scancel --batch --signal=USR1 {}`",
                self.name, self.id
            ));
            self.preempted_run = Some(run);
        }
    }
}

fn scenario(cluster: &Cluster, log: &Log, end: f64) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scripts = root.join("scripts/slurm");
    let work = cluster.dir.path().join("work");
    std::fs::create_dir_all(work.join("jobs")).unwrap();
    let deposition_job = DEPOSITION.replace("@END@", &format!("{end:.1}"));
    write(&work.join("jobs"), "deposition.toml", &deposition_job);
    write(&work.join("jobs"), "collapse.toml", TEMPLATE);
    let w = |f: &str| format!("{}", work.join(f).display());
    let chdir = format!("--chdir={}", work.display());

    // The uninterrupted references, outside Slurm, one thread, side by side with the cluster.
    let reference = cluster.dir.path().join("reference");
    std::fs::create_dir_all(&reference).unwrap();
    let ref_dep = write(&reference, "deposition.toml", &deposition_job);
    let ref_fork = write(
        &reference,
        "collapse.toml",
        &TEMPLATE.replace("@VALUE@", FRICTIONS[PREEMPTED_TASK]),
    );
    let ref_runs = reference.join("runs");
    let mut ref_child = Guarded(Some(spawn(&ref_dep, &ref_runs, &["--threads", "1"])));
    let mut ref_fork_child = Guarded(None);

    let dep = cluster.sbatch(&[
        &chdir,
        "--time=1",
        "--signal=B:USR1@55",
        "--cpus-per-task=1",
        &format!("--output={}", w("deposition.%j.out")),
        &format!("{}", scripts.join("lbdem.sbatch").display()),
        "jobs/deposition.toml",
    ]);
    log.line(&format!(
        "deposition: job {dep} submitted: sbatch --time=1 --signal=B:USR1@55 --cpus-per-task=1 scripts/slurm/lbdem.sbatch jobs/deposition.toml"
    ));
    let mut args: Vec<String> = vec![
        chdir.clone(),
        format!("--dependency=afterok:{dep}"),
        format!("--array=0-{}", FRICTIONS.len() - 1),
        "--time=1".into(),
        "--signal=B:USR1@55".into(),
        "--cpus-per-task=1".into(),
        format!("--output={}", w("collapse.%A_%a.out")),
        format!("{}", scripts.join("ensemble.sbatch").display()),
        "jobs/collapse.toml".into(),
    ];
    args.extend(FRICTIONS.iter().map(|s| s.to_string()));
    let array = cluster.sbatch(&args.iter().map(String::as_str).collect::<Vec<_>>());
    log.line(&format!(
        "ensemble: array job {array} submitted: sbatch --dependency=afterok:{dep} --array=0-{} --time=1 --signal=B:USR1@55 --cpus-per-task=1 scripts/slurm/ensemble.sbatch jobs/collapse.toml {}",
        FRICTIONS.len() - 1,
        FRICTIONS.join(" ")
    ));

    let mut deposition = Tracked::new(
        format!("deposition {dep}"),
        dep.clone(),
        work.join(format!("deposition.{dep}.out")),
    );
    let mut tasks: Vec<Tracked> = (0..FRICTIONS.len())
        .map(|k| {
            Tracked::new(
                format!("task {array}_{k}"),
                format!("{array}_{k}"),
                work.join(format!("collapse.{array}_{k}.out")),
            )
        })
        .collect();
    let t0 = Instant::now();
    loop {
        assert!(
            t0.elapsed() < LIMIT,
            "the Slurm jobs did not finish in {LIMIT:?}\n{}",
            cluster.daemon_logs()
        );
        let d = deposition.poll(log);
        let outs: Vec<JobOut> = tasks.iter_mut().map(|t| t.poll(log)).collect();
        // The test preempts the deposition 2 s into a run after Slurm's warning has stopped
        // one, and one array task 1 s into a run.
        deposition.preempt_once(cluster, log, Duration::from_secs(2), true);
        tasks[PREEMPTED_TASK].preempt_once(cluster, log, Duration::from_secs(1), false);
        // The references: the fork's once the deposition's is done.
        if let Some(o) = ref_child.finished() {
            assert_eq!(code(&o), 0, "reference deposition: {}", text(&o));
            log.line("reference: uninterrupted deposition finished (lbdem run, 1 thread)");
            ref_fork_child = Guarded(Some(spawn(&ref_fork, &ref_runs, &["--threads", "1"])));
        }
        let failed = |o: &JobOut| o.exits.iter().any(|&c| c != 0 && c != 75);
        if failed(&d) || outs.iter().any(failed) {
            panic!("a job failed\n{}", cluster.daemon_logs());
        }
        let done = |o: &JobOut| o.exits.last() == Some(&0);
        if done(&d) && outs.iter().all(done) && ref_child.0.is_none() {
            break;
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    let o = ref_fork_child.0.take().unwrap().wait_with_output().unwrap();
    assert_eq!(code(&o), 0, "reference fork: {}", text(&o));
    log.line(&format!(
        "all jobs done {:.0} s after submission",
        t0.elapsed().as_secs_f64()
    ));

    // The deposition: stopped by Slurm's own warning first, then by the test, resumed after
    // each requeue, finished, bitwise the uninterrupted run.
    let d = read_job_out(&deposition.out);
    let stops = deposition.stops.len();
    assert!(stops >= 2, "the deposition stopped {stops} times: {d:?}");
    assert!(
        deposition.stops.iter().any(|s| !s.1),
        "Slurm's --signal=B:USR1@55 warning must stop a run: {d:?}"
    );
    let by_test = deposition.stops.iter().filter(|s| s.1).count();
    assert_eq!(by_test, 1, "the test's preemption must stop a run: {d:?}");
    assert_eq!(d.exits.len(), stops + 1, "{d:?}");
    let resumes = d
        .lines
        .iter()
        .filter(|l| l.contains("resuming from"))
        .count();
    assert_eq!(resumes, stops, "one resume per requeue: {d:?}");
    for k in 1..=stops {
        assert!(
            d.lines
                .iter()
                .any(|l| l.contains(&format!(", restart {k}:"))),
            "requeue {k} (SLURM_RESTART_COUNT) missing: {d:?}"
        );
    }
    assert_eq!(cluster.job_field(&dep, "JobState"), "COMPLETED");
    assert_eq!(cluster.job_field(&dep, "Restarts"), stops.to_string());
    let runs = work.join("runs");
    let h_slurm = state_hash(&runs.join("deposition"));
    let h_ref = state_hash(&ref_runs.join("deposition"));
    let by_slurm = stops - by_test;
    log.line(&format!(
        "deposition {dep}: {stops} stops with exit 75 ({by_slurm} by Slurm's warning, {} by scancel), {stops} requeues (Restarts={stops}), {resumes} resumes, JobState=COMPLETED; state_hash {h_slurm}, uninterrupted run {h_ref}",
        by_test
    ));
    assert_eq!(
        h_slurm, h_ref,
        "the requeued deposition must resume bitwise"
    );

    // The ensemble: one run folder per task, each forked from the one deposition.
    let dep_log = std::fs::read_to_string(runs.join("deposition/run.log")).unwrap();
    assert_eq!(dep_log.matches("starting fresh").count(), 1, "{dep_log}");
    let final_hash =
        inspect_json(&runs.join("deposition/checkpoints/final.lbdem"))["file_hash"].clone();
    let mut hashes = Vec::new();
    for (k, mu) in FRICTIONS.iter().enumerate() {
        let folder = runs.join(format!("collapse-mu-{mu}"));
        let t = read_job_out(&tasks[k].out);
        assert!(
            !t.lines.iter().any(|l| l.contains("running it first")),
            "task {k} ran the deposition again: {t:?}"
        );
        let info = inspect_json(&folder);
        assert_eq!(info["lineage"]["parent_job_name"], "deposition", "{info}");
        assert_eq!(info["lineage"]["parent_hash"], final_hash, "{info}");
        let h = state_hash(&folder);
        let id = &tasks[k].id;
        log.line(&format!(
            "task {id} (friction {mu}): run folder runs/collapse-mu-{mu}, forked from deposition final.lbdem {final_hash}, {} stop(s), JobState={}, Restarts={}, state_hash {h}",
            tasks[k].stops.len(),
            cluster.job_field(id, "JobState"),
            cluster.job_field(id, "Restarts"),
        ));
        assert_eq!(cluster.job_field(id, "JobState"), "COMPLETED");
        // A task's requeue requeues that task alone.
        assert_eq!(
            cluster.job_field(id, "Restarts"),
            tasks[k].stops.len().to_string(),
            "task {id}: {t:?}"
        );
        hashes.push(h);
    }
    assert!(
        hashes[0] != hashes[1] && hashes[1] != hashes[2] && hashes[0] != hashes[2],
        "different friction, different state: {hashes:?}"
    );
    let p = &tasks[PREEMPTED_TASK];
    assert!(
        p.stops.iter().any(|s| s.1),
        "the test's preemption must stop a run of task {}: {:?}",
        p.id,
        p.stops
    );
    let h_ref = state_hash(&ref_runs.join(format!("collapse-mu-{}", FRICTIONS[PREEMPTED_TASK])));
    log.line(&format!(
        "task {}: {} stop(s), requeued and resumed each time; state_hash {}, uninterrupted run {h_ref}",
        p.id,
        p.stops.len(),
        hashes[PREEMPTED_TASK]
    ));
    assert_eq!(
        hashes[PREEMPTED_TASK], h_ref,
        "the preempted task must resume bitwise"
    );
}
