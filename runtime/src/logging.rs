//! Logging set-up shared by every binary: `tracing` to stderr, filtered by `RUST_LOG` (default
//! `info`), with ANSI colour only when stderr is a terminal (a log file or a launcher's pipe gets
//! plain text).

use std::io::IsTerminal;

/// Installs the global subscriber. A second call (tests, a library user that already set one) is
/// a no-op.
pub fn init() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr)
        .try_init();
}

/// An error with its sources, for one log line: `outer: cause: root cause`.
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}
