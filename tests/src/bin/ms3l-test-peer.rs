//! The other process of ms3l's multi-process tests. Roles:
//! - `echo`: republishes every sample of every topic on `echo/<topic>`, waking on a WaitSet;
//! - `hold`: takes one `camera/left` frame and holds it until killed;
//! - `recv-image`: prints the sequence number and size of the next `camera/left` frame.
//!
//! (The ponger of `ms3l bench ipc` is `ms3l bench ipc-peer`; its test is in `cli/tests/system/`.)
//!
//! Prints `ready` once its ports exist; exits when stdin closes or gets a line.

use std::io::{BufRead, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use ms3l_ipc::topics::{self, Delivery, Message};
use ms3l_ipc::{ImagePublisher, ImageSubscriber, Ipc, Publisher, Subscriber};
use ms3l_schemas::*;
use ms3l_tests::echo_topic;

fn say(line: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

/// Set once stdin closes or carries a line: the parent wants us gone.
fn stop_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = std::io::stdin().lock().read_line(&mut line);
        f.store(true, Ordering::SeqCst);
    });
    flag
}

trait Pump {
    fn listener(&self) -> &Listener<ipc::Service>;
    /// Republishes everything queued; returns how many samples.
    fn pump(&self) -> Result<usize>;
}

struct EchoMessage<M: Message> {
    sub: Subscriber<M>,
    publisher: Publisher<M>,
}

impl<M: Message> Pump for EchoMessage<M> {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.sub.listener()
    }
    fn pump(&self) -> Result<usize> {
        self.sub.drain_events()?;
        let mut n = 0;
        while let Some((header, msg)) = self.sub.receive()? {
            self.publisher.publish(header, &msg)?;
            n += 1;
        }
        Ok(n)
    }
}

struct EchoImage {
    sub: ImageSubscriber,
    publisher: ImagePublisher,
}

impl Pump for EchoImage {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.sub.listener()
    }
    fn pump(&self) -> Result<usize> {
        self.sub.drain_events()?;
        let mut n = 0;
        while let Some(frame) = self.sub.receive()? {
            let h = *frame.header();
            let mut loan = self.publisher.loan(h.header, h.width, h.height, frame.encoding())?;
            // The echo must copy: it is a test fixture, not a pipeline stage.
            loan.pixels_mut().copy_from_slice(frame.pixels());
            loan.send()?;
            n += 1;
        }
        Ok(n)
    }
}

fn echo_message<M: Message>(ipc: &Ipc) -> Result<Box<dyn Pump>> {
    Ok(Box::new(EchoMessage::<M> {
        sub: ipc.subscriber(Delivery::Buffered(M::TOPIC.max_buffer))?,
        publisher: ipc.publisher_on(echo_topic(M::TOPIC))?,
    }))
}

fn echo(max_image_bytes: usize) -> Result<()> {
    let stop = stop_flag();
    let ipc = Ipc::new("test-echo")?;
    let mut pumps: Vec<Box<dyn Pump>> = vec![
        echo_message::<UltrasonicRanges>(&ipc)?,
        echo_message::<BaseState>(&ipc)?,
        echo_message::<BaseCmd>(&ipc)?,
        echo_message::<TeleopCmd>(&ipc)?,
        echo_message::<PolicyDecision>(&ipc)?,
        echo_message::<ModelAnnounce>(&ipc)?,
        echo_message::<TrainerStatus>(&ipc)?,
        echo_message::<SimTruth>(&ipc)?,
        echo_message::<RunControl>(&ipc)?,
        echo_message::<RecorderStatus>(&ipc)?,
    ];
    for spec in topics::IMAGE_TOPICS {
        pumps.push(Box::new(EchoImage {
            sub: ipc.image_subscriber(spec, Delivery::Buffered(spec.max_buffer))?,
            publisher: ipc.image_publisher(echo_topic(spec), max_image_bytes)?,
        }));
    }
    let pumps = pumps;
    let waitset = ipc.waitset()?;
    let guards = pumps
        .iter()
        .map(|p| waitset.attach_notification(p.listener()))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| anyhow::anyhow!("attach to waitset: {e:?}"))?;
    say("ready");
    let mut failure = None;
    while !stop.load(Ordering::SeqCst) && failure.is_none() {
        waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    for (guard, pump) in guards.iter().zip(pumps.iter()) {
                        if id.has_event_from(guard)
                            && let Err(e) = pump.pump()
                        {
                            failure = Some(e);
                            return CallbackProgression::Stop;
                        }
                    }
                    CallbackProgression::Continue
                },
                Duration::from_millis(50),
            )
            .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    }
    drop(guards);
    match failure {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

fn hold() -> Result<()> {
    let ipc = Ipc::new("test-hold")?;
    let sub = ipc.image_subscriber(topics::CAMERA_LEFT, Delivery::Buffered(1))?;
    say("ready");
    let frame = sub.wait(Duration::from_secs(20))?.context("no frame to hold")?;
    say(&format!("holding {}", frame.header().header.seq));
    // Keep the sample borrowed until the parent kills us.
    let mut line = String::new();
    let _ = std::io::stdin().lock().read_line(&mut line);
    drop(frame);
    Ok(())
}

fn recv_image() -> Result<()> {
    let ipc = Ipc::new("test-recv")?;
    let sub = ipc.image_subscriber(topics::CAMERA_LEFT, Delivery::LatestWins)?;
    say("ready");
    let frame = sub.wait(Duration::from_secs(20))?.context("no frame arrived")?;
    say(&format!("got {} {}", frame.header().header.seq, frame.pixels().len()));
    Ok(())
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("echo") => {
            let max = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(1280 * 720 * 4);
            echo(max)
        }
        Some("hold") => hold(),
        Some("recv-image") => recv_image(),
        other => bail!("unknown role {other:?}; use echo | hold | recv-image"),
    }
}
