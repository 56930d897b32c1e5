//! The store client and the uplink's journal against a real S3 server on 127.0.0.1 (`moto` in
//! server mode, from `.venv-fleet`) with its IAM policy enforcement on: each robot's credentials
//! may write only its own prefix, refused by the server, not the client; uploads go through a TCP
//! relay the test cuts and restores, and through a restart, with nothing lost or sent twice.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ms3l_fleet::config::{Secret, StoreConfig};
use ms3l_fleet::journal::{self, Journal};
use ms3l_fleet::store::{Store, StoreError};
use ms3l_formats::dataset::{DatasetWriter, EpisodeMeta};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A moto server set up by `tests/fleet/moto_setup.py`; killed when dropped.
struct Moto {
    child: Child,
    port: u16,
    keys: serde_json::Value,
}

impl Moto {
    fn start(robots: &[&str]) -> Self {
        let python = root().join(".venv-fleet/bin/python");
        assert!(python.is_file(), "{} missing: make fleet-venv", python.display());
        let port = free_port();
        // The set-up's calls go unauthenticated: the bucket, then three per robot.
        let setup_calls = 1 + 3 * robots.len();
        let child = Command::new(&python)
            .args(["-m", "moto.server", "-H", "127.0.0.1", "-p", &port.to_string()])
            .env("INITIAL_NO_AUTH_ACTION_COUNT", setup_calls.to_string())
            .stdout(Stdio::null())
            .stderr(
                std::fs::File::create(std::env::temp_dir().join(format!("moto-{port}.log")))
                    .unwrap(),
            )
            .spawn()
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(30);
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(Instant::now() < deadline, "moto did not listen on {port}");
            std::thread::sleep(Duration::from_millis(100));
        }
        let out = Command::new(&python)
            .arg(root().join("tests/fleet/moto_setup.py"))
            .arg(format!("http://127.0.0.1:{port}"))
            .arg("fleet")
            .args(robots)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let keys = serde_json::from_slice(&out.stdout).unwrap();
        Self { child, port, keys }
    }

    fn config(&self, robot: &str, port: u16) -> StoreConfig {
        let k = &self.keys[robot];
        StoreConfig {
            endpoint: format!("http://127.0.0.1:{port}"),
            bucket: "fleet".into(),
            region: "us-east-1".into(),
            access_key: k["access_key"].as_str().unwrap().into(),
            secret_key: Secret::new(k["secret_key"].as_str().unwrap()),
        }
    }
}

impl Drop for Moto {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn each_robot_may_write_only_its_own_prefix_by_the_stores_own_policy() {
    let moto = Moto::start(&["a", "b"]);
    let a = Store::new(&moto.config("a", moto.port)).unwrap();
    let b = Store::new(&moto.config("b", moto.port)).unwrap();
    let bytes = b"an episode".to_vec();
    let sha = ms3l_formats::digest::sha256_hex(&bytes);
    a.put("robots/a/x.mcap", &bytes, &sha).unwrap();
    let info = a.head("robots/a/x.mcap").unwrap().unwrap();
    assert_eq!((info.size, info.sha256.as_deref()), (10, Some(sha.as_str())));
    assert_eq!(a.get("robots/a/x.mcap").unwrap().unwrap(), bytes);
    assert!(a.head("robots/a/none").unwrap().is_none());
    // The server refuses: a's key on b's prefix, b's key reading a's data.
    let e = a.put("robots/b/x.mcap", &bytes, &sha).unwrap_err();
    assert!(matches!(e, StoreError::Denied { .. }), "{e}");
    let e = b.get("robots/a/x.mcap").unwrap_err();
    assert!(matches!(e, StoreError::Denied { .. }), "{e}");
    b.put("robots/b/x.mcap", &bytes, &sha).unwrap();
    // An object whose bytes are not what its digest says is refused when read. (AWS S3 also
    // refuses such a body at the `PUT`, by `x-amz-content-sha256`; moto does not check it.)
    let wrong = ms3l_formats::digest::sha256_hex(b"something else");
    a.put("robots/a/y.mcap", &bytes, &wrong).unwrap();
    let e = a.get("robots/a/y.mcap").unwrap_err();
    assert!(matches!(e, StoreError::Digest { .. }), "{e}");
    // A secret in the wrong hands is not enough: a wrong secret is refused.
    let mut forged = moto.config("a", moto.port);
    forged.secret_key = Secret::new("not-the-secret");
    let e = Store::new(&forged).unwrap().put("robots/a/z", &bytes, &sha).unwrap_err();
    assert!(matches!(e, StoreError::Denied { .. }), "{e}");
}

/// A relay 127.0.0.1:port → moto that can be cut (every connection closed, new ones refused)
/// and restored on the same port.
struct Relay {
    port: u16,
    up: Arc<AtomicBool>,
}

impl Relay {
    fn start(target: u16) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let up = Arc::new(AtomicBool::new(true));
        let flag = up.clone();
        listener.set_nonblocking(true).unwrap();
        std::thread::spawn(move || {
            loop {
                match listener.accept() {
                    Ok((client, _)) if flag.load(Ordering::Relaxed) => {
                        let server = TcpStream::connect(("127.0.0.1", target)).unwrap();
                        for (mut from, mut to) in [
                            (client.try_clone().unwrap(), server.try_clone().unwrap()),
                            (server, client),
                        ] {
                            let flag = flag.clone();
                            from.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
                            std::thread::spawn(move || {
                                let mut buf = [0u8; 65536];
                                while flag.load(Ordering::Relaxed) {
                                    match from.read(&mut buf) {
                                        Ok(0) => break,
                                        Ok(n) => {
                                            if to.write_all(&buf[..n]).is_err() {
                                                break;
                                            }
                                        }
                                        Err(e)
                                            if e.kind() == std::io::ErrorKind::WouldBlock
                                                || e.kind() == std::io::ErrorKind::TimedOut => {}
                                        Err(_) => break,
                                    }
                                }
                                let _ = to.shutdown(std::net::Shutdown::Both);
                            });
                        }
                    }
                    Ok((client, _)) => drop(client),
                    Err(_) => std::thread::sleep(Duration::from_millis(5)),
                }
            }
        });
        Self { port, up }
    }

    fn set(&self, up: bool) {
        self.up.store(up, Ordering::Relaxed);
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Three closed (empty) episodes in `run/datasets/dn-0000`, each with its digest in the index.
fn datasets(dir: &Path) -> PathBuf {
    let datasets = dir.join("datasets");
    let mut w = DatasetWriter::open(&datasets.join("dn-0000")).unwrap();
    for _ in 0..3 {
        let ep = w.begin(EpisodeMeta { mode: "teleop".into(), ..Default::default() }).unwrap();
        w.finish(ep).unwrap();
    }
    datasets
}

#[test]
fn uploads_survive_a_cut_link_and_a_restart_and_nothing_goes_up_twice() {
    let moto = Moto::start(&["a"]);
    let relay = Relay::start(moto.port);
    let dir = std::env::temp_dir().join(format!("ms3l-uplink-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = datasets(&dir);
    let store = Store::new(&moto.config("a", relay.port)).unwrap();
    let direct = Store::new(&moto.config("a", moto.port)).unwrap();

    // The link is down: nothing goes up, nothing is journaled, everything is left for later.
    relay.set(false);
    let mut j = Journal::open(&dir.join("uplink")).unwrap();
    let r = journal::sync(&store, &mut j, &data, "a").unwrap();
    assert_eq!((r.sent, r.left), (0, 3), "{r:?}");
    assert!(j.is_empty());

    // Back up; one episode had gone up before a crash that came before its journal line.
    relay.set(true);
    let first = &journal::pending(&data, "a", &j).unwrap()[0];
    let bytes = std::fs::read(&first.path).unwrap();
    let entry = serde_json::to_vec_pretty(&first.entry).unwrap();
    direct
        .put(&journal::entry_key(&first.key), &entry, &ms3l_formats::digest::sha256_hex(&entry))
        .unwrap();
    direct.put(&first.key, &bytes, first.sha256()).unwrap();
    // The uplink restarts: a fresh journal from the same file.
    drop(j);
    let mut j = Journal::open(&dir.join("uplink")).unwrap();
    let r = journal::sync(&store, &mut j, &data, "a").unwrap();
    assert_eq!((r.sent, r.already_there, r.left), (2, 1, 0), "{r:?}");
    // Everything is up once, verified, and a new pass has nothing to do.
    for up in journal::pending(&data, "a", &Journal::open(&dir.join("nothing")).unwrap()).unwrap() {
        let info = direct.head(&up.key).unwrap().unwrap();
        assert_eq!(info.sha256.as_deref(), Some(up.sha256()));
        let e: serde_json::Value =
            serde_json::from_slice(&direct.get(&journal::entry_key(&up.key)).unwrap().unwrap())
                .unwrap();
        assert_eq!(e["sha256"].as_str(), Some(up.sha256()));
    }
    let mut j = Journal::open(&dir.join("uplink")).unwrap();
    assert_eq!(j.len(), 3);
    let r = journal::sync(&store, &mut j, &data, "a").unwrap();
    assert_eq!((r.sent, r.already_there, r.left), (0, 0, 0), "{r:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}
