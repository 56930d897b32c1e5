//! `ms3l-teleop`: the PlayStation gamepad (gilrs, cargo feature `gamepad`, on by default) or the
//! keyboard (`--keyboard`, in this terminal) as `teleop/cmd`, published at `--rate-hz` (50) so
//! the inference process always has a fresh reading. The mapping is in
//! `ms3l_drivers::teleop`. With no gamepad connected, or after it disconnects, the dead-man reads
//! released: the human's sticks stop counting.

use std::io::{IsTerminal, Read};
use std::os::fd::AsRawFd;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use ms3l_drivers::serial::poll_readable;
use ms3l_drivers::teleop::Keyboard;
use ms3l_ipc::{Ipc, Publisher, shutdown};
use ms3l_runtime::heartbeat::Pulse;
use ms3l_schemas::TeleopCmd;

#[derive(Parser)]
#[command(name = "ms3l-teleop", version, about = "Gamepad or keyboard tele-operation")]
struct Args {
    /// Drive with the keyboard in this terminal instead of a gamepad.
    #[arg(long)]
    keyboard: bool,
    /// How often teleop/cmd is published (Hz).
    #[arg(long, default_value_t = 50.0)]
    rate_hz: f64,
}

fn main() -> Result<()> {
    ms3l_runtime::logging::init();
    let args = Args::parse();
    shutdown::install();
    let ipc = Ipc::new("teleop").context("join the iceoryx2 domain")?;
    let mut pulse = Pulse::start(&ipc)?;
    let publisher = ipc.publisher::<TeleopCmd>()?;
    let period = Duration::from_secs_f64(1.0 / args.rate_hz.clamp(1.0, 1000.0));
    tracing::info!(prefix = ipc.config().prefix(), keyboard = args.keyboard, "teleop up");
    if args.keyboard {
        keyboard(&publisher, &mut pulse, period)
    } else {
        gamepad(&publisher, &mut pulse, period)
    }
}

/// Raw terminal input while alive (keys without Enter, no echo); restored on drop.
struct RawTerminal(Option<libc::termios>);

impl RawTerminal {
    fn new() -> Self {
        let fd = std::io::stdin().as_raw_fd();
        if !std::io::stdin().is_terminal() {
            return Self(None);
        }
        let mut t = std::mem::MaybeUninit::<libc::termios>::uninit();
        // SAFETY: tcgetattr fills the struct; it is only used on success.
        unsafe {
            if libc::tcgetattr(fd, t.as_mut_ptr()) != 0 {
                return Self(None);
            }
            let saved = t.assume_init();
            let mut raw = saved;
            libc::cfmakeraw(&mut raw);
            raw.c_oflag |= libc::OPOST; // keep \n → \r\n for the status line
            libc::tcsetattr(fd, libc::TCSANOW, &raw);
            Self(Some(saved))
        }
    }
}

impl Drop for RawTerminal {
    fn drop(&mut self) {
        if let Some(saved) = &self.0 {
            // SAFETY: restoring the attributes read in `new`.
            unsafe { libc::tcsetattr(std::io::stdin().as_raw_fd(), libc::TCSANOW, saved) };
        }
    }
}

fn keyboard(publisher: &Publisher<TeleopCmd>, pulse: &mut Pulse, period: Duration) -> Result<()> {
    let _raw = RawTerminal::new();
    eprintln!(
        "keyboard tele-op: Enter dead-man on/off, w/s faster/slower, a/d left/right, space stop, \
         e e-stop, t take-over, r record, m mode, q quit\r"
    );
    let mut keys = Keyboard::default();
    let stdin_fd = std::io::stdin().as_raw_fd();
    let mut stdin_open = true;
    let mut next = Instant::now();
    let mut shown = String::new();
    while !shutdown::requested() && !keys.quit {
        pulse.beat()?;
        let wait = next.saturating_duration_since(Instant::now()).min(Pulse::max_wait());
        let [ready] = poll_readable([stdin_open.then_some(stdin_fd)], wait)?;
        if ready {
            let mut buf = [0u8; 64];
            match std::io::stdin().lock().read(&mut buf) {
                Ok(0) | Err(_) => stdin_open = false,
                Ok(n) => buf[..n].iter().for_each(|&b| keys.key(b)),
            }
        }
        if Instant::now() >= next {
            next += period;
            publisher.publish_now(&keys.take_cmd())?;
            let status = keys.status();
            if status != shown {
                eprint!("\r{status}   ");
                shown = status;
            }
        }
    }
    // A last command with everything released.
    publisher.publish_now(&TeleopCmd::default())?;
    eprintln!("\r");
    Ok(())
}

#[cfg(feature = "gamepad")]
fn gamepad(publisher: &Publisher<TeleopCmd>, pulse: &mut Pulse, period: Duration) -> Result<()> {
    use gilrs::{Axis, Button, EventType, Gilrs};
    use ms3l_drivers::teleop::PadState;

    let mut gilrs = Gilrs::new().map_err(|e| anyhow::anyhow!("gamepad input (gilrs): {e}"))?;
    let mut active = gilrs.gamepads().next().map(|(id, pad)| {
        tracing::info!(name = pad.name(), "gamepad");
        id
    });
    if active.is_none() {
        tracing::warn!("no gamepad yet: the dead-man reads released until one connects");
    }
    let mut next = Instant::now();
    while !shutdown::requested() {
        pulse.beat()?;
        while let Some(event) = gilrs.next_event() {
            match event.event {
                EventType::Connected => {
                    tracing::info!(name = gilrs.gamepad(event.id).name(), "gamepad connected");
                    active.get_or_insert(event.id);
                }
                EventType::Disconnected if active == Some(event.id) => {
                    tracing::warn!("gamepad disconnected: dead-man released");
                    active = None;
                }
                // The pad the operator touches last is the one that drives.
                EventType::ButtonPressed(..) => active = Some(event.id),
                _ => {}
            }
        }
        let state = match active.map(|id| gilrs.gamepad(id)) {
            Some(pad) if pad.is_connected() => PadState {
                left_y: pad.value(Axis::LeftStickY),
                right_x: pad.value(Axis::RightStickX),
                deadman: pad.is_pressed(Button::LeftTrigger),
                takeover: pad.is_pressed(Button::RightTrigger),
                estop: pad.is_pressed(Button::East),
                record: pad.is_pressed(Button::South),
                mode_next: pad.is_pressed(Button::North),
            },
            _ => PadState::default(),
        };
        publisher.publish_now(&state.to_cmd())?;
        next += period;
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
    publisher.publish_now(&TeleopCmd::default())?;
    Ok(())
}

#[cfg(not(feature = "gamepad"))]
fn gamepad(_: &Publisher<TeleopCmd>, _: &mut Pulse, _: Duration) -> Result<()> {
    anyhow::bail!("built without the `gamepad` feature (gilrs, needs libudev-dev): use --keyboard")
}
