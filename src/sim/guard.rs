//! The fluid guard of a run: a hard band that stops the run, and a softer limit whose
//! excursions are reported, so that a grain landing on a wall does not stop a sound run.
//!
//! A grain approaching a wall or another grain squeezes the fluid in the gap: the lubrication
//! pressure 3 mu U R / h^2 is, in lattice units, a density deviation of about 9 nu u R / h^2,
//! large when the gap h is one cell (`lbdem check` prints the estimate). Such a squeeze is
//! bounded: it rises while the gap closes and decays once the grains meet. A numerical blow-up
//! grows step after step without bound. The run therefore stops only when a density leaves the
//! hard band [0.5, 2] (or the job's `max_density_deviation` band, if wider), a speed exceeds the
//! Mach limit, or a value is not finite; the stability bench's guard uses that band and catches
//! every blow-up of its maps before a non-finite value (docs/stability.md). A density beyond
//! the job's `max_density_deviation` but inside the band is an excursion: logged (where, how
//! large, how long), and while it lasts the guard looks every [`EXCURSION_GUARD_EVERY`] steps
//! instead of every `guard_every`, as the stability bench does, so that a blow-up that starts
//! as an excursion is caught within the band.
//!
//! The excursion bookkeeping is derived (not checkpointed): it changes what is logged and how
//! often the guard looks, never a result.

use super::model::Model;
use super::state::{State, Unstable};
use crate::lbm::StabilityLimits;

/// Guard interval (steps) while an excursion lasts: the stability bench's.
pub const EXCURSION_GUARD_EVERY: u64 = 10;

/// Excursions logged one by one; later ones are counted.
const EXCURSIONS_LOGGED: u64 = 5;

/// An excursion of the density beyond the soft limit.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Excursion {
    /// Step of the first check that saw it.
    pub since_step: u64,
    /// Largest |rho - 1| the checks saw.
    pub peak: f64,
}

/// The guard's bookkeeping (derived scratch of a [`State`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GuardLog {
    /// The excursion under way, if any.
    pub current: Option<Excursion>,
    /// Excursions seen in this process.
    pub count: u64,
    /// Largest |rho - 1| of any excursion.
    pub peak: f64,
}

/// The hard band of a job: density in [0.5, 2] or the job's own band if wider, the job's speed.
pub fn hard_limits(soft: &StabilityLimits) -> StabilityLimits {
    let band = StabilityLimits::default();
    StabilityLimits {
        min_density: soft.min_density.min(band.min_density),
        max_density: soft.max_density.max(band.max_density),
        max_speed: soft.max_speed,
    }
}

impl State {
    /// The guard interval now: every `guard_every` steps, every [`EXCURSION_GUARD_EVERY`]
    /// during an excursion.
    pub(super) fn guard_due(&self, model: &Model) -> bool {
        let every = if self.guard.current.is_some() {
            EXCURSION_GUARD_EVERY
        } else {
            model.guard_every
        };
        self.clock.step.is_multiple_of(every)
    }

    /// Run the fluid guard: stop outside the hard band, log an excursion beyond the soft limit.
    pub(super) fn guard_fluid(&mut self, model: &Model) -> Result<(), Unstable> {
        let (Some(f), Some(fm)) = (&self.fluid, &model.fluid) else {
            return Ok(());
        };
        match f.check_stability(&fm.params, &fm.limits) {
            Ok(()) => {
                self.end_excursion();
                Ok(())
            }
            Err(soft) if soft.what == "density" => {
                // Anything outside the hard band anywhere stops the run.
                f.check_stability(&fm.params, &hard_limits(&fm.limits))?;
                self.note_excursion(model, &soft);
                Ok(())
            }
            Err(e) => Err(e.into()),
        }
    }

    /// The guard before an output (every population finite, the hard band, the speed limit,
    /// finite particles), with the excursion bookkeeping of [`State::guard_fluid`], and the
    /// fluid's total mass from the same pass (None without a fluid).
    pub fn guard_before_output(&mut self, model: &Model) -> Result<Option<f64>, Unstable> {
        let (Some(f), Some(fm)) = (&self.fluid, &model.fluid) else {
            self.check_particles()?;
            return Ok(None);
        };
        match f.check_stability_and_mass(&fm.params, &fm.limits) {
            Ok(mass) => {
                self.check_particles()?;
                self.end_excursion();
                Ok(Some(mass))
            }
            Err(soft) if soft.what == "density" => {
                let mass = self.check_sound_and_mass(model)?;
                self.note_excursion(model, &soft);
                Ok(mass)
            }
            Err(e) => Err(e.into()),
        }
    }

    /// Whether the next fluid step can observe the state it starts from in place of a read
    /// pass before a series row: a fluid without moving walls ([`crate::lbm::Fluid::can_observe`]).
    pub fn can_observe_in_step(&self, model: &Model) -> bool {
        model
            .fluid
            .as_ref()
            .is_some_and(|fm| self.fluid.is_some() && crate::lbm::Fluid::can_observe(&fm.params))
    }

    /// Have the next fluid step observe the state it starts from (this one): its mass and the
    /// guard's verdict then come from that step's own pass ([`State::take_observed_mass`]),
    /// not from a read pass of their own.
    pub fn observe_next_step(&mut self) {
        self.observe_next = true;
        self.survey = None;
    }

    /// Drop a request of [`State::observe_next_step`] that no step will serve.
    pub fn cancel_observation(&mut self) {
        self.observe_next = false;
        self.survey = None;
        self.observed_mass = None;
    }

    /// The fluid mass of the state a step observed ([`State::observe_next_step`]), once the
    /// guard passed it; `None` if no step observed one since the request.
    pub fn take_observed_mass(&mut self) -> Option<f64> {
        self.observe_next = false;
        self.observed_mass.take()
    }

    /// The guard before an output ([`State::guard_before_output`]) of the state at the current
    /// step, from what the fluid step that starts from it observed: the same verdicts and
    /// excursion bookkeeping; the mass is kept for [`State::take_observed_mass`]. Called by the
    /// step before its own periodic guard, so the two see the states in order.
    pub(super) fn decide_observed(&mut self, model: &Model) -> Result<(), Unstable> {
        let Some(s) = self.survey.take() else {
            return Ok(());
        };
        let step = self.clock.step;
        match s.soft {
            None => self.end_excursion_at(step),
            Some(soft) if soft.what == "density" => match s.hard {
                Some(hard) => return Err(hard.into()),
                None => self.note_excursion_at(model, &soft, step),
            },
            Some(e) => return Err(e.into()),
        }
        self.observed_mass = Some(s.mass);
        Ok(())
    }

    fn end_excursion(&mut self) {
        self.end_excursion_at(self.clock.step);
    }

    fn end_excursion_at(&mut self, step: u64) {
        if let Some(e) = self.guard.current.take() {
            if self.guard.count <= EXCURSIONS_LOGGED {
                tracing::info!(
                    "fluid: the density excursion of steps {}-{} is over (largest |rho - 1| {:.3})",
                    e.since_step,
                    step,
                    e.peak
                );
            }
        }
    }

    fn note_excursion(&mut self, model: &Model, soft: &crate::lbm::Instability) {
        self.note_excursion_at(model, soft, self.clock.step);
    }

    fn note_excursion_at(&mut self, model: &Model, soft: &crate::lbm::Instability, step: u64) {
        let Some(fm) = &model.fluid else { return };
        let dev = (soft.value - 1.0).abs();
        self.guard.peak = self.guard.peak.max(dev);
        if let Some(e) = self.guard.current.as_mut() {
            e.peak = e.peak.max(dev);
            return;
        }
        self.guard.count += 1;
        self.guard.current = Some(Excursion {
            since_step: step,
            peak: dev,
        });
        if self.guard.count <= EXCURSIONS_LOGGED {
            let hard = hard_limits(&fm.limits);
            tracing::warn!(
                "fluid: density {} in cell ({}, {}, {}) at step {step} is beyond max_density_deviation {:.3} but inside the hard band [{}, {}]: a bounded squeeze (a grain meeting a wall or a grain) continues, a blow-up is stopped at the band{}",
                soft.value,
                soft.cell[0],
                soft.cell[1],
                soft.cell[2],
                fm.limits.max_density - 1.0,
                hard.min_density,
                hard.max_density,
                if self.guard.count == EXCURSIONS_LOGGED {
                    "; further excursions are counted, not logged"
                } else {
                    ""
                }
            );
        }
    }

    /// Excursions of the density beyond the soft limit in this process.
    pub fn guard_log(&self) -> GuardLog {
        self.guard
    }
}
