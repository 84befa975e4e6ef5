//! Domain-decomposed solves over MPI (`--features mpi`).
//!
//! The grid is split into boxes over a Cartesian communicator (`MPI_Dims_create` chooses
//! the arrangement, [`crate::decomposition::Block`] the boxes). Every process holds its box
//! plus a halo of m = stencil half-width points on each side, and integrates the extended
//! array with the ordinary [`SemiDiscrete`] system and [`Integrator`](crate::integrate::Integrator). For every
//! right-hand-side evaluation it posts non-blocking sends and receives to and from all its
//! neighbours (diagonal ones too, for the corners) and, while they travel, computes the
//! owned points whose stencil window needs no halo (on a worker thread; this thread keeps
//! MPI progressing); once the halo is in, the rest of the owned points. The owned points
//! therefore see exactly the inputs of a single-process run, and the halo is never computed
//! (an engine that cannot restrict its outputs, the FFT one, computes the whole extended box
//! after the exchange; so does `overlap_exchange: false`). Rayon threads work inside each
//! process as usual.
//!
//! Global quantities are reductions over owned points only: the stable step (min), the
//! blow-up check (max |ρ_i| with its place, any non-finite value), the error metrics (max
//! and sums, merged in rank order so every process gets the same numbers).
//!
//! An [`Observer`] sees this process's owned points only (snapshots are pieces); its
//! `should_stop` is combined over all processes after every step, so every process stops
//! at the same step and a checkpoint (each process's owned state plus the global figures)
//! is consistent. Resuming needs the same decomposition, hence the same number of processes.
//!
//! Not supported here (refused with a message): adaptive stepping.

use crate::decomposition::{direction_tag, Block, DecompositionError, GridBox, Transfer};
use crate::grid::Grid;
use crate::integrate::OdeSystem;
use crate::metrics::StepErrors;
use crate::problem::Problem;
use crate::rhs::SemiDiscrete;
use crate::solve::{
    positive, solve_on, Comm, Discretisation, LocalSystem, NoObserver, Observer, Solution, SolveError, SolveOptions,
    TimeStep,
};
use crate::stability::{StabilityEstimator, StableStep};
use crate::stencil::Stencil;
use mpi::collective::SystemOperation;
use mpi::topology::{CartesianCommunicator, Communicator, SimpleCommunicator};
use mpi::traits::*;
use std::borrow::Cow;
use std::time::Instant;

/// The processes' arrangement and this process's box.
pub struct Decomposed {
    comm: CartesianCommunicator,
    /// This process's box.
    pub block: Block,
    /// Each neighbour's rank and what goes to and comes from it.
    transfers: Vec<(i32, Transfer)>,
    /// (extended index, global index) of every owned point.
    owned: Vec<(usize, usize)>,
    /// Extended index → owned?
    is_owned: Vec<bool>,
    /// Owned points split for overlapping the exchange: the interior (no halo needed) and
    /// the rest, as boxes of the extended box.
    interior: Vec<GridBox>,
    shell: Vec<GridBox>,
}

/// Times of one halo exchange, seconds.
#[derive(Clone, Copy, Debug, Default)]
pub struct Exchanged {
    /// From posting the messages until all had arrived.
    pub in_flight: f64,
    /// The part of that after the overlapped work had finished (waiting that the overlap
    /// did not hide).
    pub exposed: f64,
}

/// `MPI_Dims_create`: a balanced arrangement of `size` processes over `dim` axes, with one
/// process along every axis where `unsplit` is true (periodic axes: each process holds the
/// whole circle, and its engine wraps around it as a single process does).
pub fn dims_create(size: usize, unsplit: &[bool]) -> Result<Vec<usize>, DecompositionError> {
    let dim = unsplit.len();
    if size > 1 && unsplit.iter().all(|&u| u) {
        return Err(DecompositionError::AllPeriodic { processes: size });
    }
    let mut dims: Vec<i32> = unsplit.iter().map(|&u| i32::from(u)).collect();
    // SAFETY: `dims` has `dim` entries, as MPI_Dims_create requires; MPI is initialised
    // (a communicator exists whenever this module is used).
    unsafe {
        mpi::ffi::MPI_Dims_create(size as i32, dim as i32, dims.as_mut_ptr());
    }
    Ok(dims.into_iter().map(|d| d as usize).collect())
}

impl Decomposed {
    /// Split `grid` over the processes of `world` with halos of width `halo`.
    pub fn new(world: &SimpleCommunicator, grid: &Grid, halo: usize) -> Result<Decomposed, DecompositionError> {
        let dim = grid.dim();
        let unsplit: Vec<bool> = (0..dim).map(|d| grid.periodic(d)).collect();
        let dims = dims_create(world.size() as usize, &unsplit)?;
        let idims: Vec<i32> = dims.iter().map(|&d| d as i32).collect();
        let comm = world
            .create_cartesian_communicator(&idims, &vec![false; dim], false)
            .ok_or(DecompositionError::NoCommunicator)?;
        let coords: Vec<usize> = comm
            .rank_to_coordinates(comm.rank())
            .into_iter()
            .map(|c| c as usize)
            .collect();
        let block = Block::new(grid.shape(), &dims, &coords, halo)?;
        let transfers = block
            .transfers()
            .into_iter()
            .map(|t| {
                let c: Vec<i32> = t.coords.iter().map(|&c| c as i32).collect();
                // rsmpi 0.8's checked `coordinates_to_rank` rejects coordinate 0 on a
                // non-periodic axis (it asserts > 0 where ≥ 0 is meant).
                // SAFETY: `c` has one entry per axis, each within 0..dims (from `transfers`).
                (unsafe { comm.coordinates_to_rank_unchecked(&c) }, t)
            })
            .collect();
        let owned = block.owned_indices();
        let mut is_owned = vec![false; block.ext_len()];
        for &(e, _) in &owned {
            is_owned[e] = true;
        }
        let (interior, shell) = block.interior_and_shell();
        Ok(Decomposed {
            comm,
            block,
            transfers,
            owned,
            is_owned,
            interior,
            shell,
        })
    }

    /// This process's rank.
    pub fn rank(&self) -> i32 {
        self.comm.rank()
    }
    /// Number of processes.
    pub fn size(&self) -> i32 {
        self.comm.size()
    }
    /// The communicator.
    pub fn comm(&self) -> &CartesianCommunicator {
        &self.comm
    }
    /// (extended index, global index) of every owned point.
    pub fn owned(&self) -> &[(usize, usize)] {
        &self.owned
    }

    /// Overwrite the halo of `y` (an extended-box array) with the neighbours' owned values.
    pub fn exchange(&self, y: &mut [f64]) -> Exchanged {
        let mut inbox = self.inbox();
        let times = self.exchange_while(y, &mut inbox, None::<fn()>);
        self.unpack(y, &inbox);
        times
    }

    /// Receive buffers, one per neighbour.
    fn inbox(&self) -> Vec<Vec<f64>> {
        self.transfers.iter().map(|(_, t)| vec![0.0; t.recv.len()]).collect()
    }

    /// Write what [`exchange_while`](Self::exchange_while) received into the halo of `y`.
    fn unpack(&self, y: &mut [f64], inbox: &[Vec<f64>]) {
        for ((_, t), data) in self.transfers.iter().zip(inbox) {
            for (&i, &v) in t.recv.iter().zip(data) {
                y[i] = v;
            }
        }
    }

    /// Start every send (of `y`'s owned values) and receive (into `inbox`), have the
    /// thread pool run `work` while the messages travel, and return once both are done.
    /// This thread keeps testing the requests (MPI progresses them only inside MPI calls;
    /// only this thread calls MPI), sleeping briefly between tests so as not to take a core
    /// from `work`.
    fn exchange_while<F: FnOnce() + Send>(&self, y: &[f64], inbox: &mut [Vec<f64>], work: Option<F>) -> Exchanged {
        let start = Instant::now();
        let outbox: Vec<Vec<f64>> = self
            .transfers
            .iter()
            .map(|(_, t)| t.send.iter().map(|&i| y[i]).collect())
            .collect();
        let mut worked: Option<Instant> = None;
        let mut arrived = start;
        mpi::request::scope(|scope| {
            let mut pending = Vec::with_capacity(2 * self.transfers.len());
            for (((rank, t), out), inb) in self.transfers.iter().zip(&outbox).zip(inbox.iter_mut()) {
                let p = self.comm.process_at_rank(*rank);
                // A message is tagged with the direction it travels in; the one coming from
                // the neighbour at `direction` travels in the opposite direction.
                let back: Vec<i64> = t.direction.iter().map(|c| -c).collect();
                pending.push(p.immediate_receive_into_with_tag(scope, &mut inb[..], direction_tag(&back)));
                pending.push(p.immediate_send_with_tag(scope, &out[..], direction_tag(&t.direction)));
            }
            // The scope returns once `work` is done (it runs on the pool's workers). With
            // nothing to overlap this thread just keeps testing.
            let nap = work.is_some();
            rayon::in_place_scope(|s| {
                if let Some(work) = work {
                    let worked = &mut worked;
                    s.spawn(move |_| {
                        work();
                        *worked = Some(Instant::now());
                    });
                }
                while !pending.is_empty() {
                    pending = pending.into_iter().filter_map(|r| r.test().err()).collect();
                    if nap && !pending.is_empty() {
                        std::thread::sleep(std::time::Duration::from_micros(20));
                    }
                }
                arrived = Instant::now();
            });
        });
        Exchanged {
            in_flight: (arrived - start).as_secs_f64(),
            exposed: worked
                .map_or(arrived - start, |w| arrived.saturating_duration_since(w))
                .as_secs_f64(),
        }
    }

    /// Every process's `values`, concatenated in rank order.
    fn gather(&self, values: &[f64]) -> Vec<Vec<f64>> {
        let k = values.len();
        let mut all = vec![0.0; k * self.size() as usize];
        self.comm.all_gather_into(values, &mut all[..]);
        all.chunks(k).map(|c| c.to_vec()).collect()
    }

    fn min(&self, v: f64) -> f64 {
        let mut out = 0.0;
        self.comm.all_reduce_into(&v, &mut out, SystemOperation::min());
        out
    }

    /// True on every process if `flag` is true on any.
    fn any(&self, flag: bool) -> bool {
        let mut out = 0i32;
        self.comm
            .all_reduce_into(&(flag as i32), &mut out, SystemOperation::max());
        out != 0
    }

    /// The owned values of an extended-box array, in the box's row-major order.
    pub fn pick(&self, a: &[f64]) -> Vec<f64> {
        self.owned.iter().map(|&(e, _)| a[e]).collect()
    }
}

/// The semi-discrete system on the extended box with the halo exchange before each
/// evaluation. With an engine that can restrict its outputs (the direct one), only the owned
/// points are computed, the interior ones while the halo is in flight; otherwise the whole
/// extended box is computed after the exchange.
pub struct HaloSystem<'a> {
    semi: SemiDiscrete,
    buf: Vec<f64>,
    dec: &'a Decomposed,
    /// The empty-window skip is on: its threshold is made global.
    skip: bool,
    /// The engine computes the interior and the shell separately (output sets 0 and 1).
    overlap: bool,
    /// Sums over all exchanges so far.
    exchange: Exchanged,
}

impl<'a> HaloSystem<'a> {
    fn new(mut semi: SemiDiscrete, dec: &'a Decomposed, skip: bool, overlap: bool) -> Self {
        let overlap = overlap && semi.set_output_sets(vec![dec.interior.clone(), dec.shell.clone()]);
        HaloSystem {
            buf: vec![0.0; semi.grid().len()],
            semi,
            dec,
            skip,
            overlap,
            exchange: Exchanged::default(),
        }
    }

    fn record(&mut self, e: Exchanged) {
        self.exchange.in_flight += e.in_flight;
        self.exchange.exposed += e.exposed;
    }
}

impl OdeSystem for HaloSystem<'_> {
    fn len(&self) -> usize {
        self.buf.len()
    }
    fn observe(&mut self, observed: bool) {
        self.semi.observe(observed);
    }
    fn rhs_into(&mut self, t: f64, y: &[f64], dydt: &mut [f64]) {
        self.buf.copy_from_slice(y);
        if self.skip {
            // The skip counts inputs below a tiny fraction of max|ρ_i| as zero; with the
            // global maximum every process skips exactly what a single process would.
            let local = self
                .dec
                .owned
                .iter()
                .fold(0.0f64, |m, &(e, _)| m.max(self.buf[e].abs()));
            let mut global = 0.0;
            self.dec
                .comm
                .all_reduce_into(&local, &mut global, SystemOperation::max());
            self.semi.set_skip_scale(Some(global));
        }
        if !self.overlap {
            let e = self.dec.exchange(&mut self.buf);
            self.record(e);
            self.semi.rhs_into(t, &self.buf, dydt);
            return;
        }
        // The halo's old values are never read by the interior; zeros keep them out of
        // the skip's bookkeeping too.
        for (_, tr) in &self.dec.transfers {
            for &i in &tr.recv {
                self.buf[i] = 0.0;
            }
        }
        let mut inbox = self.dec.inbox();
        let (semi, buf) = (&mut self.semi, &self.buf);
        semi.select_output_set(Some(0));
        let e = self
            .dec
            .exchange_while(buf, &mut inbox, Some(|| semi.rhs_part_into(t, buf, dydt)));
        self.record(e);
        self.dec.unpack(&mut self.buf, &inbox);
        self.semi.select_output_set(Some(1));
        self.semi.rhs_part_into(t, &self.buf, dydt);
        self.semi.select_output_set(None);
        self.semi.count_evaluation();
    }
}

/// A distributed solve's result: the global figures (identical on every process) and this
/// process's owned part of the final state.
pub struct DistributedSolution {
    /// As from [`crate::solve::solve`], with `state` holding this process's owned points
    /// (row-major order of its box) and `points`/`shape` the global grid's.
    pub solution: Solution,
    /// \[ρ\] at the owned points at t_end.
    pub reconstruction: Vec<f64>,
    /// The exact solution at the owned points at t_end, when known.
    pub exact: Option<Vec<f64>>,
    /// This process's halo exchanges over the run (summed).
    pub exchange: Exchanged,
}

/// The decomposition a distributed solve of `problem` with `disc` uses: the grid split
/// over the processes of `world`, halos as wide as the stencil.
pub fn decompose(
    problem: &Problem,
    disc: &Discretisation,
    world: &SimpleCommunicator,
) -> Result<Decomposed, SolveError> {
    let h = positive("h", disc.h)?;
    let eps = positive("eps", disc.eps)?;
    let grid = problem.grid(h)?;
    let half_width = Stencil::half_width_for(disc.kernel.support() * eps, h);
    Decomposed::new(world, &grid, half_width).map_err(|e| SolveError::Unsupported { what: e.to_string() })
}

/// Solve over the processes of `dec` (from [`decompose`]) with the one time loop
/// ([`solve_on`]). Every process must call this with the same problem and options. The time
/// step, errors and the blow-up decision are global. Its observer's snapshots receive this
/// process's owned points (row-major order of its box); `step` receives the global error;
/// `should_stop` is asked on every process after every step and the run stops everywhere if
/// any process says yes, with [`SolveError::Interrupted`] carrying this process's owned
/// state. `options.resume` takes such a checkpoint (of this process, from a run with the
/// same decomposition).
///
/// MPI is called from the calling thread only; rayon's workers only compute, and they come
/// from the global pool (`options.threads` is not used: size the global pool before the
/// first parallel call, as `kpde run` under mpirun does).
pub fn solve_observed(
    problem: &Problem,
    disc: &Discretisation,
    options: &SolveOptions,
    dec: &Decomposed,
    observer: &mut dyn Observer,
) -> Result<DistributedSolution, SolveError> {
    let track = options.track_errors && problem.exact.is_some();
    let (solution, (reconstruction, exact, exchange)) =
        solve_on(dec, problem, disc, options, observer, |sys: &HaloSystem<'_>, exact| {
            (
                dec.pick(sys.semi.reconstruction()),
                track.then(|| dec.pick(exact)),
                sys.exchange,
            )
        })?;
    Ok(DistributedSolution {
        solution,
        reconstruction,
        exact,
        exchange,
    })
}

/// [`solve_observed`] without an observer.
pub fn solve(
    problem: &Problem,
    disc: &Discretisation,
    options: &SolveOptions,
    dec: &Decomposed,
) -> Result<DistributedSolution, SolveError> {
    solve_observed(problem, disc, options, dec, &mut NoObserver)
}

impl LocalSystem for HaloSystem<'_> {
    fn semi(&self) -> &SemiDiscrete {
        &self.semi
    }
}

impl Comm for Decomposed {
    type System<'c> = HaloSystem<'c>;

    fn local_grid(&self, global: &Grid, half_width: usize) -> Result<Grid, SolveError> {
        if self.block.global != global.shape() || self.block.halo != half_width {
            return Err(SolveError::Unsupported {
                what: "the decomposition was made for another grid or stencil".into(),
            });
        }
        Ok(global.block(&self.block.ext_lo, &self.block.ext_shape))
    }
    fn system<'c>(&'c self, semi: SemiDiscrete, options: &SolveOptions) -> HaloSystem<'c> {
        HaloSystem::new(semi, self, options.skip_empty, options.overlap_exchange)
    }
    fn check(&self, options: &SolveOptions) -> Result<(), SolveError> {
        if matches!(options.time_step, TimeStep::Adaptive { .. }) {
            return Err(SolveError::Unsupported {
                what: "adaptive stepping is not available in distributed (MPI) runs; use cfl or dt".into(),
            });
        }
        Ok(())
    }
    fn owned_len(&self, _local: &Grid) -> usize {
        self.owned.len()
    }
    fn owned_points(&self) -> Option<&[bool]> {
        Some(&self.is_owned)
    }
    fn owned<'a>(&self, local: &'a [f64]) -> Cow<'a, [f64]> {
        Cow::Owned(self.pick(local))
    }
    fn scatter(&self, owned: &[f64], local_len: usize) -> Vec<f64> {
        let mut y = vec![0.0; local_len];
        for (&(e, _), &v) in self.owned.iter().zip(owned) {
            y[e] = v;
        }
        y
    }
    fn first_non_finite(&self, y: &[f64]) -> Option<(usize, f64)> {
        // Non-finite initial data anywhere stops every process with the first bad point.
        let bad = self
            .owned
            .iter()
            .find(|&&(e, _)| !y[e].is_finite())
            .map_or(-1.0, |&(_, g)| g as f64);
        self.gather(&[bad])
            .iter()
            .map(|v| v[0])
            .find(|&g| g >= 0.0)
            .map(|g| (g as usize, f64::NAN))
    }
    fn max_abs(&self, y: &[f64]) -> (f64, usize, Option<(usize, f64)>) {
        let mut best = (0.0f64, 0usize, None);
        for &(e, g) in &self.owned {
            let v = y[e];
            if !v.is_finite() {
                if best.2.is_none() {
                    best.2 = Some(g);
                }
            } else if v.abs() > best.0 {
                best = (v.abs(), g, best.2);
            }
        }
        let local = [best.0, best.1 as f64, best.2.map_or(-1.0, |g| g as f64)];
        let mut out = (0.0f64, 0usize, None);
        for v in self.gather(&local) {
            if v[2] >= 0.0 && out.2.is_none() {
                out.2 = Some((v[2] as usize, f64::NAN));
            }
            if v[0] > out.0 {
                out.0 = v[0];
                out.1 = v[1] as usize;
            }
        }
        out
    }
    fn step_errors(
        &self,
        t: f64,
        exact: &(dyn Fn(usize, &mut [f64]) + Sync),
        exact_buf: &mut [f64],
        recon: &[f64],
        y: &[f64],
        sums: bool,
    ) -> StepErrors {
        exact(0, exact_buf);
        let of = if sums { StepErrors::of } else { StepErrors::maxima_of };
        let mut e = of(t, 0, &self.pick(exact_buf), &self.pick(recon), &self.pick(y));
        // Owned-order index → global index.
        e.linf_recon_index = self.owned[e.linf_recon_index].1;
        let local = [
            e.linf_recon,
            e.linf_recon_index as f64,
            e.linf_coef,
            e.sum_sq_recon,
            e.sum_sq_coef,
        ];
        let mut global = StepErrors {
            t,
            ..Default::default()
        };
        // Merged in rank order, so every process gets the same numbers.
        for (r, v) in self.gather(&local).into_iter().enumerate() {
            let part = StepErrors {
                t,
                linf_recon: v[0],
                linf_recon_index: v[1] as usize,
                linf_coef: v[2],
                sum_sq_recon: v[3],
                sum_sq_coef: v[4],
                sums_skipped: !sums,
            };
            global = if r == 0 { part } else { global.merge(part) };
        }
        global
    }
    fn non_finite_exact(&self, errors: &StepErrors, _exact_buf: &[f64]) -> Option<f64> {
        Some(errors.linf_recon)
    }
    fn estimate(&self, e: &StabilityEstimator, semi: &SemiDiscrete, t: f64) -> StableStep {
        let owned = self.is_owned.as_slice();
        let mut s = e.estimate_where(semi, t, &|i| owned[i]);
        // Global: the smallest step, the largest derivatives.
        let mut local: Vec<f64> = vec![s.max_d_rho, s.non_finite as f64];
        local.extend_from_slice(&s.max_d_grad);
        let all = self.gather(&local);
        s.dt = self.min(s.dt);
        s.max_d_rho = all.iter().map(|v| v[0]).fold(0.0, f64::max);
        s.non_finite = all.iter().map(|v| v[1] as usize).sum();
        for d in 0..s.max_d_grad.len() {
            s.max_d_grad[d] = all.iter().map(|v| v[2 + d]).fold(0.0, f64::max);
        }
        s
    }
    fn any(&self, flag: bool) -> bool {
        Decomposed::any(self, flag)
    }
    fn max_where(
        &self,
        _local_len: usize,
        value: &(dyn Fn(usize) -> f64 + Sync),
        mask: Option<&[bool]>,
    ) -> (f64, usize) {
        let mut best = (f64::NEG_INFINITY, 0usize);
        for &(e, g) in &self.owned {
            if mask.is_none_or(|m| m[e]) {
                let v = value(e);
                if v > best.0 {
                    best = (v, g);
                }
            }
        }
        // The first rank's point wins ties, as the owned points' order does within a rank.
        let mut out = (f64::NEG_INFINITY, 0usize);
        for v in self.gather(&[best.0, best.1 as f64]) {
            if v[0] > out.0 {
                out = (v[0], v[1] as usize);
            }
        }
        out
    }
    fn last_state(&self, _previous: &[f64]) -> Vec<f64> {
        Vec::new()
    }
}
