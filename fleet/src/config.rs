//! Where the store is and the credentials for it. Each value comes from the first of: a flag, the
//! environment (`MS3L_S3_ENDPOINT`, `MS3L_S3_BUCKET`, `MS3L_S3_REGION`, `AWS_ACCESS_KEY_ID`,
//! `AWS_SECRET_ACCESS_KEY`), a TOML file (`[store] endpoint, bucket, region, access_key,
//! secret_key`). The secret is a [`Secret`]: its `Debug` and `Display` print `***`.

use std::path::{Path, PathBuf};

/// A value that must not reach a log.
#[derive(Clone, PartialEq, Eq)]
pub struct Secret(String);

impl Secret {
    /// Wraps `s`.
    pub fn new(s: impl Into<String>) -> Self {
        Self(s.into())
    }

    /// The value, for signing only.
    pub fn expose(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("***")
    }
}

impl std::fmt::Display for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("***")
    }
}

/// An S3-compatible store.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StoreConfig {
    /// `http://127.0.0.1:9000`, `https://s3.eu-west-1.amazonaws.com`.
    pub endpoint: String,
    /// The bucket.
    pub bucket: String,
    /// The region the signature names (`us-east-1` for MinIO and most test servers).
    pub region: String,
    /// Access key id.
    pub access_key: String,
    /// Secret access key.
    pub secret_key: Secret,
}

/// A configuration that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A value is given nowhere.
    #[error(
        "no {what}: give {flag}, set {env}, or put `{key}` in the [store] table of a --store-config file"
    )]
    Missing {
        /// What is missing.
        what: &'static str,
        /// Its flag.
        flag: &'static str,
        /// Its variable.
        env: &'static str,
        /// Its key in the file.
        key: &'static str,
    },
    /// The file could not be read or parsed.
    #[error("{path}: {why}")]
    File {
        /// The file.
        path: PathBuf,
        /// Why, with the line for a parse error.
        why: String,
    },
}

/// What the command line gave (each `None` when not given); the flags of every process that
/// reaches the store (`#[command(flatten)]`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct StoreFlags {
    /// Store endpoint, e.g. `http://minio.lab:9000` (else MS3L_S3_ENDPOINT or the file).
    #[arg(long = "s3-endpoint")]
    pub endpoint: Option<String>,
    /// Bucket (else MS3L_S3_BUCKET or the file).
    #[arg(long = "s3-bucket")]
    pub bucket: Option<String>,
    /// Region the signature names (else MS3L_S3_REGION, the file, or us-east-1).
    #[arg(long = "s3-region")]
    pub region: Option<String>,
    /// A TOML file with a `[store]` table (endpoint, bucket, region, access_key, secret_key).
    #[arg(long = "store-config")]
    pub file: Option<PathBuf>,
}

#[derive(serde::Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct FileStore {
    endpoint: Option<String>,
    bucket: Option<String>,
    region: Option<String>,
    access_key: Option<String>,
    secret_key: Option<String>,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    store: FileStore,
}

fn read_file(path: &Path) -> Result<FileStore, ConfigError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| ConfigError::File { path: path.into(), why: e.to_string() })?;
    let file: File = toml::from_str(&text)
        .map_err(|e| ConfigError::File { path: path.into(), why: e.to_string() })?;
    Ok(file.store)
}

impl StoreConfig {
    /// Resolves flags, then `env` (a lookup, `std::env::var` in the binaries), then the file.
    pub fn resolve(
        flags: &StoreFlags,
        env: impl Fn(&str) -> Option<String>,
    ) -> Result<Self, ConfigError> {
        let file = match &flags.file {
            Some(p) => read_file(p)?,
            None => FileStore::default(),
        };
        let pick = |flag: &Option<String>, var: &str, from_file: &Option<String>| {
            flag.clone()
                .or_else(|| env(var).filter(|v| !v.is_empty()))
                .or_else(|| from_file.clone())
        };
        let missing = |what, flag, env, key| ConfigError::Missing { what, flag, env, key };
        Ok(Self {
            endpoint: pick(&flags.endpoint, "MS3L_S3_ENDPOINT", &file.endpoint).ok_or(missing(
                "store endpoint",
                "--s3-endpoint",
                "MS3L_S3_ENDPOINT",
                "endpoint",
            ))?,
            bucket: pick(&flags.bucket, "MS3L_S3_BUCKET", &file.bucket).ok_or(missing(
                "bucket",
                "--s3-bucket",
                "MS3L_S3_BUCKET",
                "bucket",
            ))?,
            region: pick(&flags.region, "MS3L_S3_REGION", &file.region)
                .unwrap_or_else(|| "us-east-1".into()),
            access_key: pick(&None, "AWS_ACCESS_KEY_ID", &file.access_key).ok_or(missing(
                "access key",
                "(no flag: keys stay off the command line)",
                "AWS_ACCESS_KEY_ID",
                "access_key",
            ))?,
            secret_key: Secret::new(pick(&None, "AWS_SECRET_ACCESS_KEY", &file.secret_key).ok_or(
                missing(
                    "secret key",
                    "(no flag: keys stay off the command line)",
                    "AWS_SECRET_ACCESS_KEY",
                    "secret_key",
                ),
            )?),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_win_over_the_environment_and_the_environment_over_the_file() {
        let dir = std::env::temp_dir().join(format!("ms3l-store-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("store.toml");
        std::fs::write(
            &file,
            "[store]\nendpoint = \"http://file\"\nbucket = \"fb\"\naccess_key = \"fk\"\nsecret_key = \"fs\"\n",
        )
        .unwrap();
        let flags = StoreFlags {
            bucket: Some("flag-bucket".into()),
            file: Some(file.clone()),
            ..Default::default()
        };
        let env = |k: &str| (k == "MS3L_S3_ENDPOINT").then(|| "http://env".to_string());
        let c = StoreConfig::resolve(&flags, env).unwrap();
        assert_eq!((c.endpoint.as_str(), c.bucket.as_str()), ("http://env", "flag-bucket"));
        assert_eq!((c.access_key.as_str(), c.secret_key.expose()), ("fk", "fs"));
        assert_eq!(c.region, "us-east-1");
        // The secret never prints.
        let shown = format!("{c:?} {}", c.secret_key);
        assert!(!shown.contains("fs\"") && shown.contains("***"), "{shown}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn what_is_missing_is_named_with_where_it_can_come_from() {
        let err = StoreConfig::resolve(&StoreFlags::default(), |_| None).unwrap_err().to_string();
        assert!(err.contains("--s3-endpoint") && err.contains("MS3L_S3_ENDPOINT"), "{err}");
        let bad = std::env::temp_dir().join(format!("ms3l-store-bad-{}.toml", std::process::id()));
        std::fs::write(&bad, "[store]\nendpont = 1\n").unwrap();
        let flags = StoreFlags { file: Some(bad.clone()), ..Default::default() };
        let err = StoreConfig::resolve(&flags, |_| None).unwrap_err().to_string();
        assert!(err.contains(&bad.display().to_string()) && err.contains("endpont"), "{err}");
        std::fs::remove_file(bad).unwrap();
    }
}
