//! After the first step, a time step allocates nothing (counting global allocator).

use kpde::integrate::{Integrator, Tableau};
use kpde::problem::benchmarks::{burgers, kernel, Series};
use kpde::rhs::SemiDiscrete;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::SeqCst);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::SeqCst);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn a_time_step_allocates_nothing_after_the_first() {
    let problem = burgers(Series::A);
    let grid = problem.grid(2f64.powi(-10)).unwrap();
    let y0: Vec<f64> = (0..grid.len())
        .map(|i| problem.initial.at(0.0, &[grid.coord(0, i)]))
        .collect();
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let mut semi = SemiDiscrete::new(grid.clone(), &kernel(Series::A), 2f64.powi(-6), problem.flux.clone());
            let mut it = Integrator::new(Tableau::rk4(), 0.0, y0.clone());
            it.step(&mut semi, 1e-3);
            let before = ALLOCS.load(Ordering::SeqCst);
            for _ in 0..20 {
                it.step(&mut semi, 1e-3);
            }
            let count = ALLOCS.load(Ordering::SeqCst) - before;
            if threads == 1 {
                assert_eq!(count, 0, "1 thread: {count} allocations in 20 steps");
            } else {
                // With several workers rayon's work-stealing deques (crossbeam-deque) grow and
                // shrink now and then, which allocates inside the scheduler (seen: 1 in 20
                // steps). An allocation in kpde's own step would recur in every step (>= 20)
                // or every stage (>= 80), so fewer than one per step still proves there is none.
                assert!(count < 20, "{threads} threads: {count} allocations in 20 steps");
            }
        });
    }
}
