//! `ms3l-teleop` publishes `teleop/cmd` into real shared memory: the keyboard mode from keys on
//! its stdin, and the gamepad mode (gilrs) with no gamepad attached, dead-man released.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::io::Write;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use ms3l_ipc::topics::Delivery;
use ms3l_ipc::{Ipc, IpcConfig, Subscriber};
use ms3l_schemas::TeleopCmd;

fn until(sub: &Subscriber<TeleopCmd>, pick: impl Fn(&TeleopCmd) -> bool) -> TeleopCmd {
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        if let Some((_, c)) = sub.wait(Duration::from_millis(50)).unwrap()
            && pick(&c)
        {
            return c;
        }
    }
    panic!("no such teleop/cmd within 10 s");
}

#[test]
fn keyboard_keys_become_teleop_commands() {
    let domain = IpcConfig::unique("t_teleop_kb").unwrap();
    let ipc = Ipc::with_config("test-inference", domain.clone()).unwrap();
    let sub = ipc.subscriber::<TeleopCmd>(Delivery::LatestWins).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_ms3l-teleop"))
        .arg("--keyboard")
        .env(ms3l_ipc::config::PREFIX_ENV, domain.prefix())
        .env("RUST_LOG", "warn")
        .stdin(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let c = until(&sub, |_| true);
    assert_eq!((c.linear, c.deadman), (0.0, 0), "starts released");
    let stdin = child.stdin.as_mut().unwrap();
    stdin.write_all(b"\nwwwa").unwrap();
    stdin.flush().unwrap();
    let c = until(&sub, |c| c.deadman == 1 && c.linear == 0.3);
    assert_eq!(c.angular, 0.1);
    stdin.write_all(b"e").unwrap();
    stdin.flush().unwrap();
    until(&sub, |c| c.buttons & TeleopCmd::BUTTON_ESTOP != 0);
    stdin.write_all(b"q").unwrap();
    stdin.flush().unwrap();
    assert!(child.wait().unwrap().success());
    // Its last word releases everything.
    let (_, last) = sub.receive().unwrap().expect("a final command");
    assert_eq!(last, TeleopCmd::default());
}

#[cfg(feature = "gamepad")]
#[test]
fn the_gamepad_mode_starts_without_a_gamepad_and_holds_the_deadman_released() {
    let domain = IpcConfig::unique("t_teleop_pad").unwrap();
    let ipc = Ipc::with_config("test-inference", domain.clone()).unwrap();
    let sub = ipc.subscriber::<TeleopCmd>(Delivery::Buffered(4)).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_ms3l-teleop"))
        .args(["--rate-hz", "50"])
        .env(ms3l_ipc::config::PREFIX_ENV, domain.prefix())
        .env("RUST_LOG", "error")
        .spawn()
        .unwrap();
    let first = until(&sub, |_| true);
    let t = Instant::now();
    let mut n = 0;
    while t.elapsed() < Duration::from_millis(500) {
        if let Some((_, c)) = sub.wait(Duration::from_millis(50)).unwrap() {
            assert_eq!(c, TeleopCmd::default());
            n += 1;
        }
    }
    assert_eq!(first, TeleopCmd::default());
    assert!((15..=35).contains(&n), "{n} commands in 0.5 s at 50 Hz");
    assert_eq!(kill(Pid::from_raw(child.id() as i32), Signal::SIGTERM), Ok(()));
    assert!(child.wait().unwrap().success());
}
