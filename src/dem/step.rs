//! One DEM step in three passes: pair forces once per listed pair (A), wall forces once per
//! (particle, wall) candidate (W), then per particle the gather of its forces and the
//! symplectic Euler update (B); with lubrication, pass L between W and B sums each particle's
//! lubrication force (module [`super::lubrication`]). Every pass writes only its own outputs, and every reduction is
//! in a fixed order, so any thread count gives the same bits.

use nalgebra::{UnitQuaternion, Vector3};
use rayon::prelude::*;

use super::at;
use super::contact::{hertz_mindlin, ContactInput, PairCoeffs};
use super::kernel::{contact_pairs, touching_pairs, PairCtx};
use super::lubrication::Lubrication;
use super::neighbour::{NeighbourList, PairOut, WallOut, PARTICLE_CHUNK};
use super::{Dem, DemError, DemParams, Particles, Wall, Wrap};
use crate::simd::SyncPtr;

/// (Particle, wall) candidates per rayon task.
const WALL_CHUNK: usize = 1024;

impl Dem {
    /// One step of every particle (the neighbour list is current).
    pub(super) fn one_step(&mut self, params: &DemParams) -> Result<(), DemError> {
        let step = self.step_count;
        let size = self.domain.size_m;
        let periodic = self.domain.periodic;
        let wrap = Wrap::new(size, periodic);
        let l = self.nlist.as_mut().expect("list exists");
        pair_pass(&self.particles, l, &self.coeffs, params, wrap, step)?;
        wall_pass(
            &self.particles,
            l,
            &self.walls,
            &self.coeffs,
            self.contacts.wall_stride,
            params,
            step,
        )?;
        if let Some(lub) = &params.lubrication {
            lubrication_pass(
                &self.particles,
                l,
                &self.walls,
                lub,
                params.dt_s,
                wrap,
                &mut self.lub_force,
            );
        }
        let p = &mut self.particles;
        let (max_disp2, bad) = integrate_pass(
            p,
            l,
            &self.buoyancy,
            &self.lub_force,
            params,
            wrap,
            size,
            periodic,
        );
        self.step_count += 1;
        if bad != usize::MAX {
            return Err(DemError::NonFinite {
                step,
                id: p.id[bad],
            });
        }
        self.max_disp2 = max_disp2;
        Ok(())
    }
}

/// Pass A: pair forces, once per pair, in two sweeps per chunk (module [`super::kernel`]).
fn pair_pass(
    p: &Particles,
    l: &mut NeighbourList,
    coeffs: &[PairCoeffs],
    params: &DemParams,
    wrap: Wrap,
    step: u64,
) -> Result<(), DemError> {
    let dt = params.dt_s;
    let nm = params.materials.len();
    let limit = params.max_overlap_fraction;
    // Pass A: pair forces, once per pair, in two sweeps per chunk: a branch-free distance
    // test that compacts the touching pairs' indices (and clears the record of a pair that
    // stopped touching), then the contact law over the touching pairs only, so that the
    // unpredictable touching/not branch is not taken per listed pair.
    let (pos, vel, omega, radius, material) = (&p.pos, &p.vel, &p.omega, &p.radius, &p.material);
    let (pi_all, pj_all, stat_all, cut2_all) = (&l.pi[..], &l.pj[..], &l.stat[..], &l.cut2[..]);
    let cps = &l.chunk_pair_start[..];
    let n_pairs = pi_all.len();
    assert!(
        l.spring.len() == n_pairs
            && l.active.len() == n_pairs
            && l.out.len() == n_pairs
            && l.touching.len() == n_pairs
            && cps.len() == l.touch_count.len() + 1
            && cps.last().is_some_and(|&e| e as usize == n_pairs)
    );
    let (spring_p, active_p, out_p, touching_p) = (
        SyncPtr::new(&mut l.spring),
        SyncPtr::new(&mut l.active),
        SyncPtr::new(&mut l.out),
        SyncPtr::new(&mut l.touching),
    );
    // One task per particle chunk: the pairs whose i lies in it.
    let worst = l
        .touch_count
        .par_iter_mut()
        .enumerate()
        .map(|(c, count)| {
            let (a, b) = (cps[c] as usize, cps[c + 1] as usize);
            // SAFETY: the chunk ranges a..b are ascending, disjoint and within
            // n_pairs (asserted above), one per task.
            let (spring, active, out, touching) = unsafe {
                (
                    spring_p.slice(a, b),
                    active_p.slice(a, b),
                    out_p.slice(a, b),
                    touching_p.slice(a, b),
                )
            };
            let (pi, pj, stat, cut2) = (
                &pi_all[a..b],
                &pj_all[a..b],
                &stat_all[a..b],
                &cut2_all[a..b],
            );
            let m = touching_pairs(pi, pj, cut2, pos, wrap, active, spring, out, touching);
            *count = m as u32;
            let ctx = PairCtx {
                pi,
                pj,
                stat,
                pos,
                vel,
                omega,
                radius,
                material,
                coeffs,
                nm,
                wrap,
                dt,
                limit,
            };
            let worst = contact_pairs(&ctx, &touching[..m], spring, out);
            worst.map(|(frac, k, delta)| (frac, a + k, delta))
        })
        .reduce(|| None, pick_worst);
    if let Some((frac, k, delta)) = worst {
        return Err(DemError::Overlap {
            step,
            id_a: p.id[l.pi[k] as usize],
            id_b: p.id[l.pj[k] as usize],
            overlap_m: delta,
            fraction: frac,
            limit,
        });
    }
    Ok(())
}

/// Pass W: the (particle, wall) candidates of the list, each once.
fn wall_pass(
    p: &Particles,
    l: &mut NeighbourList,
    walls: &[Wall],
    coeffs: &[PairCoeffs],
    stride: usize,
    params: &DemParams,
    step: u64,
) -> Result<(), DemError> {
    let dt = params.dt_s;
    let nm = params.materials.len();
    let limit = params.max_overlap_fraction;
    // Pass W: the (particle, wall) candidates of the list, each once.
    let (pos, vel, omega, radius, mass, material) =
        (&p.pos, &p.vel, &p.omega, &p.radius, &p.mass, &p.material);
    let worst = (
        l.wall_particle.par_chunks(WALL_CHUNK),
        l.wall_index.par_chunks(WALL_CHUNK),
        l.wall_spring.par_chunks_mut(WALL_CHUNK),
        l.wall_out.par_chunks_mut(WALL_CHUNK),
    )
        .into_par_iter()
        .map(|(wp, wi, ws, wo)| {
            let mut worst: Option<(f64, usize, f64)> = None;
            for k in 0..wp.len() {
                let (i, w) = (wp[k] as usize, wi[k] as usize);
                let wall = &walls[w];
                let ri = radius[i];
                let dist = (pos[i] - wall.point).dot(&wall.normal);
                let delta = ri - dist;
                if !wall.active || delta <= 0.0 {
                    ws[k] = Vector3::zeros();
                    wo[k].touching = false;
                    continue;
                }
                let frac = delta / ri;
                if frac > limit && worst.is_none_or(|x| frac > x.0) {
                    worst = Some((frac, i * stride + w, delta));
                }
                let n = -wall.normal;
                let u = vel[i] - wall.velocity + (omega[i] * dist).cross(&n);
                let input = ContactInput {
                    normal: n,
                    delta_m: delta,
                    r_eff_m: ri,
                    m_eff_kg: mass[i],
                    arm_i_m: dist,
                    arm_j_m: 0.0,
                    rel_vel_m_s: u,
                };
                let kc = &coeffs[material[i] as usize * nm + wall.material as usize];
                let o = hertz_mindlin(&input, kc, dt, &mut ws[k]);
                wo[k] = WallOut {
                    force: o.force,
                    torque: o.torque_i,
                    touching: true,
                };
            }
            worst
        })
        .reduce(|| None, pick_worst);
    if let Some((frac, k, delta)) = worst {
        return Err(DemError::WallOverlap {
            step,
            id: p.id[k / stride],
            wall: walls[k % stride].name.clone(),
            overlap_m: delta,
            fraction: frac,
            limit,
        });
    }
    Ok(())
}

/// Pass L: the lubrication force on every particle, from the velocities at the start of the
/// step, into `out` (len n). One sweep over the listed pairs in pair order (sorted by (i, j))
/// and then over the wall candidates (sorted by (particle, wall)), so that each particle sums
/// its pairs in ascending partner order and then its walls in wall order: the same bits for
/// any thread count and any list build. Pairs and walls beyond the cutoff add nothing.
fn lubrication_pass(
    p: &Particles,
    l: &NeighbourList,
    walls: &[Wall],
    lub: &Lubrication,
    dt: f64,
    wrap: Wrap,
    out: &mut [Vector3<f64>],
) {
    let (pos, vel, radius, mass, fixed) = (
        &p.pos[..],
        &p.vel[..],
        &p.radius[..],
        &p.mass[..],
        &p.fixed[..],
    );
    let n = pos.len();
    assert!(
        out.len() == n
            && vel.len() == n
            && radius.len() == n
            && mass.len() == n
            && fixed.len() == n
            && l.pj.len() == l.pi.len()
            && l.stat.len() == l.pi.len()
            && l.wall_index.len() == l.wall_particle.len()
    );
    out.fill(Vector3::zeros());
    // A fixed particle keeps its prescribed velocity: it has no inverse mass in the implicit
    // update (module docs of `lubrication`).
    let inv_mass = |k: usize| if fixed[k] { 0.0 } else { 1.0 / mass[k] };
    let hc = lub.cutoff_m;
    for ((&i, &j), st) in l.pi.iter().zip(&l.pj).zip(&l.stat) {
        let (i, j) = (i as usize, j as usize);
        let d = wrap.apply(pos[j] - pos[i]);
        let (ri, rj) = (radius[i], radius[j]);
        let reach = ri + rj + hc;
        let r2 = d.norm_squared();
        if r2 >= reach * reach {
            continue;
        }
        let dist = r2.sqrt();
        let nrm = d * (1.0 / dist);
        let gap = dist - ri - rj;
        let un = (vel[i] - vel[j]).dot(&nrm);
        let f = lub.force(st.r_eff_m, gap, nrm, un, inv_mass(i) + inv_mass(j), dt);
        out[i] += f;
        out[j] -= f;
    }
    for (&i, &w) in l.wall_particle.iter().zip(&l.wall_index) {
        let (i, wall) = (i as usize, &walls[w as usize]);
        if !wall.active {
            continue;
        }
        let gap = (pos[i] - wall.point).dot(&wall.normal) - radius[i];
        if gap >= hc {
            continue;
        }
        // The wall is a sphere of infinite radius and mass on the far side of its plane.
        let nrm = -wall.normal;
        let un = (vel[i] - wall.velocity).dot(&nrm);
        out[i] += lub.force(radius[i], gap, nrm, un, inv_mass(i), dt);
    }
}

/// Pass B: returns the largest squared displacement since the last list build and the index
/// of the first particle whose state is not finite (`usize::MAX`: none). `lub` holds the
/// lubrication force of each particle (empty without lubrication).
#[allow(clippy::too_many_arguments)]
fn integrate_pass(
    p: &mut Particles,
    l: &NeighbourList,
    buoyancy: &[f64],
    lub: &[Vector3<f64>],
    params: &DemParams,
    wrap: Wrap,
    size: [f64; 3],
    periodic: [bool; 3],
) -> (f64, usize) {
    let dt = params.dt_s;
    // Pass B: per particle, gather pairs (ascending partner) then walls (in order), and
    // integrate at once (symplectic Euler, wrap, displacement since the last build). Each
    // particle reads only its own state and the pass-A/W outputs, so fusing is exact.
    let g = params.gravity_m_s2;
    let (mass, inertia, material, fixed) = (&p.mass, &p.inertia, &p.material, &p.fixed);
    let (fe, te) = (&p.force_ext, &p.torque_ext);
    let (cross_start, cross_pair, pout, wrow, wout, pos_at_build) = (
        &l.cross_start,
        &l.cross_pair,
        &l.out,
        &l.wall_row,
        &l.wall_out,
        &l.pos_at_build,
    );
    let ctx = IntegrateCtx {
        cross_start,
        cross_pair,
        chunk_pair_start: &l.chunk_pair_start,
        touch_count: &l.touch_count,
        touching: &l.touching,
        pi: &l.pi,
        pj: &l.pj,
        pout,
        wrow,
        wout,
        pos_at_build,
        mass,
        inertia,
        material,
        fixed,
        fe,
        te,
        buoyancy,
        lub,
        g,
        dt,
        wrap,
        size,
        periodic,
    };
    (
        p.pos.par_chunks_mut(PARTICLE_CHUNK),
        p.vel.par_chunks_mut(PARTICLE_CHUNK),
        p.omega.par_chunks_mut(PARTICLE_CHUNK),
        p.orient.par_chunks_mut(PARTICLE_CHUNK),
        p.force_contact.par_chunks_mut(PARTICLE_CHUNK),
        p.torque_contact.par_chunks_mut(PARTICLE_CHUNK),
    )
        .into_par_iter()
        .enumerate()
        .map(|(c, (x, v, w, q, fc, tc))| {
            integrate_chunk(&ctx, c * PARTICLE_CHUNK, x, v, w, q, fc, tc)
        })
        .reduce(|| (0.0, usize::MAX), |a, b| (a.0.max(b.0), a.1.min(b.1)))
}

/// What pass B reads besides the chunk it integrates.
struct IntegrateCtx<'a> {
    cross_start: &'a [u32],
    cross_pair: &'a [u32],
    chunk_pair_start: &'a [u32],
    touch_count: &'a [u32],
    touching: &'a [u32],
    pi: &'a [u32],
    pj: &'a [u32],
    pout: &'a [PairOut],
    wrow: &'a [u32],
    wout: &'a [WallOut],
    pos_at_build: &'a [Vector3<f64>],
    mass: &'a [f64],
    inertia: &'a [f64],
    material: &'a [u16],
    fixed: &'a [bool],
    fe: &'a [Vector3<f64>],
    te: &'a [Vector3<f64>],
    buoyancy: &'a [f64],
    /// Lubrication force per particle, or empty.
    lub: &'a [Vector3<f64>],
    g: Vector3<f64>,
    dt: f64,
    wrap: Wrap,
    size: [f64; 3],
    periodic: [bool; 3],
}

#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn integrate_chunk(
    ctx: &IntegrateCtx<'_>,
    first: usize,
    x: &mut [Vector3<f64>],
    v: &mut [Vector3<f64>],
    w: &mut [Vector3<f64>],
    q: &mut [UnitQuaternion<f64>],
    fc: &mut [Vector3<f64>],
    tc: &mut [Vector3<f64>],
) -> (f64, usize) {
    #[cfg(target_arch = "x86_64")]
    {
        if crate::simd::level().avx2() {
            // SAFETY: AVX2 is present (detected).
            return unsafe { integrate_chunk_avx2(ctx, first, x, v, w, q, fc, tc) };
        }
    }
    integrate_chunk_body(ctx, first, x, v, w, q, fc, tc)
}

/// [`integrate_chunk`] compiled for AVX2 (no FMA: bitwise the baseline's results).
#[allow(clippy::too_many_arguments)]
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn integrate_chunk_avx2(
    ctx: &IntegrateCtx<'_>,
    first: usize,
    x: &mut [Vector3<f64>],
    v: &mut [Vector3<f64>],
    w: &mut [Vector3<f64>],
    q: &mut [UnitQuaternion<f64>],
    fc: &mut [Vector3<f64>],
    tc: &mut [Vector3<f64>],
) -> (f64, usize) {
    integrate_chunk_body(ctx, first, x, v, w, q, fc, tc)
}

/// Pass B over the particles `first..first + x.len()`: gathers each one's pair and wall
/// forces and integrates it. Returns the largest squared displacement since the list build and
/// the first particle with a non-finite state (`usize::MAX` if none). A function of its own so
/// that its loop keeps its pointers in registers.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn integrate_chunk_body(
    ctx: &IntegrateCtx<'_>,
    first: usize,
    x: &mut [Vector3<f64>],
    v: &mut [Vector3<f64>],
    w: &mut [Vector3<f64>],
    q: &mut [UnitQuaternion<f64>],
    fc: &mut [Vector3<f64>],
    tc: &mut [Vector3<f64>],
) -> (f64, usize) {
    let IntegrateCtx {
        wrow,
        wout,
        pos_at_build,
        mass,
        inertia,
        material,
        fixed,
        fe,
        te,
        buoyancy,
        lub,
        g,
        dt,
        wrap,
        size,
        periodic,
        ..
    } = *ctx;
    let len = x.len();
    assert!(
        v.len() == len && w.len() == len && q.len() == len && fc.len() == len && tc.len() == len
    );
    gather_pair_forces(ctx, first, fc, tc);
    let mut md2 = 0.0f64;
    let mut bad = usize::MAX;
    for k in 0..x.len() {
        let i = first + k;
        // SAFETY: the wall CSR was built for these n particles.
        let (w0, w1) = unsafe { (at(wrow, i) as usize, at(wrow, i + 1) as usize) };
        let mut f = fc[k];
        let mut t = tc[k];
        for o in &wout[w0..w1] {
            if o.touching {
                f += o.force;
                t += o.torque;
            }
        }
        fc[k] = f;
        tc[k] = t;
        // Lubrication acts on the motion but is not a contact force (not in `force_contact`).
        if !lub.is_empty() {
            f += lub[i];
        }
        // SAFETY: i < n and all per-particle arrays have length n; materials were
        // checked against the buoyancy table's length in `validate`.
        let (fixed_i, m_i, mat_i, fe_i, te_i, inertia_i, x0) = unsafe {
            (
                at(fixed, i),
                at(mass, i),
                at(material, i) as usize,
                at(fe, i),
                at(te, i),
                at(inertia, i),
                at(pos_at_build, i),
            )
        };
        if !fixed_i {
            // SAFETY: as above.
            let weight = g * (m_i * unsafe { at(buoyancy, mat_i) });
            v[k] += (f + fe_i + weight) * (dt / m_i);
            w[k] += (t + te_i) * (dt / inertia_i);
        }
        let mut xn = x[k] + v[k] * dt;
        for a in 0..3 {
            if periodic[a] {
                let len = size[a];
                if xn[a] >= len {
                    xn[a] -= len;
                }
                if xn[a] < 0.0 {
                    xn[a] += len;
                    if xn[a] >= len {
                        xn[a] = 0.0;
                    }
                }
            }
        }
        x[k] = xn;
        // q <- normalise(q + dt/2 (0, omega) q): first-order exponential map, no
        // trigonometry; orientation does not feed back into sphere dynamics.
        let wq = nalgebra::Quaternion::from_parts(0.0, w[k] * (0.5 * dt));
        let qq = q[k].into_inner();
        q[k] = UnitQuaternion::new_normalize(qq + wq * qq);
        let d2 = wrap.apply(xn - x0).norm_squared();
        if !(d2.is_finite() && v[k].iter().all(|c| c.is_finite())) && bad == usize::MAX {
            bad = i;
        }
        md2 = md2.max(d2);
    }
    (md2, bad)
}

/// The pair forces and torques of the particles `first..first + fc.len()`, summed in
/// ascending partner order (the first half of pass B; inlined into it).
#[inline(always)]
fn gather_pair_forces(
    ctx: &IntegrateCtx<'_>,
    first: usize,
    fc: &mut [Vector3<f64>],
    tc: &mut [Vector3<f64>],
) {
    let IntegrateCtx {
        cross_start,
        cross_pair,
        chunk_pair_start,
        touch_count,
        touching,
        pi,
        pj,
        pout,
        ..
    } = *ctx;
    let len = fc.len();
    // The gather, in ascending partner order for every particle p of the chunk (so bitwise
    // the order of a gather over p's pairs sorted by partner): first the cross pairs (i, p)
    // with i in an earlier chunk, ascending i, then the touching pairs of this chunk in pair
    // order (sorted by (i, j)): for p, the (i, p) with i < p come before the (p, j). Pairs not
    // touching have zero records (see `PairOut`) or are not in the touching list; adding a
    // zero to a sum that starts at +0 changes no bit. A j side in a later chunk is one of that
    // chunk's cross pairs, so it is skipped here.
    // f + x (-1) is f - x bitwise, so the sign of the j side is a multiplication.
    for k in 0..len {
        let i = first + k;
        let mut f = Vector3::zeros();
        let mut t = Vector3::zeros();
        // SAFETY: the cross CSR was built for these n particles; its entries name pairs of
        // the list (< n_pairs = pout.len()).
        let (c0, c1) = unsafe { (at(cross_start, i) as usize, at(cross_start, i + 1) as usize) };
        for &pq in &cross_pair[c0..c1] {
            // SAFETY: as above.
            let o = unsafe { &*pout.as_ptr().add(pq as usize) };
            f += o.force * -1.0;
            t += o.n_cross_ft * o.arm_m[1];
        }
        fc[k] = f;
        tc[k] = t;
    }
    {
        let c = first / PARTICLE_CHUNK;
        let base = chunk_pair_start[c] as usize;
        let own = &touching[base..base + touch_count[c] as usize];
        let fcs = &mut fc[..];
        let tcs = &mut tc[..];
        for &kl in own {
            let kp = base + kl as usize;
            // SAFETY: kp < n_pairs (a touching pair of this chunk); i lies in this chunk,
            // so i - first < len; j > i.
            unsafe {
                let o = &*pout.as_ptr().add(kp);
                let li = at(pi, kp) as usize - first;
                let lj = at(pj, kp) as usize - first;
                debug_assert!(li < len);
                let fi = fcs.get_unchecked_mut(li);
                *fi += o.force * 1.0;
                let ti = tcs.get_unchecked_mut(li);
                *ti += o.n_cross_ft * o.arm_m[0];
                if lj < len {
                    let fj = fcs.get_unchecked_mut(lj);
                    *fj += o.force * -1.0;
                    let tj = tcs.get_unchecked_mut(lj);
                    *tj += o.n_cross_ft * o.arm_m[1];
                }
            }
        }
    }
}

/// Deterministic reduction of overlap-guard violations: largest fraction, then lowest index.
fn pick_worst(
    a: Option<(f64, usize, f64)>,
    b: Option<(f64, usize, f64)>,
) -> Option<(f64, usize, f64)> {
    match (a, b) {
        (None, x) | (x, None) => x,
        (Some(x), Some(y)) => {
            if y.0 > x.0 || (y.0 == x.0 && y.1 < x.1) {
                Some(y)
            } else {
                Some(x)
            }
        }
    }
}
