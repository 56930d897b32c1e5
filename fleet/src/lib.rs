//! Off the robot: datasets go up to S3-compatible object storage (AWS S3, MinIO, a test server)
//! and models come back from it. [`config`] says where and with which credentials (flags,
//! environment or a file; the secret is never printed), [`store`] talks to the store, and
//! [`journal`] is the uplink's persistent record of what is up, so an outage or a restart neither
//! loses nor duplicates an upload.

pub mod bus;
pub mod config;
pub mod journal;
pub mod mirror;
pub mod models;
pub mod sigv4;
pub mod store;
