//! The checkpoint encoding of a [`State`]: one section per state component, the fluid's
//! distributions as raw arrays, and the state hash over the same data in the same order.

use crate::checkpoint::{Checkpoint, CheckpointError, Setting, StateHasher, WriteStats};
use crate::dem::Dem;
use crate::lbm::{Fluid, Grid};
use crate::sim::{Clock, Lineage, Model, ObserverState, PendingInsert, Stage, State, StateError};
use serde::{Deserialize, Serialize};

/// Fluid state metadata stored next to the raw distributions in a checkpoint.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct FluidMeta {
    grid: Grid,
    precision: crate::lbm::Precision,
    steps_done: u64,
    obstacles: Option<Vec<bool>>,
}

/// Checkpoint section names (one per state component).
mod section {
    pub const CLOCK: &str = "clock";
    pub const STAGE: &str = "stage";
    pub const OBSERVERS: &str = "observers";
    pub const LINEAGE: &str = "lineage";
    pub const DEPOSITION: &str = "deposition";
    pub const DEM: &str = "dem";
    pub const FLUID_META: &str = "fluid_meta";
    pub const FLUID_F32: &str = "fluid_f32";
    pub const FLUID_F64: &str = "fluid_f64";
    /// The distributions of a 16-bit fluid (binary16 bits as stored).
    pub const FLUID_F16: &str = "fluid_f16";
}

/// Bincode encodes these plain-data types into a vector without error (no maps with
/// non-string keys, no custom serializers); a failure would be a defect, never a skipped piece.
const ENCODES: &str = "the state's plain data encodes with bincode";

impl State {
    /// Hash of all evolving state in a fixed order (xxh3-64): clock, stage, observers, DEM
    /// (particles, contacts with springs, walls), fluid metadata and every distribution.
    pub fn state_hash(&self) -> u64 {
        let mut h = StateHasher::new();
        h.serde(&self.clock).expect(ENCODES);
        h.serde(&self.stage).expect(ENCODES);
        h.serde(&self.observers).expect(ENCODES);
        h.serde(&(&self.pending, self.settle_from_step))
            .expect(ENCODES);
        if let Some(d) = &self.dem {
            h.serde(d).expect(ENCODES);
        }
        if let Some(f) = &self.fluid {
            h.serde(&fluid_meta(f)).expect(ENCODES);
            match f.raw() {
                crate::lbm::RawDistributions::F32(d) => h.f32_parts(&d.parts()),
                crate::lbm::RawDistributions::F64(d) => h.f64_parts(&d.parts()),
                crate::lbm::RawDistributions::F16(d) => h.f16_parts(&d.parts()),
            }
        }
        h.finish()
    }

    /// Write the whole state as a checkpoint (atomically), compressed with `setting`.
    pub fn write_checkpoint(
        &self,
        path: &std::path::Path,
        job_name: &str,
        job_text: &str,
        setting: Setting,
    ) -> Result<WriteStats, CheckpointError> {
        use crate::checkpoint::{CheckpointWriter, Header, WriteOptions};
        let mut header = Header::new(job_name, self.clock.step, self.clock.time_s());
        header.lineage_time_s = self.clock.lineage_time_s();
        header.lineage = self.lineage.clone();
        header.job_text = job_text.to_string();
        header.state_hash = self.state_hash();
        if let Some(f) = &self.fluid {
            header.extra.push((
                "grid".into(),
                format!("{} x {} x {}", f.grid().n[0], f.grid().n[1], f.grid().n[2]),
            ));
            header.extra.push((
                "precision".into(),
                format!("{:?}", f.precision()).to_lowercase(),
            ));
        }
        if let Some(d) = &self.dem {
            header
                .extra
                .push(("particles".into(), d.particles.len().to_string()));
            header
                .extra
                .push(("contacts".into(), d.contacts.pairs.len().to_string()));
        }
        header
            .extra
            .push(("stage".into(), format!("{:?}", self.stage)));
        let opts = WriteOptions::of(setting);
        header.extra.push((
            "compression".into(),
            format!("{} (zstd level {})", setting.name(), opts.zstd_level),
        ));
        let mut w = CheckpointWriter::new(header);
        w.add_serde(section::CLOCK, &self.clock)?;
        w.add_serde(section::STAGE, &self.stage)?;
        w.add_serde(section::OBSERVERS, &self.observers)?;
        w.add_serde(section::LINEAGE, &self.lineage)?;
        w.add_serde(section::DEPOSITION, &(&self.pending, self.settle_from_step))?;
        if let Some(d) = &self.dem {
            w.add_serde(section::DEM, d)?;
        }
        if let Some(f) = &self.fluid {
            w.add_serde(section::FLUID_META, &fluid_meta(f))?;
            // The 19 direction arrays are fields on the lattice: the lattice filter predicts
            // each value from its neighbours in the same direction.
            let n = f.grid().n;
            match f.raw() {
                crate::lbm::RawDistributions::F32(d) => {
                    w.add_f32_lattice(section::FLUID_F32, n, d.parts().to_vec())
                }
                crate::lbm::RawDistributions::F64(d) => {
                    w.add_f64_lattice(section::FLUID_F64, n, d.parts().to_vec())
                }
                crate::lbm::RawDistributions::F16(d) => {
                    w.add_f16_lattice(section::FLUID_F16, n, d.parts().to_vec())
                }
            }
        }
        w.write_atomic(path, &opts)
    }

    /// Restore a state from a verified checkpoint, for any job (used for fork parents and
    /// `inspect`).
    pub fn from_checkpoint_any(ck: &Checkpoint) -> Result<Self, StateError> {
        let err = |e: CheckpointError| StateError::Checkpoint(e.to_string());
        let clock: Clock = ck.read_serde(section::CLOCK).map_err(err)?;
        let stage: Stage = ck.read_serde(section::STAGE).map_err(err)?;
        let observers: ObserverState = ck.read_serde(section::OBSERVERS).map_err(err)?;
        let lineage: Option<Lineage> = ck.read_serde(section::LINEAGE).map_err(err)?;
        let dem: Option<Dem> = match ck.section(section::DEM) {
            Some(_) => Some(ck.read_serde(section::DEM).map_err(err)?),
            None => None,
        };
        let fluid = match ck.section(section::FLUID_META) {
            Some(_) => {
                let meta: FluidMeta = ck.read_serde(section::FLUID_META).map_err(err)?;
                let raw = match meta.precision {
                    crate::lbm::Precision::F32 => {
                        crate::lbm::RawOwned::F32(ck.read_f32(section::FLUID_F32).map_err(err)?)
                    }
                    crate::lbm::Precision::F64 => {
                        crate::lbm::RawOwned::F64(ck.read_f64(section::FLUID_F64).map_err(err)?)
                    }
                    crate::lbm::Precision::F16 => {
                        crate::lbm::RawOwned::F16(ck.read_f16(section::FLUID_F16).map_err(err)?)
                    }
                };
                Some(
                    Fluid::from_raw(
                        meta.grid,
                        meta.precision,
                        meta.steps_done,
                        meta.obstacles,
                        raw,
                    )
                    .map_err(|e| StateError::Checkpoint(e.to_string()))?,
                )
            }
            None => None,
        };
        let (pending, settle_from_step): (Option<PendingInsert>, u64) =
            ck.read_serde(section::DEPOSITION).map_err(err)?;
        let mut s = Self::assemble(clock, stage, dem, fluid, observers);
        s.lineage = lineage;
        s.pending = pending;
        s.settle_from_step = settle_from_step;
        Ok(s)
    }

    /// Restore a state for this job's model, checking that it fits (same lattice, same step).
    pub fn from_checkpoint(ck: &Checkpoint, model: &Model) -> Result<Self, StateError> {
        let mut s = Self::from_checkpoint_any(ck)?;
        if (s.clock.dt_s - model.dt_s).abs() > 1e-12 * model.dt_s {
            return Err(StateError::Checkpoint(format!(
                "the checkpoint's step is {} s but the job's is {} s; the job changed since it was written (use --fresh or a new name)",
                s.clock.dt_s, model.dt_s
            )));
        }
        s.clock.dt_s = model.dt_s;
        match (&s.fluid, &model.fluid) {
            (Some(f), Some(fm)) if *f.grid() == fm.grid && f.precision() == fm.precision => {}
            (None, None) => {}
            _ => {
                return Err(StateError::Checkpoint(
                    "the checkpoint's fluid does not match the job's".into(),
                ))
            }
        }
        if s.dem.is_some() != model.dem.is_some() {
            return Err(StateError::Checkpoint(
                "the checkpoint's particles do not match the job's".into(),
            ));
        }
        Ok(s)
    }
}

/// How long this state's checkpoint takes to write here, measured on a sample of it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WriteEstimate {
    /// Raw bytes of the sample written.
    pub sample_bytes: u64,
    /// Its wall time, fsyncs included (s).
    pub sample_s: f64,
    /// Raw bytes of the whole checkpoint.
    pub state_bytes: u64,
}

impl WriteEstimate {
    /// Raw bytes per second of the sample.
    pub fn bytes_per_s(&self) -> f64 {
        self.sample_bytes as f64 / self.sample_s.max(1e-9)
    }

    /// The whole checkpoint's estimated write time (s).
    pub fn seconds(&self) -> f64 {
        self.state_bytes as f64 / self.bytes_per_s()
    }
}

/// Raw bytes of the sample [`State::estimate_checkpoint_write`] writes (at most, about).
pub const ESTIMATE_SAMPLE_BYTES: u64 = 64 << 20;

impl State {
    /// Writes a sample of this state's checkpoint (up to [`ESTIMATE_SAMPLE_BYTES`] of its
    /// distributions, whole xy planes, or its particles in a dry job) into `dir` with `setting`,
    /// times it, removes it, and scales to the whole checkpoint. The sample goes through the
    /// same filters, compression, fsyncs and rename as a checkpoint, on the same file system.
    pub fn estimate_checkpoint_write(
        &self,
        dir: &std::path::Path,
        setting: Setting,
    ) -> Result<WriteEstimate, CheckpointError> {
        use crate::checkpoint::{CheckpointWriter, Header, WriteOptions};
        let dem_bytes = match &self.dem {
            Some(d) => bincode::serde::encode_to_vec(d, bincode::config::standard())
                .map(|v| v.len() as u64)
                .unwrap_or(0),
            None => 0,
        };
        let mut w = CheckpointWriter::new(Header::new("write-estimate", 0, 0.0));
        let mut state_bytes = dem_bytes;
        match &self.fluid {
            Some(f) => {
                let n = f.grid().n;
                match f.raw() {
                    crate::lbm::RawDistributions::F32(d) => {
                        state_bytes += 4 * d.len() as u64;
                        let (n, fields) = sample_fields(n, 4, &d.parts());
                        w.add_f32_lattice("sample", n, fields);
                    }
                    crate::lbm::RawDistributions::F64(d) => {
                        state_bytes += 8 * d.len() as u64;
                        let (n, fields) = sample_fields(n, 8, &d.parts());
                        w.add_f64_lattice("sample", n, fields);
                    }
                    crate::lbm::RawDistributions::F16(d) => {
                        state_bytes += 2 * d.len() as u64;
                        let (n, fields) = sample_fields(n, 2, &d.parts());
                        w.add_f16_lattice("sample", n, fields);
                    }
                }
            }
            None => {
                if let Some(d) = &self.dem {
                    w.add_serde("sample", d)?;
                }
            }
        }
        let path = dir.join(".write-estimate.lbdem");
        let stats = w.write_atomic(&path, &WriteOptions::of(setting));
        let _ = std::fs::remove_file(&path);
        let stats = stats?;
        Ok(WriteEstimate {
            sample_bytes: stats.raw_bytes.max(1),
            sample_s: stats.seconds,
            state_bytes,
        })
    }
}

/// The leading fields (and, when one field is larger than the sample, its leading xy planes)
/// that make up about [`ESTIMATE_SAMPLE_BYTES`].
fn sample_fields<'a, T>(
    n: [usize; 3],
    width: usize,
    parts: &[&'a [T]],
) -> ([usize; 3], Vec<&'a [T]>) {
    let plane = n[0] * n[1];
    let field = (plane * n[2] * width) as u64;
    let budget = ESTIMATE_SAMPLE_BYTES;
    if field <= budget {
        let k = ((budget / field.max(1)) as usize).clamp(1, parts.len());
        (n, parts[..k].to_vec())
    } else {
        let planes = ((budget / (plane * width).max(1) as u64) as usize).clamp(1, n[2]);
        ([n[0], n[1], planes], vec![&parts[0][..planes * plane]])
    }
}

fn fluid_meta(f: &Fluid) -> FluidMeta {
    FluidMeta {
        grid: *f.grid(),
        precision: f.precision(),
        steps_done: f.steps_done(),
        obstacles: f.obstacles().map(|o| o.to_vec()),
    }
}
