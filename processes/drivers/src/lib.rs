//! What the driver and emulator binaries share: the emulators' command lines on stdin.

use std::io::BufRead;
use std::str::FromStr;
use std::sync::mpsc::{Receiver, channel};

/// Reads stdin line by line on a thread of its own and sends each line that parses as `T`;
/// a line that does not is logged with the reason and skipped. The channel closes at stdin's end.
pub fn stdin_commands<T>() -> Receiver<T>
where
    T: FromStr<Err = String> + Send + 'static,
{
    let (tx, rx) = channel();
    std::thread::spawn(move || {
        for line in std::io::stdin().lock().lines() {
            let Ok(line) = line else { break };
            if line.trim().is_empty() {
                continue;
            }
            match line.parse::<T>() {
                Ok(c) => {
                    if tx.send(c).is_err() {
                        break;
                    }
                }
                Err(e) => tracing::warn!("stdin: {e}"),
            }
        }
    });
    rx
}
