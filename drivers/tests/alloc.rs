//! Zero heap allocations per frame in the base driver's loop (issue 11 §4), counted by a counting
//! global allocator around the calls the `ms3l-base` loop makes per stream frame and per command:
//! `on_command`, `on_bytes` (parse, odometry, state, events) and `tick` (watchdog, wheel bytes).
//! The emulator that produces the bytes runs outside the counted region.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use ms3l_drivers::create2::driver::{BaseDriver, DriverConfig};
use ms3l_drivers::create2::emulator::Emulator;
use ms3l_schemas::{BaseCmd, BaseState, CommandSource};

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    // `try_with`: the thread's locals may already be gone while it exits.
    let _ = COUNTING.try_with(|on| {
        if on.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        }
    });
}

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Allocations made by `f` on this thread.
fn count(f: impl FnOnce()) -> u64 {
    COUNT.with(|c| c.set(0));
    COUNTING.with(|on| on.set(true));
    f();
    COUNTING.with(|on| on.set(false));
    COUNT.with(|c| c.get())
}

#[test]
fn the_base_driver_loop_allocates_nothing_per_frame() {
    let mut emu = Emulator::new();
    let mut driver = BaseDriver::new(DriverConfig::default(), 0).unwrap();
    emu.receive(&driver.connect_bytes());
    // 10 s of the robot's byte stream, 1 ms at a time, made beforehand.
    let mut chunks: Vec<Vec<u8>> = Vec::with_capacity(10_000);
    for _ in 0..10_000 {
        let mut out = vec![];
        emu.advance(0.001, &mut out);
        chunks.push(out);
    }
    let mut out = Vec::with_capacity(64);
    let mut published = BaseState::default();
    let mut frames = 0u64;
    let mut run = |from: usize, to: usize, driver: &mut BaseDriver, frames: &mut u64| {
        for (i, chunk) in chunks.iter().enumerate().take(to).skip(from) {
            let now = (i as u64 + 1) * 1_000_000;
            if i % 33 == 0 {
                let w = (i as f32 / 500.0).sin();
                driver.on_command(now, &BaseCmd::new(0.3, w, CommandSource::Nav));
            }
            driver.on_bytes(
                now,
                chunk,
                |s| {
                    published = *s;
                    *frames += 1;
                },
                |_| {},
            );
            out.clear();
            driver.tick(now, &mut out);
        }
    };
    // Warm-up: buffers reach their working size.
    run(0, 1_000, &mut driver, &mut frames);
    let before = frames;
    let n = count(|| run(1_000, 10_000, &mut driver, &mut frames));
    let streamed = frames - before;
    assert!(streamed > 500, "{streamed} stream frames");
    assert_eq!(n, 0, "{n} allocations over {streamed} stream frames and 270 commands");
    assert!(published.battery_mv > 0);
}
