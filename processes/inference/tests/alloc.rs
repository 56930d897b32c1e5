//! Heap allocations per frame in inference's whole loop, counted by a counting
//! global allocator around `ControlLoop::turn`: the camera frame taken from real shared memory,
//! the side topics drained (tele-op, sonar, base state), the depth map joined, the control step in
//! the self-supervised mode with both networks, `base/cmd` and `policy/decision` published. The
//! producer's publishing runs outside the count. libtorch's own C++ allocations do not go through
//! Rust's allocator and are not counted. iceoryx2 0.10's own are: every loan of a sample boxes
//! its shared state in an `Rc` (48 B, `SampleMutUninit::new`, sample_mut_uninit.rs:327), one per
//! message published; the test measures that apart and allows exactly that, nothing of ours.

// Test code: a failed unwrap is a failed test, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use ms3l_inference::ModelLoader;
use ms3l_inference::camera::ShmCamera;
use ms3l_inference::control_loop::{ControlLoop, LoopSettings};
use ms3l_ipc::topics::{self, Delivery};
use ms3l_ipc::{Ipc, ScopedDomain, monotonic_ns};
use ms3l_learn::nets::Arch;
use ms3l_learn::policy::Policy;
use ms3l_policy::control::Controller;
use ms3l_policy::profile::Profile;
use ms3l_runtime::alloc_count::{CountingAllocator, count};
use ms3l_schemas::*;

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[test]
fn a_turn_of_the_control_loop_allocates_nothing_of_its_own_per_frame() {
    tch::set_num_threads(1);
    let domain = ScopedDomain::new("ms3l_inference_alloc").unwrap();
    let ipc = Ipc::with_config("inference", domain.config().clone()).unwrap();
    let profile = Profile::load("quick").unwrap();
    tch::manual_seed(5);
    let policy = Policy::new(Arch::Code, profile.train.input, tch::Device::Cpu);
    let controller = Controller::new(profile.control, ControlMode::SelfSupervised, Some(policy));
    let loader = ModelLoader::spawn(tch::Device::Cpu).unwrap();
    let settings = LoopSettings { depth_wait: Duration::from_millis(50), spin: Duration::ZERO };
    let camera = ShmCamera::new(&ipc).unwrap();
    let mut control = ControlLoop::new(&ipc, camera, controller, loader, settings).unwrap();

    // The producer: the simulator's topics, in another node of the same domain.
    let sim = Ipc::with_config("sim", domain.config().clone()).unwrap();
    let (w, h) = (336u32, 188u32);
    let left = sim.image_publisher(topics::CAMERA_LEFT, (w * h * 3) as usize).unwrap();
    let depth = sim.image_publisher(topics::CAMERA_DEPTH, (w * h * 4) as usize).unwrap();
    let sonar = sim.publisher::<UltrasonicRanges>().unwrap();
    let teleop = sim.publisher::<TeleopCmd>().unwrap();
    let base = sim.publisher::<BaseState>().unwrap();
    let cmds = sim.subscriber::<BaseCmd>(Delivery::Buffered(4)).unwrap();
    let mut frame_no = 0u64;
    let mut publish = || {
        let born = Header { stamp_ns: monotonic_ns(), ..Header::default() };
        let ranges = UltrasonicRanges {
            left_m: 1.5,
            right_m: 2.0,
            left_status: RangeStatus::Ok.raw(),
            right_status: RangeStatus::Ok.raw(),
            ..Default::default()
        };
        sonar.publish(born, &ranges).unwrap();
        teleop.publish(born, &TeleopCmd::default()).unwrap();
        base.publish(born, &BaseState::default()).unwrap();
        let mut image = left.loan(born, w, h, ImageEncoding::Rgb8).unwrap();
        for (i, p) in image.pixels_mut().iter_mut().enumerate() {
            *p = ((i as u64 * 31 + frame_no) % 251) as u8;
        }
        let frame = image.send().unwrap().header;
        let mut map = depth.loan(born, w, h, ImageEncoding::Depth32F).unwrap();
        map.depth_mut().iter_mut().enumerate().for_each(|(i, d)| *d = 0.5 + (i % 97) as f32 * 0.05);
        map.header_mut().header.derive_from_frame(&frame);
        map.send().unwrap();
        frame_no += 1;
    };

    // Warm-up: first frames build the resize tables, register log call sites, connect ports.
    for _ in 0..20 {
        publish();
        assert!(control.turn().unwrap(), "a command for every frame");
    }
    let frames = 100;
    let mut allocations = 0;
    let mut commanded = 0;
    for _ in 0..frames {
        publish();
        allocations += count(|| commanded += usize::from(control.turn().unwrap()));
    }
    assert_eq!(commanded, frames);
    let mut received = 0;
    while cmds.receive().unwrap().is_some() {
        received += 1;
    }
    assert!(received >= 4, "base/cmd went out ({received} in the queue)");
    let counts = control.counts();
    assert_eq!((counts.frames, counts.depth_missing), (120, 0), "{counts:?}");
    // iceoryx2's own, per publish, measured on the producer's port the same way.
    let per_publish = count(|| {
        teleop.publish(Header::default(), &TeleopCmd::default()).unwrap();
    });
    assert!(per_publish <= 1, "iceoryx2 publish: {per_publish} allocations");
    let publishes_per_turn = 2; // base/cmd and policy/decision
    let ours = allocations as i64 - (frames * publishes_per_turn) as i64 * per_publish as i64;
    assert_eq!(
        ours,
        0,
        "{allocations} Rust heap allocations in {frames} turns ({:.2} per frame), of which \
         iceoryx2's loans account for {} per frame",
        allocations as f64 / frames as f64,
        publishes_per_turn as u64 * per_publish
    );
}
