//! A real S3 server for the fleet tests (`moto` in server mode with its IAM policies enforced,
//! from `.venv-fleet`) and a TCP relay that can cut the link to it.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A moto server set up by `tests/fleet/moto_setup.py`; killed when dropped.
pub struct Moto {
    child: Child,
    /// Its port on 127.0.0.1.
    pub port: u16,
    keys: serde_json::Value,
}

impl Moto {
    /// A moto server for `robots` (and the trainer), set up with their policies.
    pub fn start(robots: &[&str]) -> Self {
        let python = root().join(".venv-fleet/bin/python");
        assert!(python.is_file(), "{} missing: make fleet-venv", python.display());
        let port = free_port();
        // The set-up's calls go unauthenticated: the bucket, then three per robot and three for
        // the trainer.
        let setup_calls = 1 + 3 * (robots.len() + 1);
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

    /// The access key and secret `moto_setup.py` made for `user` (a robot, or `trainer`).
    pub fn keys(&self, user: &str) -> (String, String) {
        let k = &self.keys[user];
        let s = |f: &str| k[f].as_str().unwrap_or_default().to_string();
        (s("access_key"), s("secret_key"))
    }
}

impl Drop for Moto {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A relay 127.0.0.1:port → moto that can be cut (every connection closed, new ones refused)
/// and restored on the same port.
pub struct Relay {
    /// Its port on 127.0.0.1.
    pub port: u16,
    up: Arc<AtomicBool>,
}

impl Relay {
    /// A relay to 127.0.0.1:`target`.
    pub fn start(target: u16) -> Self {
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

    /// Up (pass) or down (cut every connection, refuse new ones).
    pub fn set(&self, up: bool) {
        self.up.store(up, Ordering::Relaxed);
        std::thread::sleep(Duration::from_millis(50));
    }
}
