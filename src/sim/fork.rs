//! Forking a parent's state into a new job.

use super::model::Model;
use super::state::{scene_walls, Clock, ObserverState, Stage, State, StateError};
use crate::lbm::Fluid;
use crate::scene::Scene;

impl State {
    /// Fork a parent's state into this job (docs/design.md, "Job files": a fork changes what it names): time restarts at 0,
    /// materials come from this job, named walls are replaced by this job's, a fluid at rest fills
    /// the tank around the particles when this job adds one.
    pub fn fork(parent: State, scene: &Scene, model: &Model) -> Result<Self, StateError> {
        let lineage_offset_s = parent.clock.lineage_time_s();
        let mut dem = parent.dem;
        if let (Some(d), Some(_)) = (dem.as_mut(), &model.dem) {
            if d.domain != model.domain {
                return Err(StateError::Scene(format!(
                    "the fork's domain {:?} differs from the parent's {:?}; a fork may not change the domain",
                    model.domain, d.domain
                )));
            }
            // This job's [[walls]] are the user walls: update those named alike, add new ones,
            // deactivate parent user walls this job does not name.
            let faces = ["x-", "x+", "y-", "y+", "z-", "z+"];
            let new_walls = scene_walls(scene);
            for w in d
                .walls
                .iter_mut()
                .filter(|w| !faces.contains(&w.name.as_str()))
            {
                if !new_walls.iter().any(|n| n.name == w.name) {
                    w.active = false;
                }
            }
            for nw in new_walls {
                match d.wall_index(&nw.name) {
                    Some(k) => d.walls[k] = nw,
                    None => d.add_wall(nw),
                }
            }
            d.invalidate_neighbours();
        } else if model.dem.is_some() {
            return Err(StateError::Scene(
                "the job has particles but its parent has none".into(),
            ));
        }
        let fluid = match (&model.fluid, parent.fluid) {
            (Some(fm), Some(pf)) => {
                if *pf.grid() != fm.grid || pf.precision() != fm.precision {
                    return Err(StateError::Scene(format!(
                        "the fork's lattice {:?} ({:?}) differs from the parent's {:?} ({:?}); a fork may not change the lattice",
                        fm.grid.n,
                        fm.precision,
                        pf.grid().n,
                        pf.precision()
                    )));
                }
                Some(pf)
            }
            (Some(fm), None) => Some(
                Fluid::new(fm.grid, fm.precision).map_err(|e| StateError::Scene(e.to_string()))?,
            ),
            (None, _) => None,
        };
        let clock = Clock {
            step: 0,
            dt_s: model.dt_s,
            lineage_offset_s,
        };
        let stage = if model.deposition.is_some() {
            Stage::Settle
        } else {
            Stage::Run
        };
        let mut s = Self::assemble(clock, stage, dem, fluid, ObserverState::default());
        s.reset_observers();
        s.apply_wall_removals(model);
        Ok(s)
    }
}
