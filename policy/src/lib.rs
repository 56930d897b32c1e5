//! ms3l-policy: everything that decides what the robot does on a frame, with no network library —
//! the sensor policy π_s (a finite-state machine on depth and sonar), the recording label
//! (deviation e and ε), the control step that arbitrates between π_h, π_θn, π_s and the bumper
//! recovery over the [`control::Networks`] interface, the profiles (presets as data) and the MS3L
//! schedule with its run-folder layout ([`protocol`]).
//!
//! Module graph (no cycles): `arch`, `objectives` and `sensor_policy` are leaves; `config` uses
//! them; `profile` fills `config` from `profiles/*.toml`; `control` reads `config`; `protocol` is a leaf.

pub mod arch;
pub mod config;
pub mod control;
pub mod objectives;
pub mod profile;
pub mod protocol;
pub mod sensor_policy;
