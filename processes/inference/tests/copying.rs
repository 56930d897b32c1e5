//! The copying transport end to end in one process: a producer thread plays the simulator's
//! `--camera-uds` side (a frame, then its depth map, each a whole socket write) and the control
//! loop reads them with `UdsCamera`. The depth maps are larger than a socket buffer and the
//! loop does not wait for them at all (`depth_wait` zero): a consumer that stopped reading the
//! depth socket after a missed join would leave the producer blocked on the map and itself waiting
//! for the next frame. Every frame must still get its command.

// Test code: a failed unwrap is a failed test, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::{Duration, Instant};

use ms3l_inference::ModelLoader;
use ms3l_inference::control_loop::{ControlLoop, LoopSettings};
use ms3l_inference::copying::UdsCamera;
use ms3l_ipc::topics::{self, Delivery};
use ms3l_ipc::uds::{UdsListener, socket_path};
use ms3l_ipc::{Ipc, ScopedDomain, monotonic_ns};
use ms3l_policy::control::Controller;
use ms3l_policy::profile::Profile;
use ms3l_schemas::*;

#[test]
fn depth_maps_larger_than_the_socket_buffer_never_stall_the_frames() {
    let domain = ScopedDomain::new("ms3l_inference_copying").unwrap();
    let dir = std::env::temp_dir().join(format!("ms3l-copying-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    const FRAMES: u64 = 30;
    let (w, h) = (672u32, 376u32); // depth map: 1 MB, several socket buffers
    let (sent_all, all_sent) = std::sync::mpsc::channel();
    let (release, released) = std::sync::mpsc::channel::<()>();
    let producer = {
        let dir = dir.clone();
        std::thread::spawn(move || {
            let left =
                UdsListener::bind(socket_path(&dir, topics::CAMERA_LEFT.name).unwrap()).unwrap();
            let depth =
                UdsListener::bind(socket_path(&dir, topics::CAMERA_DEPTH.name).unwrap()).unwrap();
            let wait = Duration::from_secs(20);
            let mut left = left.accept(wait, 0).unwrap().expect("the loop connects").sender;
            let mut depth = depth.accept(wait, 0).unwrap().expect("the loop connects").sender;
            // A stall fails the test instead of hanging it.
            left.set_send_timeout(Some(Duration::from_secs(10))).unwrap();
            depth.set_send_timeout(Some(Duration::from_secs(10))).unwrap();
            let rgb = vec![90u8; (w * h * 3) as usize];
            let map = vec![1.5f32; (w * h) as usize];
            for seq in 0..FRAMES {
                let born = Header { stamp_ns: monotonic_ns(), seq, ..Header::default() };
                let image = ImageHeader::packed(born, w, h, ImageEncoding::Rgb8);
                left.set_next_seq(seq);
                let frame = left.send_image(image, &rgb).unwrap().header;
                let mut d = Header { seq, ..born };
                d.derive_from_frame(&frame);
                depth.set_next_seq(seq);
                let image = ImageHeader::packed(d, w, h, ImageEncoding::Depth32F);
                depth.send_image(image, bytemuck::cast_slice(&map)).unwrap();
                std::thread::sleep(Duration::from_millis(5));
            }
            // Every byte is in the sockets; they close (the consumer sees the end) only when the
            // test is done reading.
            sent_all.send(()).unwrap();
            let _ = released.recv();
        })
    };
    let ipc = Ipc::with_config("inference", domain.config().clone()).unwrap();
    let profile = Profile::load("quick").unwrap();
    let controller = Controller::new(profile.control, ControlMode::Sensor, None);
    let loader = ModelLoader::spawn(tch::Device::Cpu).unwrap();
    let settings = LoopSettings { depth_wait: Duration::ZERO, spin: Duration::ZERO };
    let camera = UdsCamera::connect(&dir).unwrap().expect("connected");
    let mut control = ControlLoop::new(&ipc, camera, controller, loader, settings).unwrap();
    let observer = Ipc::with_config("observer", domain.config().clone()).unwrap();
    let decisions = observer.subscriber::<PolicyDecision>(Delivery::Buffered(16)).unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut seen = Vec::new();
    while (seen.len() as u64) < FRAMES && Instant::now() < deadline {
        control.turn().unwrap();
        while let Some((h, _)) = decisions.receive().unwrap() {
            seen.push(h.source_frame().map(|(seq, _)| seq));
        }
    }
    assert_eq!(
        seen,
        (0..FRAMES).map(Some).collect::<Vec<_>>(),
        "every frame decided, in order ({:?})",
        control.counts()
    );
    // The last map may still be on its way: the loop drains it while it waits for a frame.
    while all_sent.try_recv().is_err() {
        assert!(Instant::now() < deadline, "the producer is still blocked sending");
        control.turn().unwrap();
    }
    release.send(()).unwrap();
    producer.join().expect("the producer finished: it was never left blocked");
    let _ = std::fs::remove_dir_all(&dir);
}
