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
        match std::env::var(PREFIX_ENV) {
            Ok(p) => Self::with_prefix(&p),
            Err(std::env::VarError::NotPresent) => Self::with_prefix(DEFAULT_PREFIX),
            Err(std::env::VarError::NotUnicode(_)) => Err(IpcError::BadPrefix {
                prefix: "<not unicode>".into(),
                why: format!("{PREFIX_ENV} is not valid UTF-8"),
            }),
        }
    }

    /// A prefix of letters, digits, `_`, `-` and `.`, at most 64 bytes (it becomes part of file names
    /// in `/dev/shm` and `/tmp/iceoryx2`).
    pub fn with_prefix(prefix: &str) -> Result<Self, IpcError> {
        let bad = |why: &str| IpcError::BadPrefix { prefix: prefix.into(), why: why.into() };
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

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// A hermetic iceoryx2 config (no config-file lookup) with this prefix.
    pub fn iceoryx2(&self) -> Result<Config, IpcError> {
        let mut config = Config::default();
        config.global.prefix = FileName::new(self.prefix.as_bytes()).map_err(|e| {
            IpcError::BadPrefix { prefix: self.prefix.clone(), why: format!("{e:?}") }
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
    fn prefixes_are_validated() {
        assert!(IpcConfig::with_prefix("ms3l_").is_ok());
        assert!(IpcConfig::with_prefix("a.b-c_1").is_ok());
        let err = IpcConfig::with_prefix("a/b").unwrap_err().to_string();
        assert!(err.contains("'/'"), "{err}");
        assert!(IpcConfig::with_prefix("").is_err());
        assert!(IpcConfig::with_prefix(&"x".repeat(65)).is_err());
    }

    #[test]
    fn unique_prefixes_differ() {
        let a = IpcConfig::unique("t").unwrap();
        let b = IpcConfig::unique("t").unwrap();
        assert_ne!(a, b);
        assert!(a.prefix().contains(&std::process::id().to_string()));
    }
}
