//! Instance isolation. Every ms3l node takes its iceoryx2 prefix from `MS3L_IPC_PREFIX`, so two
//! launches (or two tests) with identical service names never see each other.

use std::sync::atomic::{AtomicU32, Ordering};

use iceoryx2::prelude::*;

use crate::IpcError;

/// Environment variable that selects the iceoryx2 prefix (the "domain") of a process.
pub const PREFIX_ENV: &str = "MS3L_IPC_PREFIX";
/// Prefix used when `MS3L_IPC_PREFIX` is not set.
pub const DEFAULT_PREFIX: &str = "ms3l_";

/// Where a process's iceoryx2 resources live.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IpcConfig {
    prefix: String,
}

impl IpcConfig {
    /// The prefix from `MS3L_IPC_PREFIX`, or `ms3l_`.
    pub fn from_env() -> Result<Self, IpcError> {
        Self::from_env_value(std::env::var_os(PREFIX_ENV).as_deref())
    }

    /// The prefix a process gets when `MS3L_IPC_PREFIX` has `value` (`None`: not set): what
    /// [`IpcConfig::from_env`] does with the variable it reads.
    pub fn from_env_value(value: Option<&std::ffi::OsStr>) -> Result<Self, IpcError> {
        match value.map(|v| v.to_str()) {
            None => Self::with_prefix(DEFAULT_PREFIX),
            Some(Some(p)) => Self::with_prefix(p),
            Some(None) => Err(IpcError::BadPrefix {
                prefix: value.map(|v| v.to_string_lossy().into_owned()).unwrap_or_default(),
                why: format!("{PREFIX_ENV} is not valid UTF-8"),
                source: None,
            }),
        }
    }

    /// A prefix of letters, digits, `_`, `-` and `.`, at most 64 bytes (it becomes part of file names
    /// in `/dev/shm` and `/tmp/iceoryx2`).
    pub fn with_prefix(prefix: &str) -> Result<Self, IpcError> {
        let bad = |why: &str| IpcError::BadPrefix {
            prefix: prefix.into(),
            why: why.into(),
            source: None,
        };
        if prefix.is_empty() || prefix.len() > 64 {
            return Err(bad("must be 1 to 64 bytes long"));
        }
        if let Some(c) =
            prefix.chars().find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.')))
        {
            return Err(bad(&format!("character {c:?} is not allowed (use [A-Za-z0-9_.-])")));
        }
        Ok(Self { prefix: prefix.into() })
    }

    /// A prefix no other process or test uses: `<tag>_<pid>_<n>_`.
    pub fn unique(tag: &str) -> Result<Self, IpcError> {
        static COUNTER: AtomicU32 = AtomicU32::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        Self::with_prefix(&format!("{tag}_{}_{n}_", std::process::id()))
    }

    /// The prefix: the start of every file name this domain's iceoryx2 resources get.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// A hermetic iceoryx2 config (no config-file lookup) with this prefix.
    pub fn iceoryx2(&self) -> Result<Config, IpcError> {
        let mut config = Config::default();
        config.global.prefix =
            FileName::new(self.prefix.as_bytes()).map_err(|e| IpcError::BadPrefix {
                prefix: self.prefix.clone(),
                why: "iceoryx2 refuses it as a file name".into(),
                source: Some(Box::new(e)),
            })?;
        Ok(config)
    }

    /// Deletes every file this prefix left in `/dev/shm` and under iceoryx2's root path. Only for a
    /// prefix no live process uses any more (test teardown, or a launcher after all its children
    /// exited and dead-node cleanup ran).
    pub fn remove_leftover_files(&self) -> std::io::Result<usize> {
        let mut removed = 0;
        let root = self
            .iceoryx2()
            .map(|c| String::from_utf8_lossy(c.global.root_path().as_bytes()).into_owned())
            .unwrap_or_default();
        for dir in ["/dev/shm".to_string(), root] {
            if dir.is_empty() {
                continue;
            }
            removed += remove_matching(std::path::Path::new(&dir), &self.prefix)?;
        }
        Ok(removed)
    }
}

/// A unique prefix ([`IpcConfig::unique`]) whose iceoryx2 files are removed when it is dropped,
/// however the holder ends (a failed assertion included). Every test that uses shared memory runs
/// in one, so tests run in parallel and leave nothing behind. Declare it before the nodes and child
/// processes that use it, so it is dropped after them.
#[derive(Debug)]
pub struct ScopedDomain(IpcConfig);

impl ScopedDomain {
    /// A fresh domain `<tag>_<pid>_<n>_`.
    pub fn new(tag: &str) -> Result<Self, IpcError> {
        IpcConfig::unique(tag).map(Self)
    }

    /// The domain's configuration, for `Ipc::with_config` or a child's `MS3L_IPC_PREFIX`.
    pub fn config(&self) -> &IpcConfig {
        &self.0
    }
}

impl Drop for ScopedDomain {
    fn drop(&mut self) {
        // Teardown: a file that cannot be removed is left, never a panic in a destructor.
        let _ = self.0.remove_leftover_files();
    }
}

impl IpcConfig {
    /// Takes group and other access away from every file of this prefix in `/dev/shm` and under
    /// iceoryx2's root path; returns how many it changed. iceoryx2 creates its segments and sockets
    /// owner-only, except the node counter it shares across users (`…_node.<version>.global_mgmt`,
    /// made world-writable on purpose): a set that is one user's alone closes that too, so nobody
    /// else can disturb its node ids. Processes of the same user still open it.
    pub fn restrict_to_owner(&self) -> std::io::Result<usize> {
        let root = self
            .iceoryx2()
            .map(|c| String::from_utf8_lossy(c.global.root_path().as_bytes()).into_owned())
            .unwrap_or_default();
        let mut changed = 0;
        for dir in ["/dev/shm".to_string(), root] {
            if !dir.is_empty() {
                changed += restrict_matching(std::path::Path::new(&dir), &self.prefix)?;
            }
        }
        Ok(changed)
    }
}

fn restrict_matching(dir: &std::path::Path, prefix: &str) -> std::io::Result<usize> {
    use std::os::unix::fs::PermissionsExt;
    let mut changed = 0;
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        // Gone, or another user's folder (nothing of ours is in it): nothing to change there.
        Err(e)
            if matches!(
                e.kind(),
                std::io::ErrorKind::NotFound | std::io::ErrorKind::PermissionDenied
            ) =>
        {
            return Ok(0);
        }
        Err(e) => return Err(e),
    };
    for entry in entries {
        let entry = entry?;
        let path = entry.path();
        let kind = entry.file_type()?;
        if kind.is_dir() {
            changed += restrict_matching(&path, prefix)?;
        } else if !kind.is_symlink() && entry.file_name().to_string_lossy().starts_with(prefix) {
            let mode = match entry.metadata() {
                Ok(m) => m.permissions().mode(),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
                Err(e) => return Err(e),
            };
            if mode & 0o077 != 0 {
                let owner_only = std::fs::Permissions::from_mode(mode & 0o700);
                match std::fs::set_permissions(&path, owner_only) {
                    Ok(()) => changed += 1,
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                    Err(e) => return Err(e),
                }
            }
        }
    }
    Ok(changed)
}

fn remove_matching(dir: &std::path::Path, prefix: &str) -> std::io::Result<usize> {
    let mut removed = 0;
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(e),
    };
    for entry in entries {
        let entry = entry?;
        let path = entry.path();
        if entry.file_type()?.is_dir() {
            removed += remove_matching(&path, prefix)?;
        } else if entry.file_name().to_string_lossy().starts_with(prefix) {
            match std::fs::remove_file(&path) {
                Ok(()) => removed += 1,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(e),
            }
        }
    }
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scoped_domain_removes_its_files_and_only_its_own() {
        let (a, b) =
            (ScopedDomain::new("ms3l_scoped").unwrap(), ScopedDomain::new("ms3l_scoped").unwrap());
        assert_ne!(a.config().prefix(), b.config().prefix());
        let file = |d: &ScopedDomain| {
            std::path::Path::new("/dev/shm").join(format!("{}probe", d.config().prefix()))
        };
        let (fa, fb) = (file(&a), file(&b));
        std::fs::write(&fa, b"x").unwrap();
        std::fs::write(&fb, b"x").unwrap();
        drop(a);
        assert!(!fa.exists(), "the dropped domain's file is gone");
        assert!(fb.exists(), "another domain's file is kept");
        drop(b);
        assert!(!fb.exists());
    }

    #[test]
    fn a_domain_restricted_to_its_owner_has_no_file_others_can_open_and_still_works() {
        use std::os::unix::fs::PermissionsExt;
        let domain = ScopedDomain::new("ms3l_owner").unwrap();
        let config = domain.config().clone();
        let files = |c: &IpcConfig| -> Vec<(std::path::PathBuf, u32)> {
            let mut out = Vec::new();
            for dir in ["/dev/shm", "/tmp/iceoryx2"] {
                let mut stack = vec![std::path::PathBuf::from(dir)];
                while let Some(d) = stack.pop() {
                    for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
                        let path = e.path();
                        if path.is_dir() {
                            stack.push(path);
                        } else if e.file_name().to_string_lossy().starts_with(c.prefix()) {
                            let mode = e.metadata().unwrap().permissions().mode() & 0o777;
                            out.push((path, mode));
                        }
                    }
                }
            }
            out
        };
        let first = crate::Ipc::with_config("first", config.clone()).unwrap();
        let publisher = first.publisher::<ms3l_schemas::BaseCmd>().unwrap();
        // iceoryx2's cross-user node counter is world-writable as created.
        let open: Vec<_> = files(&config).into_iter().filter(|(_, m)| m & 0o077 != 0).collect();
        assert!(
            open.iter().any(|(p, _)| p.to_string_lossy().ends_with(".global_mgmt")),
            "{open:?}"
        );
        assert!(config.restrict_to_owner().unwrap() >= 1);
        let after = files(&config);
        assert!(after.iter().all(|(_, m)| m & 0o077 == 0), "{after:?}");
        // A later node of the same user opens everything and talks to the first.
        let second = crate::Ipc::with_config("second", config.clone()).unwrap();
        let subscriber =
            second.subscriber::<ms3l_schemas::BaseCmd>(crate::Delivery::Buffered(2)).unwrap();
        publisher
            .publish_now(&ms3l_schemas::BaseCmd { linear_mps: 0.5, ..Default::default() })
            .unwrap();
        let (_, got) = subscriber.wait(std::time::Duration::from_secs(1)).unwrap().unwrap();
        assert_eq!(got.linear_mps, 0.5);
    }

    #[test]
    fn prefixes_are_validated() {
        assert!(IpcConfig::with_prefix("ms3l_").is_ok());
        assert!(IpcConfig::with_prefix("a.b-c_1").is_ok());
        let err = IpcConfig::with_prefix("a/b").unwrap_err().to_string();
        assert!(err.contains("'/'"), "{err}");
        assert!(IpcConfig::with_prefix("").is_err());
        assert!(IpcConfig::with_prefix(&"x".repeat(65)).is_err());
    }

    #[test]
    fn the_environment_value_picks_the_prefix() {
        use std::ffi::OsStr;
        use std::os::unix::ffi::OsStrExt;
        assert_eq!(IpcConfig::from_env_value(None).unwrap().prefix(), DEFAULT_PREFIX);
        assert_eq!(IpcConfig::from_env_value(Some(OsStr::new("run7_"))).unwrap().prefix(), "run7_");
        let err = IpcConfig::from_env_value(Some(OsStr::new("a b"))).unwrap_err().to_string();
        assert!(err.contains("not allowed"), "{err}");
        let err = IpcConfig::from_env_value(Some(OsStr::from_bytes(b"x\xff"))).unwrap_err();
        assert!(err.to_string().contains("not valid UTF-8"), "{err}");
    }

    /// Env var that turns [`child_reads_the_prefix_from_the_environment`] into the child's side.
    const CHILD_EXPECTS: &str = "MS3L_IPC_TEST_EXPECT_PREFIX";

    #[test]
    fn a_process_takes_its_prefix_from_the_environment() {
        // Setting the variable in this (multi-threaded) test process is unsound; a child process
        // (this test binary, running only the test below) gets it the way every ms3l process does.
        let prefix = IpcConfig::unique("t_env").unwrap().prefix().to_string();
        let out = std::process::Command::new(std::env::current_exe().unwrap())
            .args(["--exact", "config::tests::child_reads_the_prefix_from_the_environment"])
            .args(["--ignored", "--nocapture", "--test-threads=1"])
            .env(PREFIX_ENV, &prefix)
            .env(CHILD_EXPECTS, &prefix)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
        assert!(text.contains("1 passed"), "the child test did not run:\n{text}");
        assert!(text.contains(&format!("child node in {prefix}")), "{text}");
    }

    #[test]
    #[ignore = "the child side of a_process_takes_its_prefix_from_the_environment"]
    fn child_reads_the_prefix_from_the_environment() {
        let Ok(expected) = std::env::var(CHILD_EXPECTS) else {
            return; // not started by the parent test: nothing to check
        };
        let ipc = crate::Ipc::new("env-child").unwrap();
        assert_eq!(ipc.config().prefix(), expected);
        // iceoryx2 itself runs in that domain: the node is listed there and nowhere else.
        assert_eq!(ipc.node().config().global.prefix.as_bytes(), expected.as_bytes());
        let other = crate::Ipc::with_config("env-other", IpcConfig::unique("t_env_other").unwrap())
            .unwrap();
        assert!(ipc.live_nodes().unwrap().iter().any(|n| n == "env-child"));
        assert!(!other.live_nodes().unwrap().iter().any(|n| n == "env-child"));
        println!("child node in {}", ipc.config().prefix());
        let configs = [ipc.config().clone(), other.config().clone()];
        drop((ipc, other));
        for c in configs {
            c.remove_leftover_files().unwrap();
        }
    }

    #[test]
    fn unique_prefixes_differ() {
        let a = IpcConfig::unique("t").unwrap();
        let b = IpcConfig::unique("t").unwrap();
        assert_ne!(a, b);
        assert!(a.prefix().contains(&std::process::id().to_string()));
    }
}
