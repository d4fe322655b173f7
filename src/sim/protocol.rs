//! The deposition protocol: a column poured in waves into the free space above the grains
//! already there, settled, trimmed and settled again.

use super::model::{ceil_steps, InsertionModel, Model};
use super::state::{Stage, State, StateError};
use crate::dem::{Particles, Wall};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Grains still to be poured in a deposition (random sequential insertion stalls near a solid
/// fraction of 0.38, so a column denser than that is poured in waves, each into the free space
/// above the grains already there, as LIGGGHTS' `fix pour` does).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PendingInsert {
    /// Grains not yet inserted.
    pub remaining: usize,
    /// Waves inserted so far.
    pub waves: u32,
    /// The next wave is not inserted before this step (the previous one must have fallen).
    pub next_wave_step: u64,
    /// Id of the next grain.
    pub next_id: u64,
}

/// Solid fraction a wave fills its region to: below the random-sequential-addition stall (0.38)
/// so that insertion always succeeds quickly.
pub const WAVE_SOLID_FRACTION: f64 = 0.30;

/// Insert one wave of at most `count` grains into the insertion region above `floor_y_m`,
/// filled to [`WAVE_SOLID_FRACTION`]. Returns the grains and how many are left for later waves.
pub(super) fn insert_wave(
    im: &InsertionModel,
    floor_y_m: f64,
    count: usize,
    wave: u32,
    first_id: u64,
    model: &Model,
    walls: &[Wall],
) -> Result<(Particles, usize), StateError> {
    let mut min = im.min_m;
    min[1] = floor_y_m.max(im.min_m[1]);
    let mut max = im.max_m;
    max[1] = im.wave_top_m(floor_y_m);
    let vol: f64 = (0..3).map(|a| (max[a] - min[a]).max(0.0)).product();
    let cap = (WAVE_SOLID_FRACTION * vol / im.mean_volume_m3).floor() as usize;
    let n = count.min(cap);
    if n == 0 || max[1] - min[1] < 1.5 * im.d_max_m {
        return Ok((Particles::default(), count));
    }
    let spec = crate::scene::insert::InsertSpec {
        count: n,
        diameter: im.diameter,
        region_min_m: Vector3::from(min),
        region_max_m: Vector3::from(max),
        density_kg_m3: im.density_kg_m3,
        material: 0,
        seed: im.seed.wrapping_add(wave as u64),
        first_id,
        max_attempts_per_grain: 10_000,
    };
    let p = crate::scene::insert::insert_random(&spec, &model.domain, walls)
        .map_err(|e| StateError::Scene(e.to_string()))?;
    Ok((p, count - n))
}

/// Time for a wave to fall through the region above `floor_y_m` under gravity, sqrt(2 h / g).
pub(super) fn wave_fall_time_s(im: &InsertionModel, floor_y_m: f64, model: &Model) -> f64 {
    let g = model
        .dem
        .as_ref()
        .map_or(9.81, |d| d.params.gravity_m_s2.norm())
        .max(1e-9);
    let h = (im.wave_top_m(floor_y_m) - floor_y_m.max(im.min_m[1])).max(0.0);
    (2.0 * h / g).sqrt()
}

impl State {
    /// Deposition stages: after the first settling trim the grains above `trim_above`, then
    /// settle again; a plain run is done at its end step.
    pub fn apply_stage_transitions(&mut self, model: &Model, check_every: u64) {
        self.stage_changed = false;
        let step = self.clock.step;
        match (self.stage, &model.deposition) {
            (Stage::Run, _) => {
                if step >= model.end_step {
                    self.stage = Stage::Done;
                }
            }
            (Stage::Settle, Some(_)) if self.pending.is_some() => {
                let pend = self.pending.clone().expect("checked");
                if step >= pend.next_wave_step && step.is_multiple_of(check_every) {
                    if let (Some(im), Some(d)) = (&model.insertion, self.dem.as_mut()) {
                        // Pour the next wave into the free space above the grains already there.
                        let top = d
                            .particles
                            .pos
                            .iter()
                            .zip(&d.particles.radius)
                            .map(|(p, r)| p.y + r)
                            .fold(im.min_m[1], f64::max);
                        let floor = top + 0.5 * im.d_max_m;
                        let walls = d.walls.clone();
                        match insert_wave(
                            im,
                            floor,
                            pend.remaining,
                            pend.waves,
                            pend.next_id,
                            model,
                            &walls,
                        ) {
                            Ok((_, left)) if left == pend.remaining => {
                                // Nothing fitted above the grains already there: the region is
                                // full. Stop pouring and say so (never a silently short column).
                                tracing::warn!(
                                    "deposition: no room left in the insertion region above y = {:.2} mm: {left} grains not poured",
                                    floor * 1e3
                                );
                                self.pending = None;
                                self.settle_from_step = step;
                            }
                            Ok((wave, left)) => {
                                let n = wave.len();
                                if n > 0 {
                                    d.append_particles(wave);
                                }
                                tracing::info!(
                                    "deposition: wave {} poured {n} grains above y = {:.2} mm at t = {:.4} s; {left} to go",
                                    pend.waves + 1,
                                    floor * 1e3,
                                    self.clock.time_s()
                                );
                                let next_wave_step = step
                                    + ceil_steps(wave_fall_time_s(im, floor, model), model.dt_s)
                                        .max(check_every);
                                self.pending = (left > 0).then_some(PendingInsert {
                                    remaining: left,
                                    waves: pend.waves + 1,
                                    next_wave_step,
                                    next_id: pend.next_id + n as u64,
                                });
                                if left == 0 {
                                    // Settling is judged from here on.
                                    self.settle_from_step = step;
                                }
                                self.reset_observers();
                            }
                            Err(e) => {
                                tracing::warn!("deposition: pouring stopped: {e}");
                                self.pending = None;
                            }
                        }
                    }
                }
                if step >= model.end_step {
                    tracing::warn!(
                        "deposition: end time reached with {} grains not poured",
                        pend.remaining
                    );
                    self.pending = None;
                }
            }
            (Stage::Settle, Some(dep)) => {
                let settled = step
                    >= dep
                        .min_settle_steps
                        .max(self.settle_from_step + dep.min_settle_steps)
                    && step.is_multiple_of(check_every)
                    && self.kinetic_energy_j() < dep.settle_kinetic_energy_j
                    && self.pressure_settled(model, dep);
                if settled || step >= model.end_step {
                    let mut removed = 0;
                    if let (Some(h), Some(d)) = (dep.trim_above_m, self.dem.as_mut()) {
                        let before = d.particles.len();
                        let ys: Vec<f64> = d.particles.pos.iter().map(|p| p.y).collect();
                        d.remove_particles(|k| ys[k] <= h);
                        removed = before - d.particles.len();
                        self.reset_observers();
                    }
                    let trimmed = if dep.trim_above_m.is_some() {
                        format!("; trimmed {removed} grains above the trim height")
                    } else {
                        String::new()
                    };
                    tracing::info!(
                        "settling: {} at t = {:.4} s (KE = {:.3e} J){trimmed}",
                        if settled {
                            "settled"
                        } else {
                            "end time reached"
                        },
                        self.clock.time_s(),
                        self.kinetic_energy_j()
                    );
                    self.stage = Stage::FinalSettle {
                        trimmed_at_step: step,
                    };
                    self.stage_changed = true;
                }
            }
            (Stage::FinalSettle { trimmed_at_step }, Some(dep)) => {
                let since = step - trimmed_at_step;
                let min = (dep.min_settle_steps / 4).max(1);
                let settled = since >= min
                    && step.is_multiple_of(check_every)
                    && self.kinetic_energy_j() < dep.settle_kinetic_energy_j
                    && self.pressure_settled(model, dep);
                if settled || since >= dep.final_settle_steps {
                    tracing::info!(
                        "settling: final settling done at t = {:.4} s (KE = {:.3e} J)",
                        self.clock.time_s(),
                        self.kinetic_energy_j()
                    );
                    self.stage = Stage::Done;
                    self.stage_changed = true;
                }
            }
            (Stage::Settle | Stage::FinalSettle { .. }, None) => self.stage = Stage::Run,
            (Stage::Done, _) => {}
        }
    }

    /// Whether every probe that reads fluid nodes shows an excess pore pressure below the
    /// settle threshold in magnitude (true without a threshold).
    fn pressure_settled(&self, model: &Model, dep: &super::model::DepositionModel) -> bool {
        let Some(limit) = dep.settle_pore_pressure_pa else {
            return true;
        };
        let mut p = Vec::new();
        self.probe_pressures(model, &mut p);
        p.iter().all(|&(pa, _)| pa.is_nan() || pa.abs() < limit)
    }

    /// The step at which the current stage must be looked at at the latest.
    pub fn stage_end_step(&self, model: &Model) -> u64 {
        match (self.stage, &model.deposition) {
            (Stage::FinalSettle { trimmed_at_step }, Some(dep)) => {
                trimmed_at_step + dep.final_settle_steps
            }
            _ => model.end_step,
        }
    }
}
