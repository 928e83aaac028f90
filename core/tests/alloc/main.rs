//! Allocation checks of the control tick's hot paths, in one test binary: a counting global
//! allocator (per thread, so tests on other threads do not disturb a count) counts every
//! allocation and reallocation.

#![allow(unsafe_code)] // a counting GlobalAlloc must implement an unsafe trait; it only forwards to System

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    /// Allocations and reallocations made on this thread.
    pub(crate) static COUNT: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

mod imitation_alloc;
mod kinematics_alloc;
mod primitives_cli;
mod robot_alloc;
mod runtime_alloc;
