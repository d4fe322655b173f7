//! The time step: coupled (covered-cell build, fluid step, hydrodynamic forces, DEM
//! sub-steps), fluid-only or dry.

use super::model::Model;
use super::state::{State, Unstable};

impl State {
    /// Advance `n` runner steps: coupled (IMB, fluid, DEM sub-steps), fluid-only or dry.
    pub fn advance(&mut self, model: &Model, n: u64) -> Result<(), Unstable> {
        match (&model.fluid, &model.dem) {
            (Some(fm), Some(dm)) => {
                for _ in 0..n {
                    self.apply_wall_removals(model);
                    self.refresh_covered_cells(model);
                    let (Some(fluid), Some(dem)) = (self.fluid.as_mut(), self.dem.as_mut()) else {
                        break;
                    };
                    let p = &mut dem.particles;
                    fluid.step(&fm.params, &mut self.psm);
                    self.coupling.forces(
                        &self.psm,
                        &fm.units,
                        &p.pos,
                        fm.grid.n,
                        fm.grid.periodic,
                        &mut p.force_ext,
                        &mut p.torque_ext,
                    );
                    dem.step(&dm.params, dm.substeps)?;
                    self.clock.step += 1;
                    if self.guard_due(model) {
                        self.guard_fluid(model)?;
                    }
                }
            }
            (Some(fm), None) => {
                for _ in 0..n {
                    let fluid = self
                        .fluid
                        .as_mut()
                        .expect("fluid model without fluid state");
                    fluid.step(&fm.params, &mut self.psm);
                    self.clock.step += 1;
                    if self.guard_due(model) {
                        self.guard_fluid(model)?;
                    }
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
