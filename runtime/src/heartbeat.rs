//! Liveness: each process's main loop calls [`Pulse::beat`] on every turn; at most every
//! [`Heartbeat::PERIOD_MS`] / 2 it publishes `health/heartbeat` with its pid, so the launcher can
//! tell a hung process (SIGSTOP, a deadlock, a loop stuck in a call) from a working one. The beat
//! must come from the loop that does the work: a thread of its own would keep beating for a
//! deadlocked loop.

use std::time::{Duration, Instant};

use ms3l_ipc::{Ipc, IpcError, Publisher};
use ms3l_schemas::Heartbeat;

/// The main loop's heartbeat publisher.
pub struct Pulse {
    publisher: Publisher<Heartbeat>,
    beat: Heartbeat,
    last: Option<Instant>,
    every: Duration,
}

impl Pulse {
    /// Joins `health/heartbeat`, without beating: the first beat comes from the first turn of
    /// the main loop, so the launcher counts the heartbeat timeout from the moment the process
    /// works, and what it does before (opening its topics and devices) falls under its start-up
    /// limit instead.
    pub fn start(ipc: &Ipc) -> Result<Self, IpcError> {
        Ok(Self {
            publisher: ipc.publisher::<Heartbeat>()?,
            beat: Heartbeat { pid: std::process::id(), beat: 0 },
            last: None,
            // Twice per period, so a loop that wakes late once still beats in time.
            every: Duration::from_millis(Heartbeat::PERIOD_MS / 2),
        })
    }

    /// Publishes a beat unless one went out less than half a period ago. Cheap enough for every
    /// turn of a real-time loop: one clock read, and no allocation when it publishes.
    pub fn beat(&mut self) -> Result<(), IpcError> {
        let now = Instant::now();
        if self.last.is_some_and(|last| now.duration_since(last) < self.every) {
            return Ok(());
        }
        self.publisher.publish_now(&self.beat)?;
        self.beat.beat = self.beat.beat.wrapping_add(1);
        self.last = Some(now);
        Ok(())
    }

    /// The longest a loop that beats may block in one wait: half a period.
    pub fn max_wait() -> Duration {
        Duration::from_millis(Heartbeat::PERIOD_MS / 2)
    }
}
