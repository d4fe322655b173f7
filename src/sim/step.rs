//! The time step: coupled (covered-cell build, fluid step, hydrodynamic forces, DEM
//! sub-steps), fluid-only or dry.

use std::time::{Duration, Instant};

use super::model::Model;
use super::state::{State, Unstable};

/// Wall time spent in each part of the coupled step, summed over the steps advanced with
/// [`State::advance_timed`] (`lbdem bench coupled` prints it per step).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepPhases {
    /// The covered cells' build: solid fractions, B and u_s (`Coupling::build`).
    pub build: Duration,
    /// The fluid step, covered cells included.
    pub fluid: Duration,
    /// The hydrodynamic forces and torques (eqs. 2.12-2.13).
    pub forces: Duration,
    /// The DEM sub-steps.
    pub dem: Duration,
    /// Wall removals, the stability guard and the step's own bookkeeping.
    pub other: Duration,
}

impl StepPhases {
    /// The sum of the phases.
    pub fn total(&self) -> Duration {
        self.build + self.fluid + self.forces + self.dem + self.other
    }
}

/// Where the coupled step reports the end of a phase: nothing in a run ([`NoClock`]), the
/// time since the previous mark in a bench ([`PhaseClock`]).
trait Marks {
    fn mark(&mut self, phase: fn(&mut StepPhases) -> &mut Duration);
}

struct NoClock;

impl Marks for NoClock {
    #[inline(always)]
    fn mark(&mut self, _: fn(&mut StepPhases) -> &mut Duration) {}
}

struct PhaseClock<'a> {
    last: Instant,
    phases: &'a mut StepPhases,
}

impl Marks for PhaseClock<'_> {
    fn mark(&mut self, phase: fn(&mut StepPhases) -> &mut Duration) {
        let now = Instant::now();
        *phase(self.phases) += now - self.last;
        self.last = now;
    }
}

/// One fluid step; an observing one ([`crate::lbm::Fluid::step_observed`], the job's limits and
/// the hard band) where `observe` asks for it, which it clears, leaving what it saw in `survey`.
fn fluid_step(
    fluid: &mut crate::lbm::Fluid,
    fm: &super::FluidModel,
    psm: &mut crate::lbm::PartialSolid,
    observe: &mut bool,
    survey: &mut Option<crate::lbm::StepSurvey>,
) {
    if std::mem::take(observe) {
        let hard = super::guard::hard_limits(&fm.limits);
        *survey = Some(fluid.step_observed(&fm.params, psm, &fm.limits, &hard));
    } else {
        fluid.step(&fm.params, psm);
    }
}

impl State {
    /// Advance `n` runner steps: coupled (IMB, fluid, DEM sub-steps), fluid-only or dry.
    pub fn advance(&mut self, model: &Model, n: u64) -> Result<(), Unstable> {
        self.advance_marked(model, n, &mut NoClock)
    }

    /// [`State::advance`], adding the wall time of each phase of the coupled step to `phases`
    /// (a fluid-only step counts as `fluid`, a dry one as `dem`). The same results, bitwise.
    pub fn advance_timed(
        &mut self,
        model: &Model,
        n: u64,
        phases: &mut StepPhases,
    ) -> Result<(), Unstable> {
        let mut clock = PhaseClock {
            last: Instant::now(),
            phases,
        };
        self.advance_marked(model, n, &mut clock)
    }

    fn advance_marked(
        &mut self,
        model: &Model,
        n: u64,
        clock: &mut impl Marks,
    ) -> Result<(), Unstable> {
        match (&model.fluid, &model.dem) {
            (Some(fm), Some(dm)) => {
                for _ in 0..n {
                    self.apply_wall_removals(model);
                    clock.mark(|p| &mut p.other);
                    self.refresh_covered_cells(model);
                    clock.mark(|p| &mut p.build);
                    let (Some(fluid), Some(dem)) = (self.fluid.as_mut(), self.dem.as_mut()) else {
                        break;
                    };
                    let p = &mut dem.particles;
                    fluid_step(
                        fluid,
                        fm,
                        &mut self.psm,
                        &mut self.observe_next,
                        &mut self.survey,
                    );
                    clock.mark(|p| &mut p.fluid);
                    self.coupling.forces(
                        &self.psm,
                        &fm.units,
                        &p.pos,
                        fm.grid.n,
                        fm.grid.periodic,
                        &mut p.force_ext,
                        &mut p.torque_ext,
                    );
                    clock.mark(|p| &mut p.forces);
                    let dem_step = dem.step(&dm.params, dm.substeps);
                    clock.mark(|p| &mut p.dem);
                    // What the fluid step observed of the state before it is that state's
                    // verdict: decided first, and before this step's own guard below.
                    self.decide_observed(model)?;
                    dem_step?;
                    self.clock.step += 1;
                    if self.guard_due(model) {
                        self.guard_fluid(model)?;
                    }
                    clock.mark(|p| &mut p.other);
                }
            }
            (Some(fm), None) => {
                for _ in 0..n {
                    let fluid = self
                        .fluid
                        .as_mut()
                        .expect("fluid model without fluid state");
                    fluid_step(
                        fluid,
                        fm,
                        &mut self.psm,
                        &mut self.observe_next,
                        &mut self.survey,
                    );
                    clock.mark(|p| &mut p.fluid);
                    self.decide_observed(model)?;
                    self.clock.step += 1;
                    if self.guard_due(model) {
                        self.guard_fluid(model)?;
                    }
                    clock.mark(|p| &mut p.other);
                }
            }
            (None, Some(dm)) => {
                let mut left = n;
                while left > 0 {
                    self.apply_wall_removals(model);
                    let until = self
                        .next_wall_removal(model)
                        .map_or(left, |s| (s - self.clock.step).min(left));
                    let dem = self.dem.as_mut().expect("DEM model without particles");
                    dem.step(&dm.params, until as usize)?;
                    clock.mark(|p| &mut p.dem);
                    self.clock.step += until;
                    left -= until;
                }
            }
            (None, None) => {}
        }
        Ok(())
    }

    /// Build the covered-cell set from the particles as they are now: the first part of a
    /// coupled step. The set is derived, not state; a run also builds it before its first row,
    /// so that the probes of a row before any step tell fluid nodes from covered ones.
    pub fn refresh_covered_cells(&mut self, model: &Model) {
        let (Some(fm), Some(dem)) = (&model.fluid, self.dem.as_ref()) else {
            return;
        };
        let p = &dem.particles;
        self.coupling.build(
            fm.grid.n,
            fm.grid.periodic,
            &fm.units,
            &fm.coupling,
            &p.pos,
            &p.vel,
            &p.omega,
            &p.radius,
            &mut self.psm,
        );
    }
}
