//! Multi-process tests of the iceoryx2 transport: every test runs in its own prefix, so they run
//! in parallel with each other and with a launched pipeline.

// Test code: a failed unwrap is a failed test, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use ms3l_ipc::ScopedDomain;
use ms3l_ipc::topics::{self, Delivery, Message};
use ms3l_ipc::{Ipc, Subscriber};
use ms3l_schemas::*;
use ms3l_tests::{Peer, all_topics, echo_topic};

const PEER: &str = env!("CARGO_BIN_EXE_ms3l-test-peer");
const WAIT: Duration = Duration::from_secs(10);

/// Deterministic pseudo-random bytes, so a mismatch shows up in any field.
fn fill<T: bytemuck::Pod>(seed: u64) -> T {
    let mut v = <T as bytemuck::Zeroable>::zeroed();
    let mut x = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    for b in bytemuck::bytes_of_mut(&mut v) {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        *b = x as u8;
    }
    v
}

fn header(seed: u64) -> Header {
    let mut h: Header = fill(seed);
    h.seq = 0; // assigned by the publisher
    h
}

/// Publishes `msg` and checks the echo from the other process is bit-identical.
fn round_trip<M: Message + PartialEq>(ipc: &Ipc, echo: &Subscriber<M>, seed: u64) {
    let msg: M = fill(seed);
    let publisher = ipc.publisher::<M>().unwrap();
    let sent = publisher.publish(header(seed + 1), &msg).unwrap();
    let (h, back) =
        echo.wait(WAIT).unwrap().unwrap_or_else(|| panic!("no echo on {}", M::TOPIC.name));
    assert_eq!(bytemuck::bytes_of(&back), bytemuck::bytes_of(&msg), "{}", M::TOPIC.name);
    // The echo's publisher numbers its own samples; everything else must be as sent.
    assert_eq!(Header { seq: 0, ..h }, Header { seq: 0, ..sent }, "{}", M::TOPIC.name);
}

fn echo_sub<M: Message>(ipc: &Ipc) -> Subscriber<M> {
    ipc.subscriber_on(echo_topic(M::TOPIC), Delivery::Buffered(1)).unwrap()
}

#[test]
fn every_message_type_round_trips_between_processes() {
    let domain = ScopedDomain::new("t_roundtrip").unwrap();
    let ipc = Ipc::with_config("test-main", domain.config().clone()).unwrap();
    // Subscribe to the echoes before the peer exists, so nothing can be missed.
    let e_ranges = echo_sub::<UltrasonicRanges>(&ipc);
    let e_state = echo_sub::<BaseState>(&ipc);
    let e_cmd = echo_sub::<BaseCmd>(&ipc);
    let e_teleop = echo_sub::<TeleopCmd>(&ipc);
    let e_decision = echo_sub::<PolicyDecision>(&ipc);
    let e_model = echo_sub::<ModelAnnounce>(&ipc);
    let e_status = echo_sub::<TrainerStatus>(&ipc);
    let e_truth = echo_sub::<SimTruth>(&ipc);
    let e_control = echo_sub::<RunControl>(&ipc);
    let e_recorder = echo_sub::<RecorderStatus>(&ipc);
    let e_left =
        ipc.image_subscriber(echo_topic(topics::CAMERA_LEFT), Delivery::Buffered(1)).unwrap();
    let e_depth =
        ipc.image_subscriber(echo_topic(topics::CAMERA_DEPTH), Delivery::Buffered(1)).unwrap();
    let peer = Peer::spawn(PEER, "echo", domain.config(), &[]).unwrap();

    round_trip(&ipc, &e_ranges, 1);
    round_trip(&ipc, &e_state, 2);
    round_trip(&ipc, &e_cmd, 3);
    round_trip(&ipc, &e_teleop, 4);
    round_trip(&ipc, &e_decision, 5);
    round_trip(&ipc, &e_model, 6);
    round_trip(&ipc, &e_status, 7);
    round_trip(&ipc, &e_truth, 8);
    round_trip(&ipc, &e_control, 9);
    round_trip(&ipc, &e_recorder, 10);

    // An RGB frame written in place, and a depth map with NaN holes.
    let (w, h) = (672u32, 376u32);
    let left = ipc.image_publisher(topics::CAMERA_LEFT, (w * h * 3) as usize).unwrap();
    let mut loan = left.loan(header(9), w, h, ImageEncoding::Rgb8).unwrap();
    for (i, px) in loan.pixels_mut().iter_mut().enumerate() {
        *px = (i * 31 % 251) as u8;
    }
    let sent = loan.send().unwrap();
    let frame = e_left.wait(WAIT).unwrap().expect("echoed frame");
    assert_eq!(frame.header().width, w);
    assert_eq!(frame.header().height, h);
    assert_eq!(frame.header().stride_bytes, w * 3);
    assert_eq!(frame.encoding(), ImageEncoding::Rgb8);
    assert_eq!(Header { seq: 0, ..frame.header().header }, Header { seq: 0, ..sent.header });
    assert!(frame.pixels().iter().enumerate().all(|(i, &p)| p == (i * 31 % 251) as u8));

    let depth_pub = ipc.image_publisher(topics::CAMERA_DEPTH, (w * h * 4) as usize).unwrap();
    let mut mark = header(10);
    mark.flags |= Header::HAS_FRAME;
    let mut loan = depth_pub.loan(mark, w, h, ImageEncoding::Depth32F).unwrap();
    for (i, d) in loan.depth_mut().iter_mut().enumerate() {
        *d = if i % 7 == 0 { f32::NAN } else { 0.5 + (i % 1000) as f32 * 0.01 };
    }
    loan.send().unwrap();
    let frame = e_depth.wait(WAIT).unwrap().expect("echoed depth");
    let depth = frame.depth().expect("depth frame");
    assert_eq!(depth.len(), (w * h) as usize);
    for (i, d) in depth.iter().enumerate() {
        if i % 7 == 0 {
            assert!(d.is_nan());
        } else {
            assert_eq!(*d, 0.5 + (i % 1000) as f32 * 0.01);
        }
    }
    assert_eq!(frame.header().header.source_frame(), Some((mark.frame_seq, mark.frame_stamp_ns)));
    drop(frame);
    peer.finish().unwrap();
}

#[test]
fn domains_with_the_same_service_names_do_not_see_each_other() {
    let a = ScopedDomain::new("t_iso_a").unwrap();
    let b = ScopedDomain::new("t_iso_b").unwrap();
    let ipc_a = Ipc::with_config("test-a", a.config().clone()).unwrap();
    let ipc_b = Ipc::with_config("test-b", b.config().clone()).unwrap();
    let echo_a = echo_sub::<BaseCmd>(&ipc_a);
    let echo_b = echo_sub::<BaseCmd>(&ipc_b);
    let peer_a = Peer::spawn(PEER, "echo", a.config(), &[]).unwrap();
    let peer_b = Peer::spawn(PEER, "echo", b.config(), &[]).unwrap();

    let pub_a = ipc_a.publisher::<BaseCmd>().unwrap();
    let pub_b = ipc_b.publisher::<BaseCmd>().unwrap();
    for i in 0..5 {
        pub_a.publish_now(&BaseCmd::new(1.0 + i as f32, 0.0, CommandSource::Nav)).unwrap();
        pub_b.publish_now(&BaseCmd::new(-1.0 - i as f32, 0.0, CommandSource::Human)).unwrap();
        let (_, got_a) = echo_a.wait(WAIT).unwrap().expect("echo in domain a");
        let (_, got_b) = echo_b.wait(WAIT).unwrap().expect("echo in domain b");
        assert_eq!(got_a.linear_mps, 1.0 + i as f32);
        assert_eq!(got_a.source().unwrap(), CommandSource::Nav);
        assert_eq!(got_b.linear_mps, -1.0 - i as f32);
        assert_eq!(got_b.source().unwrap(), CommandSource::Human);
    }
    // Nothing from the other domain is queued behind them.
    assert!(echo_a.receive().unwrap().is_none());
    assert!(echo_b.receive().unwrap().is_none());
    // Each domain lists only its own nodes.
    let nodes_a = ipc_a.live_nodes().unwrap();
    assert!(nodes_a.iter().any(|n| n == "test-a"));
    assert!(!nodes_a.iter().any(|n| n == "test-b"));
    peer_a.finish().unwrap();
    peer_b.finish().unwrap();
}

#[test]
fn a_killed_subscriber_holding_a_frame_does_not_block_the_publisher() {
    let domain = ScopedDomain::new("t_kill").unwrap();
    let ipc = Ipc::with_config("test-camera", domain.config().clone()).unwrap();
    let (w, h) = (672u32, 376u32);
    let camera = ipc.image_publisher(topics::CAMERA_LEFT, (w * h * 3) as usize).unwrap();
    let send = |value: u8| {
        let mut loan = camera
            .loan(
                Header { stamp_ns: ms3l_ipc::monotonic_ns(), ..Header::default() },
                w,
                h,
                ImageEncoding::Rgb8,
            )
            .unwrap();
        loan.pixels_mut().fill(value);
        loan.send().unwrap().header.seq
    };

    let mut holder = Peer::spawn(PEER, "hold", domain.config(), &[]).unwrap();
    send(1);
    let held = holder.expect_line("holding", WAIT).unwrap();
    assert_eq!(held, "0");
    holder.kill_hard().unwrap();

    // The dead process still owns its borrowed frame and its queue slot; the publisher must not
    // care. Send more frames than the whole sample pool holds.
    let pool = topics::CAMERA_LEFT.samples_per_publisher() as u8;
    for i in 0..2 * pool {
        send(i);
    }

    let report = ipc.cleanup_dead_nodes().unwrap();
    assert_eq!(report.dead, 1, "{report:?}");
    assert_eq!(report.cleaned, 1, "{report:?}");
    assert_eq!(report.failed, 0, "{report:?}");
    assert!(!ipc.live_nodes().unwrap().iter().any(|n| n == "test-hold"));
    assert_eq!(ipc.cleanup_dead_nodes().unwrap().dead, 0);

    // A new subscriber attaches and gets fresh frames.
    let mut receiver = Peer::spawn(PEER, "recv-image", domain.config(), &[]).unwrap();
    let seq = send(42);
    let got = receiver.expect_line("got", WAIT).unwrap();
    let mut parts = got.split_whitespace();
    let got_seq: u64 = parts.next().unwrap().parse().unwrap();
    let got_len: usize = parts.next().unwrap().parse().unwrap();
    // With history 1 the receiver may first see the frame before `seq`; never an older one.
    assert!(got_seq + 1 >= seq, "got {got_seq}, last sent {seq}");
    assert_eq!(got_len, (w * h * 3) as usize);
    receiver.finish().unwrap();
}

#[test]
fn latest_wins_sees_only_the_newest_and_buffered_counts_drops_exactly() {
    let domain = ScopedDomain::new("t_qos").unwrap();
    let producer = Ipc::with_config("test-producer", domain.config().clone()).unwrap();
    let consumer = Ipc::with_config("test-consumer", domain.config().clone()).unwrap();
    let publisher = producer.publisher::<BaseState>().unwrap();
    let latest = consumer.subscriber::<BaseState>(Delivery::LatestWins).unwrap();
    let buffered = consumer.subscriber::<BaseState>(Delivery::Buffered(4)).unwrap();
    let state = |x: f64| BaseState { x_m: x, ..BaseState::default() };

    // One sample to establish where each subscriber starts counting.
    publisher.publish_now(&state(0.0)).unwrap();
    assert_eq!(latest.receive().unwrap().unwrap().0.seq, 0);
    assert_eq!(buffered.receive().unwrap().unwrap().0.seq, 0);

    for i in 1..=10 {
        publisher.publish_now(&state(i as f64)).unwrap();
    }
    let (h, s) = latest.receive().unwrap().expect("newest");
    assert_eq!((h.seq, s.x_m), (10, 10.0));
    assert!(latest.receive().unwrap().is_none());
    assert_eq!(latest.dropped(), 9);

    // A queue of 4 keeps 7..=10; 1..=6 were overwritten.
    let got: Vec<u64> =
        std::iter::from_fn(|| buffered.receive().unwrap()).map(|(h, _)| h.seq).collect();
    assert_eq!(got, vec![7, 8, 9, 10]);
    assert_eq!(buffered.dropped(), 6);

    // Keeping up loses nothing more.
    for i in 11..=13 {
        publisher.publish_now(&state(i as f64)).unwrap();
        assert_eq!(buffered.receive().unwrap().unwrap().0.seq, i);
    }
    assert_eq!(buffered.dropped(), 6);
}

#[test]
fn drops_are_counted_per_publisher() {
    let domain = ScopedDomain::new("t_twopub").unwrap();
    let ipc = Ipc::with_config("test-teleop", domain.config().clone()).unwrap();
    let pad = ipc.publisher::<TeleopCmd>().unwrap();
    let expert = ipc.publisher::<TeleopCmd>().unwrap();
    let sub = ipc.subscriber::<TeleopCmd>(Delivery::Buffered(4)).unwrap();
    pad.publish_now(&TeleopCmd::default()).unwrap();
    expert.publish_now(&TeleopCmd::default()).unwrap();
    assert!(sub.receive().unwrap().is_some());
    assert!(sub.receive().unwrap().is_some());
    // Interleaved sequences do not look like gaps; a real gap on one publisher is counted once.
    pad.publish_now(&TeleopCmd::default()).unwrap(); // pad 1
    expert.publish_now(&TeleopCmd::default()).unwrap(); // expert 1
    while sub.receive().unwrap().is_some() {}
    assert_eq!(sub.dropped(), 0);
    for _ in 0..6 {
        pad.publish_now(&TeleopCmd::default()).unwrap(); // pad 2..=7
    }
    while sub.receive().unwrap().is_some() {}
    assert_eq!(sub.dropped(), 2); // pad 2 and 3 overwritten in a queue of 4
}

#[test]
fn a_waitset_wakes_on_the_topic_that_got_data() {
    let domain = ScopedDomain::new("t_waitset").unwrap();
    let ipc = Ipc::with_config("test-ws", domain.config().clone()).unwrap();
    let ranges = ipc.subscriber::<UltrasonicRanges>(Delivery::LatestWins).unwrap();
    let state = ipc.subscriber::<BaseState>(Delivery::LatestWins).unwrap();
    let waitset = ipc.waitset().unwrap();
    let g_ranges = waitset.attach_notification(ranges.listener()).unwrap();
    let g_state = waitset.attach_notification(state.listener()).unwrap();

    let other = Ipc::with_config("test-ws-pub", domain.config().clone()).unwrap();
    let sonar = other.publisher::<UltrasonicRanges>().unwrap();
    sonar
        .publish_now(&UltrasonicRanges { left_m: 1.25, right_m: 2.5, ..Default::default() })
        .unwrap();

    let mut woke = Vec::new();
    waitset
        .wait_and_process_once_with_timeout(
            |id| {
                if id.has_event_from(&g_ranges) {
                    ranges.drain_events().unwrap();
                    woke.push(("ranges", ranges.receive().unwrap().map(|(_, r)| r.left_m)));
                }
                if id.has_event_from(&g_state) {
                    woke.push(("state", None));
                }
                iceoryx2::prelude::CallbackProgression::Continue
            },
            WAIT,
        )
        .unwrap();
    assert_eq!(woke, vec![("ranges", Some(1.25))]);
}

#[test]
fn oversized_frames_and_bad_buffers_are_refused_with_the_topic_named() {
    let domain = ScopedDomain::new("t_limits").unwrap();
    let ipc = Ipc::with_config("test-limits", domain.config().clone()).unwrap();
    let camera = ipc.image_publisher(topics::CAMERA_LEFT, 128 * 128 * 3).unwrap();
    let err = camera.loan(Header::default(), 672, 376, ImageEncoding::Rgb8).err().unwrap();
    let text = err.to_string();
    assert!(text.contains("camera/left") && text.contains("publisher max"), "{text}");
    assert!(camera.loan(Header::default(), 128, 128, ImageEncoding::Rgb8).is_ok());
    let err = ipc
        .subscriber::<BaseCmd>(Delivery::Buffered(topics::BASE_CMD.max_buffer + 1))
        .err()
        .unwrap();
    assert!(err.to_string().contains("base/cmd"), "{err}");
}

#[test]
fn the_prefix_comes_from_the_environment() {
    // A child finds its domain through MS3L_IPC_PREFIX alone (`Peer::spawn` sets nothing else):
    // its node shows up in that domain and not in another one.
    let domain = ScopedDomain::new("t_env").unwrap();
    let elsewhere = ScopedDomain::new("t_env_other").unwrap();
    let ipc = Ipc::with_config("test-env", domain.config().clone()).unwrap();
    let other = Ipc::with_config("test-env-other", elsewhere.config().clone()).unwrap();
    let peer = Peer::spawn(PEER, "echo", domain.config(), &[]).unwrap();
    assert!(ipc.live_nodes().unwrap().iter().any(|n| n == "test-echo"));
    assert!(!other.live_nodes().unwrap().iter().any(|n| n == "test-echo"));
    // And it talks on that domain's services.
    let echo = echo_sub::<BaseCmd>(&ipc);
    let cmd = ipc.publisher::<BaseCmd>().unwrap();
    cmd.publish_now(&BaseCmd::new(0.25, 0.0, CommandSource::Nav)).unwrap();
    let (_, got) = echo.wait(WAIT).unwrap().expect("echo through the child's domain");
    assert_eq!(got.linear_mps, 0.25);
    peer.finish().unwrap();

    // A bad prefix in the environment stops the child with the reason.
    let out = std::process::Command::new(PEER)
        .arg("echo")
        .env(ms3l_ipc::config::PREFIX_ENV, "bad prefix")
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("\"bad prefix\"") && stderr.contains("not allowed"), "{stderr}");
    assert_eq!(all_topics().len(), 12);
}
