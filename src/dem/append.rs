//! Adding particles to a running DEM (poured deposition in waves), keeping every existing
//! contact spring.

use super::{Dem, Particles};
use nalgebra::Vector3;

impl Dem {
    /// Append `new` particles (ids must not collide with existing ones). Existing pair contacts
    /// and wall springs are kept; the new particles start with no contact history. The
    /// neighbour list is rebuilt on the next step.
    pub fn append_particles(&mut self, new: Particles) {
        let stride = self.contacts.wall_stride;
        let n_new = new.len();
        let p = &mut self.particles;
        p.id.extend(new.id);
        p.pos.extend(new.pos);
        p.vel.extend(new.vel);
        p.omega.extend(new.omega);
        p.orient.extend(new.orient);
        p.radius.extend(new.radius);
        p.mass.extend(new.mass);
        p.inertia.extend(new.inertia);
        p.material.extend(new.material);
        p.fixed.extend(new.fixed);
        p.force_ext.extend(new.force_ext);
        p.torque_ext.extend(new.torque_ext);
        p.force_contact.extend(new.force_contact);
        p.torque_contact.extend(new.torque_contact);
        self.contacts
            .wall_spring
            .extend(std::iter::repeat_n(Vector3::zeros(), n_new * stride));
        self.invalidate_neighbours();
    }
}
