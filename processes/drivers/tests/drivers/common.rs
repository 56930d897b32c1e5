//! Helpers the driver process tests share.

use std::process::Child;

/// A child process killed (and reaped) when the test lets go of it, passing or failing.
pub struct Kill(pub Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
