//! An S3-compatible object store: signed `PUT`, `HEAD` and `GET` of whole objects (SigV4 in the
//! `Authorization` header, [`crate::sigv4`]; path-style URLs so MinIO and local test servers work;
//! sent by `ureq`). Every object
//! is put with its SHA-256 as `x-amz-content-sha256`, so AWS S3 itself refuses a body that
//! arrived different (moto does not check it), and as `x-amz-meta-sha256`, so a reader can check what it got.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use crate::config::{Secret, StoreConfig};
use crate::sigv4;

/// What the store said no to, or why it could not be reached.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The endpoint or bucket does not make a URL.
    #[error("store {endpoint}: {why}")]
    Endpoint {
        /// The endpoint given.
        endpoint: String,
        /// Why.
        why: String,
    },
    /// The credentials may not do this (403): the store's own access policy.
    #[error("{key}: access denied by the store ({code})")]
    Denied {
        /// The object.
        key: String,
        /// The store's error code (`AccessDenied`, `SignatureDoesNotMatch`, …).
        code: String,
    },
    /// Any other refusal.
    #[error("{key}: HTTP {status} from the store: {body}")]
    Status {
        /// The object.
        key: String,
        /// The status.
        status: u16,
        /// The start of the store's answer.
        body: String,
    },
    /// The store could not be reached (connection refused, timeout, reset).
    #[error("{key}: store unreachable: {why}")]
    Unreachable {
        /// The object.
        key: String,
        /// Why.
        why: String,
    },
    /// An object's bytes are not what its digest says.
    #[error("{key}: SHA-256 {found} is not the {expected} it was stored with")]
    Digest {
        /// The object.
        key: String,
        /// Stored with.
        expected: String,
        /// Read.
        found: String,
    },
}

impl StoreError {
    /// Worth retrying later, unlike a refusal: the store unreachable, failing (5xx), throttling
    /// (429), or refusing a request for its time (a robot clock not yet set by NTP, a request
    /// that took too long).
    pub fn is_transient(&self) -> bool {
        match self {
            StoreError::Unreachable { .. } => true,
            StoreError::Status { status, body, .. } => {
                *status >= 500
                    || *status == 429
                    || body.contains("RequestTimeTooSkewed")
                    || body.contains("RequestTimeout")
            }
            StoreError::Denied { code, .. } => code == "RequestTimeTooSkewed",
            _ => false,
        }
    }
}

/// An object's size and the digest it was stored with.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ObjectInfo {
    /// Bytes.
    pub size: u64,
    /// `x-amz-meta-sha256`, when it was put with one.
    pub sha256: Option<String>,
}

/// A connection to one bucket.
pub struct Store {
    /// `http://host:port`, no trailing slash.
    base: String,
    /// `host:port`, as the `Host` header says it.
    host: String,
    bucket: String,
    region: String,
    access_key: String,
    secret_key: Secret,
    agent: ureq::Agent,
}

/// A signed request's URL and headers.
struct Signed {
    url: String,
    headers: Vec<(&'static str, String)>,
}

/// SHA-256 of an empty body (`HEAD`, `GET`).
const EMPTY_SHA256: &str = "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855";

fn code_of(body: &str) -> String {
    body.split("<Code>")
        .nth(1)
        .and_then(|s| s.split("</Code>").next())
        .unwrap_or("no code")
        .to_string()
}

impl Store {
    /// A store for `config` (nothing is sent yet).
    pub fn new(config: &StoreConfig) -> Result<Self, StoreError> {
        let endpoint_err =
            |why: &str| StoreError::Endpoint { endpoint: config.endpoint.clone(), why: why.into() };
        let base = config.endpoint.trim_end_matches('/');
        let host = match base.split_once("://") {
            Some(("http", rest)) => rest,
            Some(("https", _)) => {
                return Err(endpoint_err("https is not built in yet: use an http endpoint"));
            }
            _ => return Err(endpoint_err("not an http:// URL")),
        };
        if host.is_empty() || host.contains('/') {
            return Err(endpoint_err(
                "give scheme, host and port only (path-style URLs are built)",
            ));
        }
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            // No bound on a whole transfer (a big episode on a slow link may take minutes); a
            // connection that does not open or a store that stops answering is an error.
            .timeout_connect(Some(Duration::from_secs(10)))
            .timeout_per_read(Some(Duration::from_secs(60)))
            .timeout_per_write(Some(Duration::from_secs(60)))
            .build()
            .into();
        Ok(Self {
            base: base.to_string(),
            host: host.to_string(),
            bucket: config.bucket.clone(),
            region: config.region.clone(),
            access_key: config.access_key.clone(),
            secret_key: config.secret_key.clone(),
            agent,
        })
    }

    /// Signs `method` on `key` for a body with `payload_sha256`, with `extra` headers signed too.
    fn sign(
        &self,
        method: &str,
        key: &str,
        payload_sha256: &str,
        extra: &[(&'static str, String)],
    ) -> Signed {
        let path = sigv4::encode_path(&format!("/{}/{key}", self.bucket));
        let now = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
        let date = sigv4::amz_date(now);
        let mut headers: Vec<(&'static str, String)> = vec![
            ("host", self.host.clone()),
            ("x-amz-content-sha256", payload_sha256.to_string()),
            ("x-amz-date", date.clone()),
        ];
        headers.extend(extra.iter().cloned());
        let signer = sigv4::Signer {
            access_key: &self.access_key,
            secret_key: self.secret_key.expose(),
            region: &self.region,
        };
        let auth = sigv4::authorization(signer, method, &path, &headers, payload_sha256, &date);
        // ureq sets Host itself, from the URL: the same value.
        headers.retain(|(k, _)| *k != "host");
        headers.push(("authorization", auth));
        Signed { url: format!("{}{path}", self.base), headers }
    }

    fn unreachable(key: &str, e: ureq::Error) -> StoreError {
        StoreError::Unreachable { key: key.into(), why: e.to_string() }
    }

    fn refusal(key: &str, status: u16, body: &str) -> StoreError {
        if status == 403 {
            StoreError::Denied { key: key.into(), code: code_of(body) }
        } else {
            StoreError::Status { key: key.into(), status, body: body.chars().take(300).collect() }
        }
    }

    /// Puts `bytes` at `key` with their SHA-256 (hex).
    pub fn put(&self, key: &str, bytes: &[u8], sha256: &str) -> Result<(), StoreError> {
        let signed = self.sign("PUT", key, sha256, &[("x-amz-meta-sha256", sha256.to_string())]);
        let mut req = self.agent.put(&signed.url);
        for (k, v) in &signed.headers {
            req = req.header(*k, v);
        }
        let mut resp = req.send(bytes).map_err(|e| Self::unreachable(key, e))?;
        let status = resp.status().as_u16();
        if (200..300).contains(&status) {
            return Ok(());
        }
        let body = resp.body_mut().read_to_string().unwrap_or_default();
        Err(Self::refusal(key, status, &body))
    }

    /// Size and digest of `key`; `None` when there is no such object.
    pub fn head(&self, key: &str) -> Result<Option<ObjectInfo>, StoreError> {
        let signed = self.sign("HEAD", key, EMPTY_SHA256, &[]);
        let mut req = self.agent.head(&signed.url);
        for (k, v) in &signed.headers {
            req = req.header(*k, v);
        }
        let resp = req.call().map_err(|e| Self::unreachable(key, e))?;
        let status = resp.status().as_u16();
        if status == 404 {
            return Ok(None);
        }
        if !(200..300).contains(&status) {
            return Err(Self::refusal(key, status, ""));
        }
        let header = |name: &str| resp.headers().get(name).and_then(|v| v.to_str().ok());
        Ok(Some(ObjectInfo {
            size: header("content-length").and_then(|v| v.parse().ok()).unwrap_or(0),
            sha256: header("x-amz-meta-sha256").map(str::to_string),
        }))
    }

    /// The bytes of `key`, checked against the digest it was stored with; `None` when absent.
    pub fn get(&self, key: &str) -> Result<Option<Vec<u8>>, StoreError> {
        let signed = self.sign("GET", key, EMPTY_SHA256, &[]);
        let mut req = self.agent.get(&signed.url);
        for (k, v) in &signed.headers {
            req = req.header(*k, v);
        }
        let mut resp = req.call().map_err(|e| Self::unreachable(key, e))?;
        let status = resp.status().as_u16();
        if status == 404 {
            return Ok(None);
        }
        let stored = resp
            .headers()
            .get("x-amz-meta-sha256")
            .and_then(|v| v.to_str().ok())
            .map(str::to_string);
        let bytes = resp
            .body_mut()
            .with_config()
            .limit(u64::MAX)
            .read_to_vec()
            .map_err(|e| Self::unreachable(key, e))?;
        if !(200..300).contains(&status) {
            return Err(Self::refusal(key, status, &String::from_utf8_lossy(&bytes)));
        }
        if let Some(expected) = stored {
            let found = ms3l_formats::digest::sha256_hex(&bytes);
            if found != expected {
                return Err(StoreError::Digest { key: key.into(), expected, found });
            }
        }
        Ok(Some(bytes))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stores_error_code_is_read_from_its_answer() {
        let body =
            "<?xml version=\"1.0\"?><Error><Code>AccessDenied</Code><Message>no</Message></Error>";
        assert_eq!(code_of(body), "AccessDenied");
        assert_eq!(code_of("garbage"), "no code");
        let e = Store::refusal("robots/b/x", 403, body);
        assert!(matches!(e, StoreError::Denied { .. }) && !e.is_transient(), "{e}");
        assert!(Store::refusal("k", 503, "busy").is_transient());
    }

    #[test]
    fn a_bad_endpoint_is_refused_naming_it() {
        let config = StoreConfig {
            endpoint: "ftp://x".into(),
            bucket: "b".into(),
            region: "us-east-1".into(),
            access_key: "k".into(),
            secret_key: crate::config::Secret::new("s"),
        };
        let err = Store::new(&config).err().unwrap().to_string();
        assert!(err.contains("ftp://x"), "{err}");
    }

    #[test]
    fn an_unreachable_store_is_transient() {
        // A port nothing listens on (bound, then released).
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let config = StoreConfig {
            endpoint: format!("http://127.0.0.1:{port}"),
            bucket: "b".into(),
            region: "us-east-1".into(),
            access_key: "k".into(),
            secret_key: crate::config::Secret::new("s"),
        };
        let err = Store::new(&config).unwrap().head("x").unwrap_err();
        assert!(err.is_transient(), "{err}");
    }
}
