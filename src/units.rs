//! Physical <-> lattice conversion, in one place.
//!
//! Job files are in SI (m, s, kg, Pa); the fluid works in lattice units (dx = dt = 1,
//! rho_0 = 1). This module derives dx, dt and tau from the job (docs/design.md, "Units") and
//! converts velocities, forces, torques, pressures and accelerations across the boundary.
//!
//! Lattice relations used: nu_lattice = c_s^2 (tau - 1/2) = (tau - 1/2) / 3 and
//! nu_lattice = nu_m2_s dt / dx^2 (Krüger et al., *The Lattice Boltzmann Method*, 2017, §3.3/§7.1).

use serde::{Deserialize, Serialize};

/// Speed of sound squared in lattice units for D3Q19 (c_s^2 = 1/3).
pub const CS2: f64 = 1.0 / 3.0;

/// Default lattice speed targeted by `max_velocity` (|u| <= 0.1 in lattice units is the usual
/// accuracy practice; docs/stability.md for what is stable).
pub const DEFAULT_LATTICE_SPEED: f64 = 0.1;

/// Conversion factors between SI and lattice units for one fluid.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FluidUnits {
    /// Lattice spacing (m).
    pub dx_m: f64,
    /// Fluid time step (s).
    pub dt_s: f64,
    /// Reference fluid density (kg/m^3), lattice density 1.
    pub rho_kg_m3: f64,
    /// Kinematic viscosity (m^2/s).
    pub nu_m2_s: f64,
    /// BGK relaxation time (lattice), tau = 1/2 + 3 nu dt / dx^2.
    pub tau: f64,
}

impl FluidUnits {
    /// Units from a given relaxation time: dt = (tau - 1/2) dx^2 / (3 nu).
    pub fn from_tau(dx_m: f64, rho_kg_m3: f64, dynamic_viscosity_pa_s: f64, tau: f64) -> Self {
        let nu_m2_s = dynamic_viscosity_pa_s / rho_kg_m3;
        let dt_s = (tau - 0.5) * CS2 * dx_m * dx_m / nu_m2_s;
        Self {
            dx_m,
            dt_s,
            rho_kg_m3,
            nu_m2_s,
            tau,
        }
    }

    /// Units from the largest expected velocity: dt = u_lattice dx / u_max, so that
    /// `max_velocity_m_s` maps to `lattice_speed` (docs/design.md, "Units"), then tau from nu.
    pub fn from_max_velocity(
        dx_m: f64,
        rho_kg_m3: f64,
        dynamic_viscosity_pa_s: f64,
        max_velocity_m_s: f64,
        lattice_speed: f64,
    ) -> Self {
        let nu_m2_s = dynamic_viscosity_pa_s / rho_kg_m3;
        let dt_s = lattice_speed * dx_m / max_velocity_m_s;
        let tau = 0.5 + nu_m2_s * dt_s / (CS2 * dx_m * dx_m);
        Self {
            dx_m,
            dt_s,
            rho_kg_m3,
            nu_m2_s,
            tau,
        }
    }

    /// Dynamic viscosity mu = rho nu (Pa s).
    pub fn dynamic_viscosity_pa_s(&self) -> f64 {
        self.rho_kg_m3 * self.nu_m2_s
    }
    /// Lattice kinematic viscosity, (tau - 1/2)/3.
    pub fn nu_lattice(&self) -> f64 {
        CS2 * (self.tau - 0.5)
    }
    /// m/s -> lattice velocity.
    pub fn velocity_to_lattice(&self, v_m_s: f64) -> f64 {
        v_m_s * self.dt_s / self.dx_m
    }
    /// Lattice velocity -> m/s.
    pub fn velocity_to_si(&self, u_lattice: f64) -> f64 {
        u_lattice * self.dx_m / self.dt_s
    }
    /// Force scale rho_f dx^4 / dt^2 (N per lattice force unit).
    pub fn force_scale_n(&self) -> f64 {
        self.rho_kg_m3 * self.dx_m.powi(4) / (self.dt_s * self.dt_s)
    }
    /// Torque scale rho_f dx^5 / dt^2 (N m per lattice torque unit).
    pub fn torque_scale_nm(&self) -> f64 {
        self.force_scale_n() * self.dx_m
    }
    /// Pressure scale rho_f dx^2 / dt^2 (Pa per lattice pressure unit).
    pub fn pressure_scale_pa(&self) -> f64 {
        self.rho_kg_m3 * self.dx_m * self.dx_m / (self.dt_s * self.dt_s)
    }
    /// The lattice fluid's bulk modulus K_f = rho_f c_s^2 (dx/dt)^2 (Pa): its artificial
    /// compressibility.
    pub fn bulk_modulus_pa(&self) -> f64 {
        CS2 * self.pressure_scale_pa()
    }
    /// Body-force density N/m^3 -> lattice force density (per unit lattice volume).
    pub fn force_density_to_lattice(&self, f_n_m3: f64) -> f64 {
        f_n_m3 * self.dt_s * self.dt_s / (self.rho_kg_m3 * self.dx_m)
    }
}

/// Shear modulus from Young's modulus and Poisson's ratio, G = E / (2 (1 + nu)).
pub fn shear_modulus_pa(youngs_modulus_pa: f64, poisson_ratio: f64) -> f64 {
    youngs_modulus_pa / (2.0 * (1.0 + poisson_ratio))
}

/// Rayleigh critical time step of a sphere, dt_R = pi R sqrt(rho / G) / (0.1631 nu + 0.8766)
/// (Li, Xu & Thornton 2005; docs/validation.md, "Rayleigh time").
pub fn rayleigh_time_s(
    radius_m: f64,
    density_kg_m3: f64,
    youngs_modulus_pa: f64,
    poisson_ratio: f64,
) -> f64 {
    let g = shear_modulus_pa(youngs_modulus_pa, poisson_ratio);
    std::f64::consts::PI * radius_m * (density_kg_m3 / g).sqrt() / (0.1631 * poisson_ratio + 0.8766)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_rayleigh_time() {
        // docs/validation.md, "Rayleigh time": d = 0.8 mm, rho = 2500, E = 1e9, nu = 0.24
        // -> dt_R = 3.42e-6 s.
        let t = rayleigh_time_s(0.4e-3, 2500.0, 1e9, 0.24);
        assert!((t - 3.42e-6).abs() < 0.01e-6, "{t}");
    }

    #[test]
    fn paper_fluid_units() {
        // 20 cells per 0.8 mm grain, 0.2 m/s max velocity at lattice speed 0.1.
        let u = FluidUnits::from_max_velocity(0.8e-3 / 20.0, 1000.0, 0.01, 0.2, 0.1);
        assert!((u.dt_s - 2e-5).abs() < 1e-12);
        assert!((u.tau - 0.875).abs() < 1e-12);
        let back = FluidUnits::from_tau(u.dx_m, 1000.0, 0.01, u.tau);
        assert!((back.dt_s - u.dt_s).abs() < 1e-15);
        assert!((u.velocity_to_si(u.velocity_to_lattice(0.123)) - 0.123).abs() < 1e-15);
    }
}
