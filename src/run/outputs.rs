//! The runner's side of the outputs: what to observe at each series step, the VTK frames, the
//! snapshots and the end-of-run plots and summary. It reads the state (never writes it) and hands
//! plain arrays to [`crate::output`].

use crate::observe;
use crate::output::series::{SeriesLayout, SeriesWriter};
use crate::output::vtk::{self, DataArray, PvdCollection, PvdEntry, Values};
use crate::run::folder::RunFolder;
use crate::scene::Scene;
use crate::sim::{Model, State};
use std::path::Path;

pub use crate::output::summary::SNAPSHOT_TIMES_S;

/// Output writers of one run.
pub struct Outputs {
    folder: RunFolder,
    series: SeriesWriter,
    pvd: Option<PvdCollection>,
    name: String,
    runout_length_m: Option<f64>,
    column_x_range_m: [f64; 2],
    probes: usize,
    has_particles: bool,
    /// Steps at which a Fig. 2 snapshot is drawn (collapse runs).
    pub snapshot_steps: Vec<u64>,
    plots: bool,
    /// Packing fraction of the grains at the start of the job in the column's measuring box:
    /// the thickness front spreads a bin's solid volume at it.
    phi0: f64,
    scratch: Vec<f64>,
    disp: Vec<f64>,
    probe: Vec<(f64, f64)>,
    row: Vec<f64>,
    /// Where the row's mass drift goes, and the initial mass it is relative to.
    mass_at: Option<usize>,
    mass0: f64,
}

/// Errors of the outputs.
pub type Result<T> = std::result::Result<T, crate::output::OutputError>;

impl Outputs {
    /// Open the run's outputs: fresh (truncating) or for a resume (dropping rows after the
    /// resume time, so each output time appears exactly once).
    pub fn open(
        folder: &RunFolder,
        spec: &crate::job::spec::JobSpec,
        scene: &Scene,
        model: &Model,
        state: &State,
        resumed: bool,
    ) -> Result<Self> {
        let has_particles = state.dem.is_some();
        let has_fluid = state.fluid.is_some();
        let runout_length_m = spec.output.runout_length;
        let probes = model.fluid.as_ref().map_or(0, |f| f.probes_m.len());
        let layout = SeriesLayout {
            runout: runout_length_m.is_some() && has_particles,
            particles: has_particles,
            packing_fraction: has_particles,
            probes,
            fluid: has_fluid,
            extra: extra_columns(has_particles, probes, has_fluid),
        };
        let cols = layout.columns();
        let series = if resumed {
            SeriesWriter::open_for_resume(&folder.series(), &cols, state.clock.time_s())?
        } else {
            SeriesWriter::create(&folder.series(), &cols)?
        };
        let pvd_path = folder.vtk().join("series.pvd");
        let pvd = if spec.output.vtk_every.is_some() {
            std::fs::create_dir_all(folder.vtk()).map_err(|e| crate::output::OutputError::Io {
                path: folder.vtk(),
                source: e,
            })?;
            Some(if resumed && pvd_path.exists() {
                PvdCollection::open_for_resume(&pvd_path, state.clock.time_s())?
            } else {
                PvdCollection::create(&pvd_path)
            })
        } else {
            None
        };
        // The column's x extent: from the rear wall to the gate (a wall named "gate"), else L_i.
        let gate_x = scene
            .walls
            .iter()
            .find(|w| w.name == "gate")
            .map(|w| w.point_m[0]);
        let column_x_range_m = [
            0.0,
            gate_x.or(runout_length_m).unwrap_or(scene.domain.size_m[0]),
        ];
        let snapshot_steps = if runout_length_m.is_some() && has_particles {
            SNAPSHOT_TIMES_S
                .iter()
                .filter(|&&t| t <= scene.end_time_s + 1e-12)
                .map(|&t| model.steps_for(t))
                .collect()
        } else {
            Vec::new()
        };
        let phi0 = start_packing_fraction(state, model, column_x_range_m);
        Ok(Self {
            folder: folder.clone(),
            series,
            pvd,
            name: scene.name.clone(),
            runout_length_m,
            column_x_range_m,
            probes,
            has_particles,
            snapshot_steps,
            plots: spec.output.plots,
            phi0,
            scratch: Vec::new(),
            disp: Vec::new(),
            probe: Vec::new(),
            row: Vec::new(),
            mass_at: None,
            mass0: f64::NAN,
        })
    }

    /// Append one series row for the current state. `fluid_mass` is the fluid's total mass of
    /// this state when the caller has it from the guard's pass
    /// ([`State::check_sound_and_mass`]); without it the mass is summed here.
    pub fn observe(&mut self, state: &State, model: &Model, fluid_mass: Option<f64>) -> Result<()> {
        self.begin_row(state, model);
        let m = state
            .fluid
            .as_ref()
            .map(|f| fluid_mass.unwrap_or_else(|| f.total_mass()));
        self.finish_row(m)
    }

    /// Form the series row of the current state, all but its fluid mass, which
    /// [`Outputs::finish_row`] adds (from the next fluid step's observation of this state, or a
    /// read pass) before the row is written.
    pub fn begin_row(&mut self, state: &State, model: &Model) {
        self.row.clear();
        self.mass_at = None;
        self.row.push(state.clock.time_s());
        self.row.push(state.clock.step as f64);
        let mut grains = [f64::NAN; 6];
        if let (Some(d), Some(dm)) = (&state.dem, &model.dem) {
            let p = &d.particles;
            let diam = dm.mean_diameter_m;
            let depth = model.domain.size_m[2];
            let f =
                observe::Fronts::of(&p.pos, &p.radius, diam, depth, self.phi0, &mut self.scratch);
            if let Some(l) = self.runout_length_m {
                let fx = f.map_or(f64::NAN, |f| f.thickness_x_m);
                self.row.push(fx / l);
                self.row.push(fx);
            }
            self.row.push(d.kinetic_energy_j());
            self.row.push(observe::max_speed(&p.vel));
            let phi = observe::column_measuring_box(
                &p.pos,
                self.column_x_range_m,
                depth,
                2.0 * diam,
                &mut self.scratch,
            )
            .map_or(f64::NAN, |bx| {
                observe::packing_fraction_in_box(&p.pos, &p.radius, &bx)
            });
            self.row.push(phi);
            self.disp = xy_displacement(state, f64::NAN);
            grains = [
                f.map_or(f64::NAN, |f| f.max_x_m),
                d.coordination_number(),
                f.map_or(f64::NAN, |f| f.gap_x_m),
                f.map_or(f64::NAN, |f| f.p99_x_m),
                observe::immobile_share(&self.disp, diam),
                face_angle_deg(p, diam),
            ];
        }
        let mut reference = f64::NAN;
        if state.fluid.is_some() {
            reference = state.probe_pressures(model, &mut self.probe);
            for &(p, _) in &self.probe {
                self.row.push(p);
            }
            self.mass0 = state.observers.initial_fluid_mass.unwrap_or(f64::NAN);
            self.mass_at = Some(self.row.len());
            self.row.push(f64::NAN);
        }
        if self.has_particles {
            self.row.extend_from_slice(&grains);
        }
        if state.fluid.is_some() {
            for &(_, covered) in &self.probe {
                self.row.push(covered);
            }
            self.row.push(reference);
        }
        debug_assert!(self.probes == model.fluid.as_ref().map_or(0, |f| f.probes_m.len()));
    }

    /// Write the row [`Outputs::begin_row`] formed, with the fluid's total mass of its state
    /// (lattice units; `None` without a fluid).
    pub fn finish_row(&mut self, fluid_mass: Option<f64>) -> Result<()> {
        if let (Some(i), Some(m)) = (self.mass_at, fluid_mass) {
            self.row[i] = (m - self.mass0) / self.mass0;
        }
        self.series.write_row(&self.row)?;
        Ok(())
    }

    /// Write a VTK frame (particles and, strided, the fluid) and add it to series.pvd.
    pub fn vtk(&mut self, state: &State, model: &Model) -> Result<()> {
        let step = state.clock.step;
        let t = state.clock.time_s();
        let dir = self.folder.vtk();
        let mut entries = Vec::new();
        if let Some(d) = &state.dem {
            let p = &d.particles;
            let pos: Vec<[f64; 3]> = p.pos.iter().map(|v| [v.x, v.y, v.z]).collect();
            let vel: Vec<[f64; 3]> = p.vel.iter().map(|v| [v.x, v.y, v.z]).collect();
            let omg: Vec<[f64; 3]> = p.omega.iter().map(|v| [v.x, v.y, v.z]).collect();
            let fh: Vec<[f64; 3]> = p.force_ext.iter().map(|v| [v.x, v.y, v.z]).collect();
            let fc: Vec<[f64; 3]> = p.force_contact.iter().map(|v| [v.x, v.y, v.z]).collect();
            let diam: Vec<f64> = p.radius.iter().map(|r| 2.0 * r).collect();
            let disp = xy_displacement(state, f64::NAN);
            let file = format!("particles_{step:010}.vtp");
            vtk::write_vtp(
                &dir.join(&file),
                &DataArray::vec3_f64("position", &pos),
                &[
                    DataArray::scalar("id", Values::U64(&p.id)),
                    DataArray::scalar("diameter", Values::F64(&diam)),
                    DataArray::vec3_f64("velocity", &vel),
                    DataArray::vec3_f64("angular_velocity", &omg),
                    DataArray::scalar("displacement_xy", Values::F64(&disp)),
                    DataArray::vec3_f64("hydro_force", &fh),
                    DataArray::vec3_f64("contact_force", &fc),
                ],
            )?;
            entries.push(PvdEntry {
                time_s: t,
                part: 0,
                name: "particles".into(),
                file,
            });
        }
        if let (Some(f), Some(fm)) = (&state.fluid, &model.fluid) {
            // Keep a frame below about 2 million samples: every k-th cell along each axis.
            let n = fm.grid.n;
            let cells = fm.grid.cells() as f64;
            let k = ((cells / 2.0e6).cbrt().ceil() as usize).max(1);
            let m = [n[0].div_ceil(k), n[1].div_ceil(k), n[2].div_ceil(k)];
            let len = m[0] * m[1] * m[2];
            let mut pressure = Vec::with_capacity(len);
            let mut velocity = Vec::with_capacity(len);
            let mut solid = vec![0.0f64; len];
            let vscale = fm.units.dx_m / fm.units.dt_s;
            for z in 0..m[2] {
                for y in 0..m[1] {
                    for x in 0..m[0] {
                        let cell = fm.grid.index(x * k, y * k, z * k);
                        let (rho, u) = f.density_velocity(cell, &fm.params);
                        pressure.push(crate::lbm::excess_pressure_pa(rho, &fm.units));
                        velocity.push([u[0] * vscale, u[1] * vscale, u[2] * vscale]);
                    }
                }
            }
            let psm = state.partial_solid();
            for c in 0..psm.cells.len() {
                let [x, y, z] = fm.grid.coords(psm.cells[c] as usize);
                if x % k == 0 && y % k == 0 && z % k == 0 {
                    let b: f64 = psm.entries(c).map(|e| psm.entry_b[e]).sum();
                    solid[x / k + m[0] * (y / k + m[1] * (z / k))] = eps_from_b(b, fm);
                }
            }
            let lattice = vtk::Lattice {
                cells: m,
                spacing_m: [fm.units.dx_m * k as f64; 3],
                origin_m: [0.0; 3],
                order: vtk::MemoryOrder::XFastest,
            };
            let file = format!("fluid_{step:010}.vti");
            vtk::write_vti(
                &dir.join(&file),
                &lattice,
                &vtk::Sampling::full(),
                &[
                    DataArray::scalar("excess_pressure_pa", Values::F64(&pressure)),
                    DataArray::vec3_f64("velocity", &velocity),
                    DataArray::scalar("solid_fraction", Values::F64(&solid)),
                ],
            )?;
            entries.push(PvdEntry {
                time_s: t,
                part: 1,
                name: "fluid".into(),
                file,
            });
        }
        if let Some(pvd) = self.pvd.as_mut() {
            for e in entries {
                pvd.add(e)?;
            }
        }
        Ok(())
    }

    /// Draw a Fig. 2 snapshot if one is due at this step.
    pub fn snapshot_if_due(&mut self, state: &State, model: &Model) -> Result<()> {
        if !self.snapshot_steps.contains(&state.clock.step) || !self.plots {
            return Ok(());
        }
        self.snapshot(
            state,
            model,
            &format!("snapshot_{:.3}.png", state.clock.time_s()),
        )
    }

    fn snapshot(&mut self, state: &State, model: &Model, file: &str) -> Result<()> {
        let (Some(d), Some(dm)) = (&state.dem, &model.dem) else {
            return Ok(());
        };
        let p = &d.particles;
        let x: Vec<f64> = p.pos.iter().map(|v| v.x).collect();
        let y: Vec<f64> = p.pos.iter().map(|v| v.y).collect();
        let diam: Vec<f64> = p.radius.iter().map(|r| 2.0 * r).collect();
        let disp = xy_displacement(state, 0.0);
        let size = model.domain.size_m;
        crate::output::plot::plot_snapshot(
            &self.folder.plots().join(file),
            &crate::output::plot::Grains {
                x_m: &x,
                y_m: &y,
                diameter_m: &diam,
                displacement_xy_m: &disp,
            },
            &crate::output::plot::Snapshot {
                name: &self.name,
                time_s: state.clock.time_s(),
                d_m: dm.mean_diameter_m,
                x_range_m: (0.0, size[0]),
                y_range_m: (0.0, size[1]),
                width_px: 1200,
            },
        )
    }

    /// deposition.md: packing fraction in the measuring box and over the whole column, mean
    /// coordination number, grain count and column height.
    fn write_deposition_summary(&mut self, state: &State, model: &Model) -> Result<()> {
        let (Some(d), Some(dm)) = (&state.dem, &model.dem) else {
            return Ok(());
        };
        let p = &d.particles;
        let diam = dm.mean_diameter_m;
        let depth = model.domain.size_m[2];
        let bx = observe::column_measuring_box(
            &p.pos,
            self.column_x_range_m,
            depth,
            2.0 * diam,
            &mut self.scratch,
        );
        let phi_box = bx.map_or(f64::NAN, |b| {
            observe::packing_fraction_in_box(&p.pos, &p.radius, &b)
        });
        let trim = model.deposition.as_ref().and_then(|d| d.trim_above_m);
        // Whole column: all grains over L x H x depth, H the trim height (or the highest grain top).
        let top = p
            .pos
            .iter()
            .zip(&p.radius)
            .map(|(x, r)| x.y + r)
            .fold(0.0, f64::max);
        let h = trim.unwrap_or(top);
        let len = self.column_x_range_m[1] - self.column_x_range_m[0];
        let solid: f64 = p.radius.iter().map(|r| observe::sphere_volume(*r)).sum();
        let phi_col = solid / (len * h * depth);
        let mut md = String::new();
        md.push_str(&format!("# Deposition summary: {}\n\n", self.name));
        md.push_str("| quantity | value |\n|---|---|\n");
        md.push_str(&format!("| grains | {} |\n", p.len()));
        md.push_str(&format!(
            "| settled at (s) | {:.4} |\n",
            state.clock.time_s()
        ));
        md.push_str(&format!(
            "| kinetic energy (J) | {:.3e} |\n",
            d.kinetic_energy_j()
        ));
        md.push_str(&format!("| highest grain top (mm) | {:.3} |\n", top * 1e3));
        if let Some(b) = bx {
            md.push_str(&format!(
                "| packing fraction, measuring box x {:.1}-{:.1} mm, y {:.1}-{:.1} mm | {:.4} |\n",
                b.min[0] * 1e3,
                b.max[0] * 1e3,
                b.min[1] * 1e3,
                b.max[1] * 1e3,
                phi_box
            ));
        }
        md.push_str(&format!(
            "| packing fraction, whole column ({:.1} x {:.1} x {:.1} mm) | {:.4} |\n",
            len * 1e3,
            h * 1e3,
            depth * 1e3,
            phi_col
        ));
        md.push_str(&format!(
            "| mean coordination number (pairs) | {:.3} |\n",
            d.coordination_number()
        ));
        md.push_str("\nThe paper's columns: 0.621 (dense, deposited with friction 0.0) and 0.565 (loose, friction 1.0).\n");
        crate::output::write_atomic(&self.folder.dir().join("deposition.md"), md.as_bytes())?;
        tracing::info!(
            "{}: packing fraction {:.4} (measuring box), {:.4} (whole column), coordination {:.3}",
            self.name,
            phi_box,
            phi_col,
            d.coordination_number()
        );
        Ok(())
    }

    /// End of the run: plots from series.csv and the collapse summary.
    pub fn finish(&mut self, state: &State, model: &Model) -> Result<()> {
        if self.plots {
            plots_for_run(&self.folder, &self.name)?;
            if state.dem.is_some() && self.runout_length_m.is_none() {
                self.snapshot(state, model, "final.png")?;
            }
        }
        if let (Some(l), true) = (self.runout_length_m, self.has_particles) {
            write_summary(&self.folder, &self.name, state, model, l)?;
        }
        if model.deposition.is_some() {
            self.write_deposition_summary(state, model)?;
        }
        Ok(())
    }
}

/// xy-displacement of every grain since the start of the job (m); grains without a reference
/// position (none in practice) get `missing`.
fn xy_displacement(state: &State, missing: f64) -> Vec<f64> {
    let Some(d) = &state.dem else {
        return Vec::new();
    };
    let reference: Vec<nalgebra::Vector3<f64>> = state
        .observers
        .reference_pos_m
        .iter()
        .map(|r| nalgebra::Vector3::from(*r))
        .collect();
    let mut disp = Vec::new();
    observe::displacement_xy(&d.particles.pos, &reference, &mut disp);
    disp.resize(d.particles.len(), missing);
    disp
}

/// The series columns after `mass_drift`: the grains' (foremost leading edge, coordination
/// number, the other front definitions, the Fig. 2 black class, the face angle), then each
/// probe's covered share and the reference probe's pressure.
fn extra_columns(has_particles: bool, probes: usize, has_fluid: bool) -> Vec<String> {
    let mut c: Vec<String> = Vec::new();
    if has_particles {
        for name in [
            "max_x",
            "coordination_number",
            "front_gap_x",
            "front_p99_x",
            "immobile_share",
            "face_angle",
        ] {
            c.push(name.into());
        }
    }
    if has_fluid {
        c.extend((0..probes).map(|i| format!("probe_{i}_covered")));
        c.push("reference_pressure".into());
    }
    c
}

/// Packing fraction of the grains at the start of the job (their reference positions) in the
/// column's measuring box; 0.6, a random packing's, when there is no such box.
fn start_packing_fraction(state: &State, model: &Model, x_range_m: [f64; 2]) -> f64 {
    let (Some(d), Some(dm)) = (&state.dem, &model.dem) else {
        return 0.6;
    };
    let pos: Vec<nalgebra::Vector3<f64>> = state
        .observers
        .reference_pos_m
        .iter()
        .map(|r| nalgebra::Vector3::from(*r))
        .collect();
    let radius = &d.particles.radius[..pos.len().min(d.particles.len())];
    let pos = &pos[..radius.len()];
    observe::column_measuring_box(
        pos,
        x_range_m,
        model.domain.size_m[2],
        2.0 * dm.mean_diameter_m,
        &mut Vec::new(),
    )
    .map(|bx| observe::packing_fraction_in_box(pos, radius, &bx))
    .filter(|phi| phi.is_finite() && *phi > 0.0)
    .unwrap_or(0.6)
}

/// Angle (deg) of the deposit's sloping face from the horizontal, by the summary's definition
/// (bins of two diameters; docs/observables.md); NaN without a face.
fn face_angle_deg(p: &crate::dem::Particles, d_m: f64) -> f64 {
    let x: Vec<f64> = p.pos.iter().map(|v| v.x).collect();
    let y: Vec<f64> = p.pos.iter().map(|v| v.y).collect();
    let dm: Vec<f64> = p.radius.iter().map(|r| 2.0 * r).collect();
    crate::output::summary::deposit_shape(&crate::output::summary::Deposit {
        x_m: &x,
        y_m: &y,
        diameter_m: &dm,
        wall_x_m: 0.0,
        bin_width_m: 2.0 * d_m,
    })
    .map_or(f64::NAN, |s| (-s.slope).atan().to_degrees())
}

/// Solid fraction from the summed weight B of a cell (inverse of eq. 2.10, or B = eps).
fn eps_from_b(b: f64, fm: &crate::sim::FluidModel) -> f64 {
    match fm.coupling.b_weight {
        crate::coupling::BWeight::Epsilon => b,
        crate::coupling::BWeight::NobleTorczynski => {
            let t = fm.units.tau - 0.5;
            (b * (1.0 + t) / (t + b)).clamp(0.0, 1.0)
        }
    }
}

/// runout.png and pore_pressure.png of one run from its series.csv.
pub fn plots_for_run(folder: &RunFolder, name: &str) -> Result<()> {
    let s = crate::output::series::read_series(&folder.series())?;
    let Some(t) = s.column("time") else {
        return Ok(());
    };
    if let Some(r) = s.column("runout") {
        crate::output::plot::plot_runout(
            &folder.plots().join("runout.png"),
            &[crate::output::plot::Curve {
                label: name,
                x: &t,
                y: &r,
            }],
            &[],
        )?;
    }
    if let Some(col) = s.pore_pressure_columns().first() {
        if let Some(p) = s.column(col) {
            crate::output::plot::plot_pore_pressure(
                &folder.plots().join("pore_pressure.png"),
                &[crate::output::plot::Curve {
                    label: name,
                    x: &t,
                    y: &p,
                }],
                col,
            )?;
        }
    }
    Ok(())
}

/// The one-page collapse summary (summary.md).
pub fn write_summary(
    folder: &RunFolder,
    name: &str,
    state: &State,
    model: &Model,
    runout_length_m: f64,
) -> Result<()> {
    use crate::output::summary as sm;
    let s = crate::output::series::read_series(&folder.series())?;
    let (Some(t), Some(r)) = (s.column("time"), s.column("runout")) else {
        return Ok(());
    };
    let fx = s.column("front_x");
    let pp = s.pore_pressure_columns().first().and_then(|c| s.column(c));
    let (x, y, dm): (Vec<f64>, Vec<f64>, Vec<f64>) = match &state.dem {
        Some(d) => (
            d.particles.pos.iter().map(|v| v.x).collect(),
            d.particles.pos.iter().map(|v| v.y).collect(),
            d.particles.radius.iter().map(|r| 2.0 * r).collect(),
        ),
        None => (vec![], vec![], vec![]),
    };
    let bin = model.dem.as_ref().map_or(1e-3, |d| 2.0 * d.mean_diameter_m);
    let deposit = sm::Deposit {
        x_m: &x,
        y_m: &y,
        diameter_m: &dm,
        wall_x_m: 0.0,
        bin_width_m: bin,
    };
    let other_fronts: Vec<(String, Vec<f64>)> = ["front_p99_x", "front_gap_x", "max_x"]
        .iter()
        .filter_map(|c| s.column(c).map(|v| (c.to_string(), v)))
        .collect();
    let immobile = s.column("immobile_share");
    let face = s.column("face_angle");
    let summary = sm::summarize(
        &sm::CollapseSeries {
            time_s: &t,
            runout: &r,
            front_x_m: fx.as_deref(),
            pore_pressure_pa: pp.as_deref(),
            runout_length_m,
            other_fronts_m: &other_fronts,
            immobile_share: immobile.as_deref(),
            face_angle_deg: face.as_deref(),
        },
        Some(&deposit),
        0.4,
    );
    let paper = if name.contains("loose") {
        Some(sm::PaperReference::LOOSE)
    } else if name.contains("dense") {
        Some(sm::PaperReference::DENSE)
    } else {
        None
    };
    let md = sm::summary_markdown(name, &summary, paper.as_ref());
    crate::output::write_atomic(&folder.summary(), md.as_bytes())?;
    tracing::info!("{name}: summary written to {}", folder.summary().display());
    Ok(())
}

/// Comparison figures of several runs (the paper's Fig. 3): runout and pore pressure.
pub fn comparison(out_dir: &Path, runs: &[(String, RunFolder)]) -> Result<()> {
    let mut data = Vec::new();
    for (name, f) in runs {
        if let Ok(s) = crate::output::series::read_series(&f.series()) {
            let t = s.column("time");
            let r = s.column("runout");
            let p = s.pore_pressure_columns().first().and_then(|c| s.column(c));
            if let Some(t) = t {
                data.push((name.clone(), t, r, p));
            }
        }
    }
    std::fs::create_dir_all(out_dir).map_err(|e| crate::output::OutputError::Io {
        path: out_dir.to_path_buf(),
        source: e,
    })?;
    let curves: Vec<_> = data
        .iter()
        .filter_map(|(n, t, r, _)| {
            r.as_ref().map(|r| crate::output::plot::Curve {
                label: n,
                x: t,
                y: r,
            })
        })
        .collect();
    if curves.len() >= 2 {
        // Each paper line in the colour of the run it compares with, found by name.
        let find = |case: &str| curves.iter().position(|c| c.label.contains(case));
        let refs = crate::output::plot::paper_runout_lines(find("dense"), find("loose"));
        crate::output::plot::plot_runout(&out_dir.join("runout.png"), &curves, &refs)?;
    }
    let pcurves: Vec<_> = data
        .iter()
        .filter_map(|(n, t, _, p)| {
            p.as_ref().map(|p| crate::output::plot::Curve {
                label: n,
                x: t,
                y: p,
            })
        })
        .collect();
    if pcurves.len() >= 2 {
        crate::output::plot::plot_pore_pressure(
            &out_dir.join("pore_pressure.png"),
            &pcurves,
            "probe 0",
        )?;
    }
    Ok(())
}

/// The comparison figures of several runs in `runs_dir/compare/`; returns that folder.
pub fn comparison_plots(
    runs_dir: &Path,
    run_dirs: &[std::path::PathBuf],
) -> Result<std::path::PathBuf> {
    let runs: Vec<(String, RunFolder)> = run_dirs
        .iter()
        .map(|d| {
            let folder = RunFolder::at(d);
            (folder.name(), folder)
        })
        .collect();
    let out = runs_dir.join("compare");
    comparison(&out, &runs)?;
    Ok(out)
}
