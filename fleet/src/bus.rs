//! Zenoh between the robots and the remote trainer: presence (a liveliness token per robot) and
//! announcements (small JSON messages). Announcements are hints that something new is in the
//! store; the store stays the record, so a message missed while a link was down costs only the
//! time until the next look at the store.
//!
//! Key expressions:
//! ```text
//! ms3l/<robot>/alive      liveliness token while the robot's uplink runs
//! ms3l/<robot>/uploaded   one episode is up (UploadedMsg)
//! ms3l/<robot>/closed     an iteration's data is complete in the store (ClosedIteration)
//! ms3l/<robot>/model      the robot installed, refused or rolled back a model (RobotModelMsg)
//! ms3l/fleet/model        the trainer stored a model, rolled out or not (ModelManifest)
//! ```

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::Duration;

use zenoh::Wait;

/// Where this process joins Zenoh: a native Zenoh configuration file (JSON5, for TLS, a router,
/// credentials), then these flags on top of it; the flags of every process on Zenoh
/// (`#[command(flatten)]`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct BusFlags {
    /// A Zenoh configuration file (JSON5: TLS, a router, credentials).
    #[arg(long = "zenoh-config")]
    pub config: Option<PathBuf>,
    /// Zenoh mode: peer (default), client or router.
    #[arg(long = "zenoh-mode")]
    pub mode: Option<String>,
    /// A Zenoh endpoint to connect to (repeatable), e.g. `tcp/10.0.0.5:7447`; turns multicast
    /// scouting off.
    #[arg(long = "zenoh-connect")]
    pub connect: Vec<String>,
    /// A Zenoh endpoint to listen on (repeatable), e.g. `tcp/0.0.0.0:7447`.
    #[arg(long = "zenoh-listen")]
    pub listen: Vec<String>,
}

/// A Zenoh operation failed.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The configuration is not valid.
    #[error("Zenoh configuration: {0}")]
    Config(String),
    /// The session could not be opened (an endpoint that cannot be listened on, a bad certificate).
    #[error("opening the Zenoh session: {0}")]
    Open(String),
    /// Declaring or publishing failed.
    #[error("Zenoh on {key}: {why}")]
    Op {
        /// The key expression.
        key: String,
        /// Why.
        why: String,
    },
}

fn op(key: &str) -> impl Fn(zenoh::Error) -> BusError + '_ {
    move |e| BusError::Op { key: key.into(), why: e.to_string() }
}

/// The key a robot's liveliness token is declared on.
pub fn alive_key(robot: &str) -> String {
    format!("ms3l/{robot}/alive")
}
/// A robot's upload announcements.
pub fn uploaded_key(robot: &str) -> String {
    format!("ms3l/{robot}/uploaded")
}
/// A robot's closed-iteration announcements.
pub fn closed_key(robot: &str) -> String {
    format!("ms3l/{robot}/closed")
}
/// A robot's model reports.
pub fn robot_model_key(robot: &str) -> String {
    format!("ms3l/{robot}/model")
}
/// The trainer's model announcements.
pub const FLEET_MODEL: &str = "ms3l/fleet/model";

/// The Zenoh configuration `flags` describe. Explicit endpoints turn multicast scouting off, so a
/// robot finds exactly what it was told to (a lab network, a test on 127.0.0.1).
pub fn config(flags: &BusFlags) -> Result<zenoh::Config, BusError> {
    let mut c = match &flags.config {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| BusError::Config(format!("{}: {e}", path.display())))?,
        None => zenoh::Config::default(),
    };
    let set = |c: &mut zenoh::Config, key: &str, value: String| {
        c.insert_json5(key, &value).map_err(|e| BusError::Config(format!("{key} = {value}: {e}")))
    };
    if let Some(mode) = &flags.mode {
        if !["peer", "client", "router"].contains(&mode.as_str()) {
            return Err(BusError::Config(format!(
                "mode {mode:?}: expected peer, client or router"
            )));
        }
        set(&mut c, "mode", format!("{mode:?}"))?;
    }
    let list = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    if !flags.connect.is_empty() {
        set(&mut c, "connect/endpoints", list(&flags.connect))?;
    }
    if !flags.listen.is_empty() {
        set(&mut c, "listen/endpoints", list(&flags.listen))?;
    }
    if !flags.connect.is_empty() || !flags.listen.is_empty() {
        set(&mut c, "scouting/multicast/enabled", "false".into())?;
    }
    Ok(c)
}

/// An open Zenoh session.
pub struct Bus {
    session: zenoh::Session,
}

/// A subscription to announcements.
pub struct Announcements {
    sub: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
}

impl Announcements {
    /// The next message within `timeout`: its key and its JSON decoded as `T`. A message that is
    /// not a `T` is logged and skipped (an older or newer peer), never an error.
    pub fn recv<T: serde::de::DeserializeOwned>(&self, timeout: Duration) -> Option<(String, T)> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            let sample = self.sub.recv_timeout(left).ok().flatten()?;
            let key = sample.key_expr().as_str().to_string();
            match serde_json::from_slice::<T>(&sample.payload().to_bytes()) {
                Ok(v) => return Some((key, v)),
                Err(e) => tracing::warn!(key, "announcement not understood, skipped: {e}"),
            }
        }
    }

    /// Every message waiting now.
    pub fn drain<T: serde::de::DeserializeOwned>(&self) -> Vec<(String, T)> {
        std::iter::from_fn(|| self.recv(Duration::ZERO)).collect()
    }
}

/// A held liveliness token: the robot is present while it lives (and while the session's link
/// does: Zenoh withdraws it when the peer is gone).
pub struct Presence {
    _token: zenoh::liveliness::LivelinessToken,
}

impl Bus {
    /// Opens a session as `flags` say.
    pub fn open(flags: &BusFlags) -> Result<Self, BusError> {
        let config = config(flags)?;
        let session = zenoh::open(config).wait().map_err(|e| BusError::Open(e.to_string()))?;
        Ok(Self { session })
    }

    /// Publishes `msg` as JSON on `key`.
    pub fn announce<T: serde::Serialize>(&self, key: &str, msg: &T) -> Result<(), BusError> {
        let bytes = serde_json::to_vec(msg)
            .map_err(|e| BusError::Op { key: key.into(), why: e.to_string() })?;
        self.session.put(key, bytes).wait().map_err(op(key))
    }

    /// Subscribes to `key_expr` (wildcards allowed, e.g. `ms3l/*/closed`).
    pub fn subscribe(&self, key_expr: &str) -> Result<Announcements, BusError> {
        let sub = self.session.declare_subscriber(key_expr).wait().map_err(op(key_expr))?;
        Ok(Announcements { sub })
    }

    /// Declares `robot` present until the returned token is dropped.
    pub fn declare_present(&self, robot: &str) -> Result<Presence, BusError> {
        let key = alive_key(robot);
        let token = self.session.liveliness().declare_token(&key).wait().map_err(op(&key))?;
        Ok(Presence { _token: token })
    }

    /// The robots whose liveliness token is up, asking for at most `timeout`.
    pub fn present_robots(&self, timeout: Duration) -> Result<BTreeSet<String>, BusError> {
        let key = "ms3l/*/alive";
        let replies =
            self.session.liveliness().get(key).timeout(timeout).wait().map_err(op(key))?;
        let mut out = BTreeSet::new();
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result()
                && let Some(robot) = robot_of(sample.key_expr().as_str())
            {
                out.insert(robot.to_string());
            }
        }
        Ok(out)
    }
}

/// The robot named in a `ms3l/<robot>/…` key.
pub fn robot_of(key: &str) -> Option<&str> {
    key.strip_prefix("ms3l/")?.split('/').next().filter(|r| !r.is_empty() && *r != "fleet")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_name_their_robot_and_endpoints_turn_multicast_off() {
        assert_eq!(robot_of(&closed_key("a")), Some("a"));
        assert_eq!(robot_of(FLEET_MODEL), None);
        let flags = BusFlags {
            mode: Some("client".into()),
            connect: vec!["tcp/127.0.0.1:7447".into()],
            ..Default::default()
        };
        let c = config(&flags).unwrap();
        assert_eq!(c.get_json("mode").unwrap(), "\"client\"");
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert!(c.get_json("connect/endpoints").unwrap().contains("tcp/127.0.0.1:7447"));
        let bad = BusFlags { mode: Some("server".into()), ..Default::default() };
        assert!(config(&bad).unwrap_err().to_string().contains("peer, client or router"));
    }

    #[test]
    fn announcements_and_presence_cross_two_sessions_on_loopback() {
        let port = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
            l.local_addr().unwrap().port()
        };
        let trainer = Bus::open(&BusFlags {
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            ..Default::default()
        })
        .unwrap();
        let closed = trainer.subscribe("ms3l/*/closed").unwrap();
        let robot = Bus::open(&BusFlags {
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            ..Default::default()
        })
        .unwrap();
        let presence = robot.declare_present("a").unwrap();
        // Links come up asynchronously: wait for the token before announcing.
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        while trainer.present_robots(Duration::from_millis(300)).unwrap().is_empty() {
            assert!(std::time::Instant::now() < deadline, "robot never present");
        }
        robot.announce(&closed_key("a"), &serde_json::json!({"iteration": 3})).unwrap();
        let (key, v) = closed.recv::<serde_json::Value>(Duration::from_secs(5)).unwrap();
        assert_eq!((key.as_str(), v["iteration"].as_u64()), ("ms3l/a/closed", Some(3)));
        drop(presence);
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        while !trainer.present_robots(Duration::from_millis(300)).unwrap().is_empty() {
            assert!(std::time::Instant::now() < deadline, "token never withdrawn");
        }
    }

    /// A CA and a certificate for 127.0.0.1 signed by it, made by the `openssl` command.
    fn certificates(dir: &std::path::Path) {
        let run = |args: &[&str]| {
            let out = std::process::Command::new("openssl").args(args).current_dir(dir).output();
            let out = out.expect("the openssl command (Debian package openssl)");
            assert!(
                out.status.success(),
                "openssl {args:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        };
        std::fs::write(dir.join("san.cnf"), "subjectAltName=IP:127.0.0.1,DNS:localhost\n").unwrap();
        run(&[
            "req",
            "-x509",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-days",
            "2",
            "-subj",
            "/CN=ms3l test CA",
            "-keyout",
            "ca-key.pem",
            "-out",
            "ca.pem",
        ]);
        run(&[
            "req",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-subj",
            "/CN=localhost",
            "-keyout",
            "key.pem",
            "-out",
            "req.pem",
        ]);
        run(&[
            "x509",
            "-req",
            "-in",
            "req.pem",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca-key.pem",
            "-CAcreateserial",
            "-days",
            "2",
            "-extfile",
            "san.cnf",
            "-out",
            "cert.pem",
        ]);
    }

    #[test]
    fn announcements_cross_a_tls_link_and_a_wrong_ca_gets_nothing() {
        let dir = std::env::temp_dir().join(format!("ms3l-zenoh-tls-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        certificates(&dir);
        let port = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
            l.local_addr().unwrap().port()
        };
        let file = |name: &str, text: String| {
            let path = dir.join(name);
            std::fs::write(&path, text).unwrap();
            Some(path)
        };
        let listen = file(
            "listen.json5",
            format!(
                r#"{{ mode: "peer", listen: {{ endpoints: ["tls/127.0.0.1:{port}"] }},
                   scouting: {{ multicast: {{ enabled: false }} }},
                   transport: {{ link: {{ tls: {{ listen_certificate: "{d}/cert.pem",
                                                 listen_private_key: "{d}/key.pem" }} }} }} }}"#,
                d = dir.display()
            ),
        );
        let connect = |ca: &str| {
            format!(
                r#"{{ mode: "client", connect: {{ endpoints: ["tls/localhost:{port}"] }},
                   transport: {{ link: {{ tls: {{ root_ca_certificate: "{d}/{ca}" }} }} }} }}"#,
                d = dir.display()
            )
        };
        let trainer = Bus::open(&BusFlags { config: listen, ..Default::default() }).unwrap();
        let sub = trainer.subscribe("ms3l/*/closed").unwrap();
        let robot = Bus::open(&BusFlags {
            config: file("robot.json5", connect("ca.pem")),
            ..Default::default()
        })
        .unwrap();
        let _present = robot.declare_present("a").unwrap();
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        while trainer.present_robots(Duration::from_millis(300)).unwrap().is_empty() {
            assert!(std::time::Instant::now() < deadline, "robot never present over TLS");
        }
        robot.announce(&closed_key("a"), &serde_json::json!({"iteration": 1})).unwrap();
        assert!(sub.recv::<serde_json::Value>(Duration::from_secs(5)).is_some());
        // A client that trusts another CA cannot connect (a client without a link fails to open).
        certificates(&dir);
        let other_ca = file("other.json5", connect("ca.pem"));
        assert!(
            Bus::open(&BusFlags { config: other_ca, ..Default::default() }).is_err(),
            "a client trusting another CA connected"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
