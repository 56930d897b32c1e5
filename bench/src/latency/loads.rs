//! The load beside the measured chain in the `trainer` and `visualizer` variants: a driver that
//! keeps the trainer training, and a Foxglove client that reads everything the visualizer sends.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use ms3l_ipc::topics::Delivery;
use ms3l_ipc::{Ipc, IpcConfig};

/// Keeps the trainer busy: asks for iteration 0's training at once and again whenever it has
/// announced (or failed) a model, until `stop`.
pub(super) fn keep_training(
    prefix: String,
    run_dir: PathBuf,
    stop: Arc<AtomicBool>,
) -> Result<u32> {
    use ms3l_schemas::{FixedPath, ModelAnnounce, RunCommand, RunControl, TrainerStatus};
    let ipc = Ipc::with_config("bench-latency-trainer", IpcConfig::with_prefix(&prefix)?)?;
    let control = ipc.publisher::<RunControl>()?;
    let models = ipc.subscriber::<ModelAnnounce>(Delivery::Buffered(4))?;
    let status = ipc.subscriber::<TrainerStatus>(Delivery::LatestWins)?;
    let root = run_dir.to_str().context("run folder is not UTF-8")?;
    let closed = RunControl {
        command: RunCommand::DatasetClosed.raw(),
        dataset: FixedPath::new(root)?,
        ..Default::default()
    };
    // Asked once the trainer is up (its first status), so the request is not published to no one.
    while status.wait(Duration::from_millis(100))?.is_none() {
        if stop.load(Ordering::Relaxed) {
            return Ok(0);
        }
    }
    control.publish_now(&closed)?;
    let mut requests = 1;
    while !stop.load(Ordering::Relaxed) {
        if models.wait(Duration::from_millis(100))?.is_some()
            || status
                .receive()?
                .is_some_and(|(_, s)| s.phase == ms3l_schemas::TrainerPhase::Failed.raw())
        {
            control.publish_now(&closed)?;
            requests += 1;
        }
    }
    Ok(requests)
}

/// A free TCP port on the loopback (the OS picks it; it is released for the visualizer to take).
pub(super) fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("find a free port")?;
    Ok(l.local_addr()?.port())
}

/// The Foxglove client of the visualizer variant: connects (retrying while the visualizer
/// starts), subscribes to every advertised channel and reads everything until `stop`. Returns the
/// messages and bytes received.
pub(super) fn watch_visualizer(port: u16, stop: Arc<AtomicBool>) -> Result<(u64, u64)> {
    use tungstenite::Message;
    use tungstenite::client::IntoClientRequest;
    let deadline = Instant::now() + Duration::from_secs(30);
    let stream = loop {
        match std::net::TcpStream::connect(("127.0.0.1", port)) {
            Ok(s) => break s,
            Err(_) if Instant::now() < deadline && !stop.load(Ordering::Relaxed) => {
                std::thread::sleep(Duration::from_millis(100))
            }
            Err(e) => return Err(e).context("connect to the visualizer"),
        }
    };
    let mut request = format!("ws://127.0.0.1:{port}").into_client_request()?;
    request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse()?);
    let (mut ws, _) = tungstenite::client(request, stream)
        .map_err(|e| anyhow::anyhow!("WebSocket handshake with the visualizer: {e}"))?;
    ws.get_ref().set_read_timeout(Some(Duration::from_millis(50)))?;
    let (mut messages, mut bytes, mut next_id) = (0u64, 0u64, 1u64);
    while !stop.load(Ordering::Relaxed) {
        match ws.read() {
            Ok(Message::Text(text)) => {
                let v: serde_json::Value = serde_json::from_str(&text)?;
                if v["op"] == "advertise" {
                    let subs: Vec<_> = v["channels"]
                        .as_array()
                        .into_iter()
                        .flatten()
                        .map(|c| {
                            next_id += 1;
                            serde_json::json!({"id": next_id, "channelId": c["id"]})
                        })
                        .collect();
                    let sub = serde_json::json!({"op": "subscribe", "subscriptions": subs});
                    ws.send(Message::text(sub.to_string()))?;
                }
            }
            Ok(Message::Binary(data)) => {
                messages += 1;
                bytes += data.len() as u64;
            }
            Ok(_) => {}
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) => return Err(e).context("read from the visualizer"),
        }
    }
    // A proper close, so the server does not log a reset.
    let _ = ws.close(None);
    let _ = ws.flush();
    Ok((messages, bytes))
}
