//! What message ports and image ports share: the service type, port errors, counting lost
//! samples, and sleeping on a topic's event.

use std::time::{Duration, Instant};

use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::prelude::*;

use crate::IpcError;
use crate::topics::TopicSpec;

/// The iceoryx2 service flavour every topic uses (inter-process shared memory).
pub(crate) type Svc = ipc::Service;

/// A port operation on `spec` failed.
pub(crate) fn port_err(
    spec: &TopicSpec,
    op: &'static str,
    e: impl std::error::Error + Send + Sync + 'static,
) -> IpcError {
    IpcError::Port { topic: spec.name.to_string(), op, source: Box::new(e) }
}

/// Counts samples a subscriber never saw, from per-publisher sequence gaps. Exact, because every
/// publisher numbers its samples +1 and iceoryx2 delivers each publisher's samples in order.
#[derive(Debug, Default)]
pub(crate) struct SeqGaps {
    last: Vec<(iceoryx2::identifiers::UniquePublisherId, u64)>,
    pub(crate) dropped: u64,
}

impl SeqGaps {
    pub(crate) fn observe(&mut self, origin: iceoryx2::identifiers::UniquePublisherId, seq: u64) {
        match self.last.iter_mut().find(|(id, _)| *id == origin) {
            Some((_, last)) => {
                if seq > *last + 1 {
                    self.dropped += seq - *last - 1;
                }
                *last = seq.max(*last);
            }
            None => self.last.push((origin, seq)),
        }
    }
}

/// Receives, or sleeps on the topic's event until something arrives, `timeout` passes or a signal
/// arrives (then the caller's loop checks `shutdown::requested`).
pub(crate) fn wait_on<T>(
    listener: &Listener<Svc>,
    spec: &TopicSpec,
    timeout: Duration,
    mut receive: impl FnMut() -> Result<Option<T>, IpcError>,
) -> Result<Option<T>, IpcError> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(s) = receive()? {
            return Ok(Some(s));
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(None);
        }
        match listener.timed_wait(|_| {}, left) {
            Ok(_) => {}
            // A signal (SIGTERM, SIGINT) woke the wait: return so the caller sees the request.
            Err(ListenerWaitError::InterruptSignal) => return receive(),
            Err(e) => return Err(port_err(spec, "wait", e)),
        }
    }
}

/// Consumes pending wake-ups, so the next wait sleeps until a new sample.
pub(crate) fn drain_listener(listener: &Listener<Svc>, spec: &TopicSpec) -> Result<(), IpcError> {
    listener.try_wait(|_| {}).map(|_| ()).map_err(|e| port_err(spec, "drain", e))
}
