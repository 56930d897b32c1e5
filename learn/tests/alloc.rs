//! Heap allocations per frame on inference's control path, counted by a counting
//! global allocator: `Controller::step` (image into the input tensor, π_θn and π_θr, π_s, the
//! decision) in the self-supervised mode, on frames of the quick preset's 336×188. libtorch's
//! own C++ allocations do not go through Rust's allocator and are not counted; what the tch
//! wrapper allocates on the Rust side is (it is reported separately from ours).

// Test code: a failed unwrap is a failed test, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use ms3l_learn::nets::Arch;
use ms3l_learn::policy::Policy;
use ms3l_policy::control::{Controller, Observation};
use ms3l_policy::profile::Profile;
use ms3l_schemas::{BaseState, ControlMode};

#[global_allocator]
static ALLOCATOR: ms3l_runtime::alloc_count::CountingAllocator =
    ms3l_runtime::alloc_count::CountingAllocator;

use ms3l_runtime::alloc_count::count;

#[test]
fn the_control_step_allocates_nothing_per_frame() {
    tch::set_num_threads(1);
    let profile = Profile::load("quick").unwrap();
    tch::manual_seed(3);
    let policy = Policy::new(Arch::Code, profile.train.input, tch::Device::Cpu);
    let mut controller =
        Controller::new(profile.control, ControlMode::SelfSupervised, Some(policy));
    let (w, h) = (336usize, 188usize);
    let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 31 % 251) as u8).collect();
    let depth: Vec<f32> = (0..w * h).map(|i| 0.5 + (i % 97) as f32 * 0.05).collect();
    let obs = Observation {
        rgb: &rgb,
        rgb_size: (w, h),
        rgb_stride: w * 3,
        depth: &depth,
        depth_size: (w, h),
        sonar: (Some(1.5), None),
        human: None,
        takeover: false,
        base: BaseState::default(),
    };
    for _ in 0..20 {
        controller.step(&obs).unwrap();
    }
    let frames = 200;
    let mut decided = 0;
    let n = count(|| {
        for _ in 0..frames {
            let out = controller.step(&obs).unwrap();
            decided += usize::from(out.decision.total_us > 0.0);
        }
    });
    assert_eq!(decided, frames);
    assert_eq!(
        n,
        0,
        "{n} Rust heap allocations in {frames} control steps ({:.1} per frame)",
        n as f64 / frames as f64
    );
}
