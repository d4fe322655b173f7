//! Malformed jobs: each gives a `JobError` whose message names the file, the key path and the
//! line; validation collects several problems at once; nothing panics.

use std::path::Path;

use lbdem::job::error::JobError;
use lbdem::job::resolve::{load_lineage, load_merged, merge_fork, resolve_start};
use lbdem::job::spec::JobSpec;

/// A valid coupled job; every value on its own line so that a mutation's line is known.
const GOOD: &str = r#"name = "good"

[domain]
size = [0.0096, 0.008, 0.004]
periodic = [false, false, true]
gravity = [0.0, -9.81, 0.0]

[fluid]
density = 1000.0
viscosity = 0.01
cells_per_diameter = 5
max_velocity = 0.1
collision = "bgk"
precision = "f32"
probes = [[0.004, 0.0038, 0.002]]

[particles]
diameter = 0.8e-3
density = 2500.0
youngs_modulus = 1.0e7
poisson_ratio = 0.24
restitution = 0.65
friction = 0.4
time_step = "auto"
dem_substeps = "auto"

[particles.insert]
region = { min = [0.0, 0.0, 0.0], max = [0.005, 0.008, 0.004] }
count = 100
seed = 3
trim_above = 0.006

[[walls]]
name = "gate"
point = [0.005, 0.0, 0.0]
normal = [-1.0, 0.0, 0.0]
remove_at = 0.0

[time]
end = 0.1
settle_kinetic_energy = 1e-9

[checkpoint]
every = 0.05
every_wall = "30m"
keep = 3

[output]
series_every = 0.004
runout_length = 0.005
"#;

fn mutate(from: &str, to: &str) -> String {
    assert!(GOOD.contains(from), "base job lacks {from:?}");
    GOOD.replacen(from, to, 1)
}

/// 1-based line of the first line containing `needle`.
fn line_of(text: &str, needle: &str) -> usize {
    let lines: Vec<&str> = text.lines().collect();
    let i = lines
        .iter()
        .position(|l| l.starts_with(needle))
        .or_else(|| lines.iter().position(|l| l.contains(needle)));
    i.unwrap_or_else(|| panic!("no line with {needle:?}")) + 1
}

/// Parse, and on success convert to a scene; return the error, which must exist.
fn error_of(text: &str) -> JobError {
    let r = std::panic::catch_unwind(|| {
        JobSpec::parse(text, "jobs/bad.toml").and_then(|s| s.to_scene().map(|_| ()))
    });
    match r {
        Ok(Ok(())) => panic!("job was accepted:\n{text}"),
        Ok(Err(e)) => e,
        Err(_) => panic!("panicked on:\n{text}"),
    }
}

/// Assert that the error names `key` at `line` (and the file), and print it.
fn expect(text: &str, key: &str, line: usize) -> JobError {
    let e = error_of(text);
    let msg = e.to_string();
    println!("---\n{msg}");
    assert!(msg.contains("jobs/bad.toml"), "file missing from: {msg}");
    let issue = e
        .issues()
        .iter()
        .find(|i| i.key == key)
        .unwrap_or_else(|| panic!("no issue for `{key}` in: {msg}\n{:?}", e.issues()));
    assert_eq!(issue.line, Some(line), "line for `{key}` in: {msg}");
    assert!(issue.column.is_some());
    assert!(msg.contains(&format!("`{key}`")), "key not named in: {msg}");
    assert!(
        msg.contains(&format!("bad.toml:{line}:")),
        "line not named in: {msg}"
    );
    e
}

fn expect_at(text: &str, key: &str, needle: &str) -> JobError {
    expect(text, key, line_of(text, needle))
}

#[test]
fn good_job_is_accepted() {
    let s = JobSpec::parse(GOOD, "good.toml").unwrap();
    let scene = s.to_scene().unwrap();
    assert_eq!(scene.fluid.as_ref().unwrap().grid, [60, 50, 25]);
}

#[test]
fn unknown_top_level_key() {
    let t = mutate("name = \"good\"", "name = \"good\"\ncolour = 3");
    let e = expect_at(&t, "colour", "colour");
    assert!(e.to_string().contains("unknown field"));
}

#[test]
fn unknown_key_in_table() {
    let t = mutate("viscosity = 0.01", "viscosty = 0.01");
    expect_at(&t, "fluid.viscosty", "viscosty");
}

#[test]
fn unknown_key_in_inline_table() {
    let t = mutate("region = { min", "region = { centre = [0.0, 0.0, 0.0], min");
    expect_at(&t, "particles.insert.region.centre", "centre");
}

#[test]
fn wrong_type_string_for_number() {
    let t = mutate("density = 2500.0", "density = \"heavy\"");
    expect_at(&t, "particles.density", "heavy");
}

#[test]
fn wrong_array_length() {
    let t = mutate(
        "periodic = [false, false, true]",
        "periodic = [false, true]",
    );
    expect_at(&t, "domain.periodic", "periodic");
}

#[test]
fn missing_required_key() {
    let t = mutate("youngs_modulus = 1.0e7\n", "");
    let e = error_of(&t);
    let i = e
        .issues()
        .iter()
        .find(|i| i.key == "particles.youngs_modulus")
        .expect("names the missing key");
    assert!(i.line.is_some(), "{e}");
    assert!(e.to_string().contains("missing field"));
}

#[test]
fn syntax_error_has_line() {
    let t = mutate("[time]", "[time");
    let e = error_of(&t);
    assert_eq!(e.issues()[0].line, Some(line_of(&t, "[time")), "{e}");
}

#[test]
fn zero_domain_size() {
    expect_at(
        &mutate("size = [0.0096,", "size = [0.0,"),
        "domain.size[0]",
        "size = [0.0",
    );
}

#[test]
fn negative_viscosity() {
    expect_at(
        &mutate("viscosity = 0.01", "viscosity = -0.01"),
        "fluid.viscosity",
        "viscosity",
    );
}

#[test]
fn tau_at_one_half() {
    let t = mutate("max_velocity = 0.1", "tau = 0.5");
    let e = expect_at(&t, "fluid.tau", "tau = 0.5");
    assert!(e.to_string().contains("> 0.5"));
}

#[test]
fn tau_below_one_half() {
    expect_at(
        &mutate("max_velocity = 0.1", "tau = 0.3"),
        "fluid.tau",
        "tau = 0.3",
    );
}

#[test]
fn both_tau_and_max_velocity() {
    expect_at(
        &mutate("max_velocity = 0.1", "max_velocity = 0.1\ntau = 0.8"),
        "fluid.tau",
        "tau = 0.8",
    );
}

#[test]
fn neither_tau_nor_max_velocity() {
    expect_at(&mutate("max_velocity = 0.1\n", ""), "fluid", "[fluid]");
}

#[test]
fn both_resolutions() {
    expect_at(
        &mutate(
            "cells_per_diameter = 5",
            "cells_per_diameter = 5\ncell_size = 1e-4",
        ),
        "fluid.cell_size",
        "cell_size",
    );
}

#[test]
fn probe_outside_domain() {
    let t = mutate(
        "probes = [[0.004, 0.0038, 0.002]]",
        "probes = [[0.004, 0.0038, 0.002], [0.02, 0.001, 0.001]]",
    );
    let e = expect_at(&t, "fluid.probes[1][0]", "probes");
    assert!(e.to_string().contains("outside the domain"));
}

#[test]
fn unknown_collision() {
    let e = expect_at(
        &mutate("collision = \"bgk\"", "collision = \"mrt\""),
        "fluid.collision",
        "mrt",
    );
    assert!(e.to_string().contains("bgk"), "says what is allowed: {e}");
}

#[test]
fn unknown_lubrication_model() {
    let e = expect_at(
        &mutate(
            "friction = 0.4",
            "friction = 0.4\nlubrication = \"tangential\"",
        ),
        "particles.lubrication",
        "lubrication",
    );
    assert!(
        e.to_string().contains("normal"),
        "says what is allowed: {e}"
    );
}

#[test]
fn lubrication_lengths_need_the_model_and_a_positive_value() {
    // Without `lubrication = "normal"` the lengths are unused: an error, not silently ignored.
    expect_at(
        &mutate(
            "friction = 0.4",
            "friction = 0.4\nlubrication_cutoff_cells = 1.0",
        ),
        "particles.lubrication_cutoff_cells",
        "lubrication_cutoff_cells",
    );
    expect_at(
        &mutate(
            "friction = 0.4",
            "friction = 0.4\nlubrication = \"normal\"\nlubrication_roughness = -1e-6",
        ),
        "particles.lubrication_roughness",
        "lubrication_roughness",
    );
    // The roughness must lie below the cutoff (here 0.5 of a 0.16 mm spacing).
    let e = expect_at(
        &mutate(
            "friction = 0.4",
            "friction = 0.4\nlubrication = \"normal\"\nlubrication_cutoff_cells = 0.5\nlubrication_roughness = 1e-4",
        ),
        "particles.lubrication_roughness",
        "lubrication_roughness",
    );
    assert!(e.to_string().contains("cutoff"), "{e}");
}

#[test]
fn lubrication_in_a_wet_job_reaches_the_dem_in_si() {
    let text = mutate("friction = 0.4", "friction = 0.4\nlubrication = \"normal\"");
    let scene = JobSpec::parse(&text, "wet.toml")
        .unwrap()
        .to_scene()
        .unwrap();
    let l = lbdem::sim::lubrication(&scene).expect("lubrication on");
    let dx = scene.fluid.as_ref().unwrap().units.dx_m;
    assert!((l.viscosity_pa_s / 0.01 - 1.0).abs() < 1e-12);
    assert!(
        (l.cutoff_m / (lbdem::job::spec::DEFAULT_LUBRICATION_CUTOFF_CELLS * dx) - 1.0).abs()
            < 1e-12
    );
    assert!((l.min_gap_m / (1e-3 * 0.8e-3) - 1.0).abs() < 1e-12);
    // The default is off.
    let scene = JobSpec::parse(GOOD, "good.toml")
        .unwrap()
        .to_scene()
        .unwrap();
    assert!(lbdem::sim::lubrication(&scene).is_none());
}

#[test]
fn restitution_zero() {
    expect_at(
        &mutate("restitution = 0.65", "restitution = 0.0"),
        "particles.restitution",
        "restitution",
    );
}

#[test]
fn restitution_above_one() {
    expect_at(
        &mutate("restitution = 0.65", "restitution = 1.5"),
        "particles.restitution",
        "restitution",
    );
}

#[test]
fn poisson_one_half() {
    let e = expect_at(
        &mutate("poisson_ratio = 0.24", "poisson_ratio = 0.5"),
        "particles.poisson_ratio",
        "poisson",
    );
    assert!(e.to_string().contains("0.5"));
}

#[test]
fn negative_youngs_modulus() {
    expect_at(
        &mutate("youngs_modulus = 1.0e7", "youngs_modulus = -1.0e7"),
        "particles.youngs_modulus",
        "youngs",
    );
}

#[test]
fn negative_friction() {
    expect_at(
        &mutate("friction = 0.4", "friction = -0.1"),
        "particles.friction",
        "friction",
    );
}

#[test]
fn diameter_range_reversed() {
    expect_at(
        &mutate("diameter = 0.8e-3", "diameter = [1.0e-3, 0.5e-3]"),
        "particles.diameter",
        "diameter",
    );
}

#[test]
fn diameter_wrong_shape() {
    expect_at(
        &mutate("diameter = 0.8e-3", "diameter = \"big\""),
        "particles.diameter",
        "diameter",
    );
}

#[test]
fn dem_substeps_zero() {
    expect_at(
        &mutate("dem_substeps = \"auto\"", "dem_substeps = 0"),
        "particles.dem_substeps",
        "dem_substeps",
    );
}

#[test]
fn time_step_bad_word() {
    expect_at(
        &mutate("time_step = \"auto\"", "time_step = \"fast\""),
        "particles.time_step",
        "time_step",
    );
}

#[test]
fn insert_region_outside_domain() {
    let t = mutate("max = [0.005, 0.008, 0.004]", "max = [0.005, 0.012, 0.004]");
    expect_at(&t, "particles.insert.region.max[1]", "region");
}

#[test]
fn insert_region_inverted() {
    let t = mutate("min = [0.0, 0.0, 0.0]", "min = [0.006, 0.0, 0.0]");
    expect_at(&t, "particles.insert.region.max[0]", "region");
}

#[test]
fn insert_too_many_grains() {
    expect_at(
        &mutate("count = 100", "count = 100000"),
        "particles.insert.count",
        "count",
    );
}

#[test]
fn insert_negative_count() {
    expect_at(
        &mutate("count = 100", "count = -5"),
        "particles.insert.count",
        "count",
    );
}

#[test]
fn trim_above_outside_domain() {
    expect_at(
        &mutate("trim_above = 0.006", "trim_above = 0.02"),
        "particles.insert.trim_above",
        "trim_above",
    );
}

#[test]
fn insert_region_too_thin_to_pour() {
    // 1 mm tall: wider than a grain, but a poured layer needs 1.5 diameters (1.2 mm); before the
    // check such a region silently received no grain at all.
    let t = mutate("max = [0.005, 0.008, 0.004]", "max = [0.005, 0.001, 0.004]");
    let e = expect_at(&t, "particles.insert.region.max[1]", "region");
    assert!(e.to_string().contains("1.5 diameters"), "{e}");
}

#[test]
fn wave_height_below_one_and_a_half_diameters() {
    let t = mutate(
        "trim_above = 0.006",
        "trim_above = 0.006\nwave_height = 0.001",
    );
    let e = expect_at(&t, "particles.insert.wave_height", "wave_height");
    assert!(e.to_string().contains("allowed"), "{e}");
}

#[test]
fn wave_height_taller_than_region() {
    let t = mutate(
        "trim_above = 0.006",
        "trim_above = 0.006\nwave_height = 0.02",
    );
    expect_at(&t, "particles.insert.wave_height", "wave_height");
}

#[test]
fn wall_zero_normal() {
    expect_at(
        &mutate("normal = [-1.0, 0.0, 0.0]", "normal = [0.0, 0.0, 0.0]"),
        "walls[0].normal",
        "normal",
    );
}

#[test]
fn wall_duplicate_name() {
    let t = mutate(
        "[time]",
        "[[walls]]\nname = \"gate\"\npoint = [0.0, 0.0, 0.0]\nnormal = [0.0, 1.0, 0.0]\n\n[time]",
    );
    let e = error_of(&t);
    let i = e
        .issues()
        .iter()
        .find(|i| i.key == "walls[1].name")
        .expect("names walls[1].name");
    assert_eq!(
        i.line,
        Some(line_of(&t, "point = [0.0, 0.0, 0.0]") - 1),
        "{e}"
    );
}

#[test]
fn bad_duration_unit() {
    let e = expect_at(
        &mutate("every_wall = \"30m\"", "every_wall = \"30x\""),
        "checkpoint.every_wall",
        "every_wall",
    );
    assert!(e.to_string().contains("23h50m"));
}

#[test]
fn bad_duration_no_unit() {
    expect_at(
        &mutate("every_wall = \"30m\"", "every_wall = \"30\""),
        "checkpoint.every_wall",
        "every_wall",
    );
}

#[test]
fn keep_zero() {
    expect_at(&mutate("keep = 3", "keep = 0"), "checkpoint.keep", "keep");
}

#[test]
fn end_zero() {
    expect_at(&mutate("end = 0.1", "end = 0.0"), "time.end", "end =");
}

#[test]
fn end_negative() {
    expect_at(&mutate("end = 0.1", "end = -1"), "time.end", "end =");
}

#[test]
fn gravity_not_finite() {
    expect_at(
        &mutate("gravity = [0.0, -9.81, 0.0]", "gravity = [0.0, nan, 0.0]"),
        "domain.gravity[1]",
        "gravity",
    );
}

#[test]
fn negative_series_interval() {
    expect_at(
        &mutate("series_every = 0.004", "series_every = -0.004"),
        "output.series_every",
        "series_every",
    );
}

#[test]
fn face_velocity_normal_component() {
    let t = mutate(
        "gravity = [0.0, -9.81, 0.0]",
        "gravity = [0.0, -9.81, 0.0]\nface_velocity = { \"y+\" = [0.0, 0.1, 0.0] }",
    );
    expect_at(&t, "domain.face_velocity.y+", "face_velocity");
}

#[test]
fn domain_not_whole_cells() {
    // 0.0081 m is 50.6 cells of 0.16 mm: caught when deriving the grid.
    expect_at(
        &mutate("size = [0.0096, 0.008,", "size = [0.0096, 0.0081,"),
        "domain.size[1]",
        "size =",
    );
}

#[test]
fn placed_particle_overlapping_floor() {
    let t = mutate(
        "[[walls]]",
        "[[particles.place]]\nposition = [0.008, 0.0002, 0.002]\n\n[[walls]]",
    );
    let e = expect_at(&t, "particles.place[0].position[1]", "position = [0.008");
    assert!(e.to_string().contains("overlaps the domain wall"));
}

#[test]
fn placed_particle_outside_domain() {
    let t = mutate(
        "[[walls]]",
        "[[particles.place]]\nposition = [0.008, 0.004, 0.009]\n\n[[walls]]",
    );
    expect_at(&t, "particles.place[0].position[2]", "position = [0.008");
}

#[test]
fn placed_particle_behind_gate() {
    // The gate at x = 5 mm faces -x; a particle centred 0.2 mm on its -x side overlaps it
    // (with the gate removed at t = 0 it would be allowed).
    let t = mutate(
        "[[walls]]",
        "[[particles.place]]\nposition = [0.0048, 0.004, 0.002]\n\n[[walls]]",
    );
    assert!(JobSpec::parse(&t, "ok.toml").is_ok());
    let t = t.replacen("remove_at = 0.0\n", "", 1);
    let e = expect_at(&t, "particles.place[0].position", "position = [0.0048");
    assert!(e.to_string().contains("gate"));
}

#[test]
fn several_problems_are_all_reported() {
    let t = mutate("friction = 0.4", "friction = -1.0")
        .replacen("keep = 3", "keep = 0", 1)
        .replacen("restitution = 0.65", "restitution = 2.0", 1);
    let e = error_of(&t);
    let keys = e.keys();
    for k in [
        "particles.friction",
        "checkpoint.keep",
        "particles.restitution",
    ] {
        assert!(keys.contains(&k), "{k} missing from {keys:?}");
    }
    assert!(e.to_string().contains("3 problems"));
}

#[test]
fn insert_in_a_fork_is_rejected() {
    let t = mutate(
        "name = \"good\"",
        "name = \"good\"\n[start]\nfrom = \"parent.toml\"",
    );
    expect_at(&t, "particles.insert", "[particles.insert]");
}

// ----- forks: files on disk -----

fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// A dry parent (deposition-like): GOOD without the fluid.
fn parent_text() -> String {
    let start = GOOD.find("[fluid]").unwrap();
    let end = GOOD.find("[particles]").unwrap();
    let mut s = String::from(&GOOD[..start]);
    s.push_str(&GOOD[end..]);
    s.replace("dem_substeps = \"auto\"\n", "")
}

/// A collapse-like child: fluid added, friction changed, gate removed, no insertion.
fn child_text(from: &str) -> String {
    let mut s = format!("name = \"child\"\n\n[start]\nfrom = \"{from}\"\n\n");
    let f0 = GOOD.find("[fluid]").unwrap();
    let ins = GOOD.find("[particles.insert]").unwrap();
    let walls = GOOD.find("[[walls]]").unwrap();
    s.push_str(&GOOD[f0..ins]);
    s.push_str(&GOOD[walls..]);
    s
}

#[test]
fn fork_of_a_job_merges() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "parent.toml", &parent_text());
    let child = write(dir.path(), "child.toml", &child_text("parent.toml"));
    let (merged, lineage) = load_merged(&child).unwrap();
    assert_eq!(lineage.jobs.len(), 2);
    assert!(merged.domain.is_some() && merged.fluid.is_some());
    assert!(merged.particles.as_ref().unwrap().insert.is_none());
    let scene = merged.to_scene().unwrap();
    assert!(scene.forked && scene.fluid.is_some());
}

#[test]
fn missing_parent() {
    let dir = tempfile::tempdir().unwrap();
    let text = child_text("nope.toml");
    let child = write(dir.path(), "child.toml", &text);
    let spec = JobSpec::load(&child).unwrap();
    let e = resolve_start(&spec).unwrap_err();
    println!("{e}");
    assert_eq!(e.issues()[0].key, "start.from");
    assert_eq!(e.issues()[0].line, Some(line_of(&text, "from =")));
    assert!(e.to_string().contains("nope.toml") && e.to_string().contains("not found"));
    assert!(load_merged(&child).is_err());
}

#[test]
fn fork_that_renames_the_gate_is_rejected() {
    // A renamed gate would be added next to the parent's, which would then never be removed:
    // the column would stand behind it for the whole "collapse".
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "parent.toml", &parent_text());
    let text = child_text("parent.toml").replace("name = \"gate\"", "name = \"gate2\"");
    let child = write(dir.path(), "child.toml", &text);
    let e = load_merged(&child).unwrap_err();
    println!("{e}");
    assert_eq!(e.issues()[0].key, "walls[0].name");
    assert_eq!(e.issues()[0].line, Some(line_of(&text, "name = \"gate2\"")));
    assert!(e.to_string().contains("`gate`") && e.to_string().contains("merge by name"));
}

#[test]
fn fork_that_changes_the_domain() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "parent.toml", &parent_text());
    let mut text = child_text("parent.toml");
    text = text.replacen("[fluid]", "[domain]\nsize = [0.020, 0.008, 0.004]\nperiodic = [false, false, true]\ngravity = [0.0, -9.81, 0.0]\n\n[fluid]", 1);
    let child = write(dir.path(), "child.toml", &text);
    let e = load_merged(&child).unwrap_err();
    println!("{e}");
    assert_eq!(e.issues()[0].key, "domain.size");
    assert_eq!(e.issues()[0].line, Some(line_of(&text, "size = [0.020")));
    assert!(e.to_string().contains("may not change [domain]"));
}

#[test]
fn fork_that_changes_the_lattice() {
    let dir = tempfile::tempdir().unwrap();
    // A parent with a fluid at 5 cells per diameter; the child asks for 4.
    let parent = write(dir.path(), "parent.toml", GOOD);
    let text =
        child_text("parent.toml").replacen("cells_per_diameter = 5", "cells_per_diameter = 4", 1);
    let child = write(dir.path(), "child.toml", &text);
    let p = JobSpec::load(&parent).unwrap();
    let c = JobSpec::load(&child).unwrap();
    let e = merge_fork(&p, &c).unwrap_err();
    println!("{e}");
    assert_eq!(e.issues()[0].key, "fluid.cells_per_diameter");
    assert_eq!(
        e.issues()[0].line,
        Some(line_of(&text, "cells_per_diameter"))
    );
}

#[test]
fn cycle_of_parents() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "a.toml", &child_text("b.toml"));
    let b = write(dir.path(), "b.toml", &child_text("a.toml"));
    let e = load_lineage(&b).unwrap_err();
    let msg = e.to_string();
    println!("{msg}");
    assert!(matches!(e, JobError::Cycle { ref chain } if chain.len() == 3));
    assert!(msg.contains("a.toml") && msg.contains("b.toml") && msg.contains("cycle"));
    assert_eq!(e.keys(), vec!["start.from"]);
}

#[test]
fn self_parent_is_a_cycle() {
    let dir = tempfile::tempdir().unwrap();
    let a = write(dir.path(), "a.toml", &child_text("a.toml"));
    assert!(matches!(load_lineage(&a), Err(JobError::Cycle { .. })));
}

#[test]
fn unreadable_file() {
    let e = JobSpec::load("/nonexistent/dir/job.toml").unwrap_err();
    assert!(matches!(e, JobError::Io { .. }));
    assert!(e.to_string().contains("/nonexistent/dir/job.toml"));
}

#[test]
fn insert_region_across_the_gate() {
    let t = mutate("max = [0.005, 0.008, 0.004]", "max = [0.007, 0.008, 0.004]");
    // Allowed while the gate is removed at t = 0; rejected once the gate stands.
    assert!(JobSpec::parse(&t, "ok.toml").is_ok());
    let t = t.replacen("remove_at = 0.0\n", "", 1);
    let e = expect_at(&t, "particles.insert.region", "region");
    assert!(e.to_string().contains("gate"));
}

#[test]
fn fork_that_resizes_the_grains() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "parent.toml", &parent_text());
    let text = child_text("parent.toml").replacen("diameter = 0.8e-3", "diameter = 1.0e-3", 1);
    let child = write(dir.path(), "child.toml", &text);
    let e = load_merged(&child).unwrap_err();
    assert_eq!(e.issues()[0].key, "particles.diameter");
    assert_eq!(
        e.issues()[0].line,
        Some(line_of(&text, "diameter = 1.0e-3"))
    );
}
