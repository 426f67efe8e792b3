//! Observation writing (`docs/environments.md#rware-observation`): five egocentric `(2s+1)×(2s+1)`
//! channels (SHELVES, REQUESTS, AGENTS, GOALS, ACCESSIBLE), then the direction one-hot,
//! `on_highway` (static cell type) and `carrying`.
//!
//! Why a padded flag grid: each view cell is one byte load at a precomputed offset (per facing
//! direction), with no bounds checks; out-of-grid cells are padding bytes that are all-zero, which
//! gives the reference's zero padding (ACCESSIBLE needs the INSIDE bit, so it is 0 there too).

use super::{flag, Rware, NONE};

/// View cells processed per gather/expand round (covers sensor ranges up to 3 in one round).
const CHUNK: usize = 64;

/// `out[k] = bit(bytes[k])` as 0.0 / 1.0, where `bit` yields 0 or 1.
#[inline(always)]
fn expand(out: &mut [f32], bytes: &[u8], bit: impl Fn(u8) -> u8) {
    for (o, &f) in out.iter_mut().zip(bytes) {
        *o = bit(f) as f32;
    }
}

impl Rware {
    pub(super) fn write_obs_impl(&self, out: &mut [f32]) {
        let st = &*self.st;
        let d = st.obs_dim();
        let n2 = st.side2;
        assert!(out.len() >= st.n_agents * d, "observation buffer has {} values, need {}", out.len(), st.n_agents * d);
        for (i, o) in out.chunks_exact_mut(d).take(st.n_agents).enumerate() {
            let cell = self.agent_cell[i] as usize;
            let dir = self.agent_dir[i] as usize;
            let p0 = st.pad_cell[cell] as isize;
            let view = &st.view[dir * n2..(dir + 1) * n2];
            let (img, feat) = o.split_at_mut(5 * n2);
            let (shelves, rest) = img.split_at_mut(n2);
            let (requests, rest) = rest.split_at_mut(n2);
            let (agents, rest) = rest.split_at_mut(n2);
            let (goals, access) = rest.split_at_mut(n2);
            if n2 == 25 {
                // The paper's sensor range 2: fixed sizes let the compiler unroll and vectorise.
                fn fixed(x: &mut [f32]) -> &mut [f32; 25] {
                    x.try_into().expect("25 values")
                }
                self.write_view_fixed(
                    p0,
                    view.try_into().expect("25 offsets"),
                    [fixed(shelves), fixed(requests), fixed(agents), fixed(goals), fixed(access)],
                );
            } else {
                let mut k0 = 0;
                while k0 < n2 {
                    let m = CHUNK.min(n2 - k0);
                    let r = k0..k0 + m;
                    self.write_view::<CHUNK>(
                        p0,
                        &view[r.clone()],
                        &mut shelves[r.clone()],
                        &mut requests[r.clone()],
                        &mut agents[r.clone()],
                        &mut goals[r.clone()],
                        &mut access[r],
                    );
                    k0 += m;
                }
            }
            feat[..4].fill(0.0);
            feat[dir] = 1.0;
            feat[4] = st.highway[cell] as u8 as f32;
            feat[5] = (self.carrying[i] != NONE) as u8 as f32;
        }
    }

    /// Gather up to `M` view cells' flag bytes, then expand each channel with a straight-line
    /// loop over contiguous bytes (auto-vectorised byte -> f32 conversion). All slices have the
    /// same length, at most `M`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn write_view<const M: usize>(
        &self,
        p0: isize,
        view: &[isize],
        shelves: &mut [f32],
        requests: &mut [f32],
        agents: &mut [f32],
        goals: &mut [f32],
        access: &mut [f32],
    ) {
        let m = view.len();
        let mut buf = [0u8; M];
        for (b, &off) in buf[..m].iter_mut().zip(view) {
            *b = self.flags[(p0 + off) as usize];
        }
        let bytes = &buf[..m];
        expand(shelves, bytes, |f| f & flag::SHELF);
        expand(requests, bytes, |f| (f & flag::REQUEST) >> 1);
        expand(agents, bytes, |f| (f & flag::AGENT) >> 2);
        expand(goals, bytes, |f| (f & flag::GOAL) >> 3);
        // ACCESSIBLE = inside the grid and no agent there.
        expand(access, bytes, |f| ((f & flag::INSIDE) >> 4) & !((f & flag::AGENT) >> 2));
    }

    /// [`Self::write_view`] for exactly `M` cells, with compile-time sizes.
    #[inline(always)]
    fn write_view_fixed<const M: usize>(&self, p0: isize, view: &[isize; M], out: [&mut [f32; M]; 5]) {
        let mut buf = [0u32; M];
        for k in 0..M {
            buf[k] = self.flags[(p0 + view[k]) as usize] as u32;
        }
        let [shelves, requests, agents, goals, access] = out;
        // Integer-only lane ops (shift, mask, negate) build the bit pattern of 0.0 / 1.0, which
        // vectorises on plain SSE2; one loop per channel so that each loop vectorises.
        channel(shelves, &buf, |f| f);
        channel(requests, &buf, |f| f >> 1);
        channel(agents, &buf, |f| f >> 2);
        channel(goals, &buf, |f| f >> 3);
        channel(access, &buf, |f| (f >> 4) & !(f >> 2));
    }
}

/// `out[k] = 1.0` if bit 0 of `sel(buf[k])` is set, else `0.0`.
#[inline(always)]
fn channel<const M: usize>(out: &mut [f32; M], buf: &[u32; M], sel: impl Fn(u32) -> u32) {
    for k in 0..M {
        out[k] = f32::from_bits((sel(buf[k]) & 1).wrapping_neg() & ONE_BITS);
    }
}

/// Bit pattern of `1.0f32`.
const ONE_BITS: u32 = 0x3F80_0000;
