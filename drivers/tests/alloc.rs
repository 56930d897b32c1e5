//! Zero heap allocations per frame in the base driver's loop, counted by a counting
//! global allocator around the calls the `ms3l-base` loop makes per stream frame and per command:
//! `on_command`, `on_bytes` (parse, odometry, state, events) and `tick` (watchdog, wheel bytes).
//! The emulator that produces the bytes runs outside the counted region.

// Test code: a failed unwrap is a failed test, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use ms3l_drivers::create2::driver::{BaseDriver, DriverConfig};
use ms3l_drivers::create2::emulator::Emulator;
use ms3l_schemas::{BaseCmd, BaseState, CommandSource};

#[global_allocator]
static ALLOCATOR: ms3l_runtime::alloc_count::CountingAllocator =
    ms3l_runtime::alloc_count::CountingAllocator;

use ms3l_runtime::alloc_count::count;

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
