//! rosbag2 in MCAP storage, as `ros2 bag record -s mcap` writes it: one folder with
//! `<name>_0.mcap` (profile `ros2`, CDR messages, `ros2msg` schemas) and `metadata.yaml`, readable
//! by `ros2 bag`, rosbags and Foxglove. [`export_dataset`] turns ms3l datasets into one, and
//! [`export_full_log`] a full log of every topic.
//!
//! Topics of a dataset export: `/camera/image_raw` (`rgb8`, the recorded image), `/camera/depth`
//! (`16UC1` millimetres, 0 = invalid, as recorded), `/ms3l/label` (the training label in m/s and
//! rad/s, `TwistStamped`), `/cmd_vel_executed` (what the base was told, `TwistStamped`),
//! `/sonar/left` and `/sonar/right` (`Range`), and `/ms3l/sample` (the frame's whole JSON record,
//! `std_msgs/String`). A full log's: the bridge's topics (see `ms3l-ros2`).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use ms3l_formats::dataset::{
    DEPTH_TOPIC, DatasetError, EpisodeMessages, IMAGE_TOPIC, SAMPLE_TOPIC, episode_files,
};
use ms3l_formats::full::{FullLogError, FullLogReader, LoggedSample, SampleKind};
use ms3l_formats::protobuf::decode_raw_image;
use ms3l_formats::sample::SampleRecord;
use ms3l_schemas::limits::normalised;
use ms3l_schemas::{BaseCmd, BaseState, UltrasonicRanges};

use crate::cdr::{CdrError, encode};
use crate::convert;
use crate::frames;
use crate::msg::*;
use crate::time::TimeRule;

/// An export that could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// A file or folder.
    #[error("{path}: {source}")]
    Io {
        /// Which.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The MCAP writer refused.
    #[error("{path}: {why}")]
    Mcap {
        /// The bag file.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// The output folder exists (rosbag2 never writes into an existing bag).
    #[error("{0} exists: give a new folder")]
    Exists(PathBuf),
    /// A dataset could not be read.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// A full log could not be read.
    #[error(transparent)]
    FullLog(#[from] FullLogError),
    /// A recorded message is not what its topic says.
    #[error("{path}: frame {seq}: {why}")]
    Frame {
        /// The episode file.
        path: PathBuf,
        /// Its MCAP sequence.
        seq: u32,
        /// What is wrong.
        why: String,
    },
    /// A message could not be encoded.
    #[error(transparent)]
    Cdr(#[from] CdrError),
}

/// What an export wrote.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct BagSummary {
    /// The bag folder.
    pub path: PathBuf,
    /// Messages per topic.
    pub topics: BTreeMap<String, u64>,
    /// Messages in all.
    pub messages: u64,
    /// Episode files (or full-log files) read.
    pub files: usize,
    /// Files read only up to a cut (power loss): what the reader could read went in.
    pub cut: usize,
}

struct Topic {
    channel: u16,
    ros_type: String,
    count: u64,
    qos: &'static str,
}

/// QoS rosbag2 records for a topic, as `ros2 bag play` offers it again (metadata version 9
/// names the policies).
const QOS_SENSOR: &str = "- history: keep_last\n  depth: 5\n  reliability: best_effort\n  durability: volatile\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: automatic\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false\n";
const QOS_LATCHED: &str = "- history: keep_last\n  depth: 1\n  reliability: reliable\n  durability: transient_local\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: automatic\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false\n";

/// A rosbag2 being written.
pub struct BagWriter {
    dir: PathBuf,
    file: PathBuf,
    mcap: mcap::Writer<BufWriter<File>>,
    schemas: HashMap<String, u16>,
    topics: BTreeMap<String, Topic>,
    sequence: u32,
    first_ns: Option<u64>,
    last_ns: u64,
    messages: u64,
}

impl BagWriter {
    /// Creates the folder `dir` (which must not exist) and its MCAP file.
    pub fn create(dir: &Path) -> Result<Self, BagError> {
        if dir.exists() {
            return Err(BagError::Exists(dir.to_path_buf()));
        }
        std::fs::create_dir_all(dir).map_err(|source| BagError::Io { path: dir.into(), source })?;
        let name = dir.file_name().map_or("bag".into(), |n| n.to_string_lossy().to_string());
        let file = dir.join(format!("{name}_0.mcap"));
        let out = File::create_new(&file)
            .map_err(|source| BagError::Io { path: file.clone(), source })?;
        let mcap = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("ms3l ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Lz4))
            .create(BufWriter::new(out))
            .map_err(|e| BagError::Mcap { path: file.clone(), why: e.to_string() })?;
        Ok(Self {
            dir: dir.to_path_buf(),
            file,
            mcap,
            schemas: HashMap::new(),
            topics: BTreeMap::new(),
            sequence: 0,
            first_ns: None,
            last_ns: 0,
            messages: 0,
        })
    }

    fn mcap_err(&self, e: mcap::McapError) -> BagError {
        BagError::Mcap { path: self.file.clone(), why: e.to_string() }
    }

    fn channel<T: RosMessage>(&mut self, topic: &str, latched: bool) -> Result<u16, BagError> {
        if let Some(t) = self.topics.get(topic) {
            return Ok(t.channel);
        }
        let ros_type = T::ros_name();
        let schema = match self.schemas.get(&ros_type) {
            Some(id) => *id,
            None => {
                let id = self
                    .mcap
                    .add_schema(&ros_type, "ros2msg", T::schema().as_bytes())
                    .map_err(|e| self.mcap_err(e))?;
                self.schemas.insert(ros_type.clone(), id);
                id
            }
        };
        let qos = if latched { QOS_LATCHED } else { QOS_SENSOR };
        let meta = BTreeMap::from([("offered_qos_profiles".to_string(), qos.to_string())]);
        let channel =
            self.mcap.add_channel(schema, topic, "cdr", &meta).map_err(|e| self.mcap_err(e))?;
        self.topics.insert(topic.into(), Topic { channel, ros_type, count: 0, qos });
        Ok(channel)
    }

    /// Writes `message` on `topic` at `time` (ROS time; log and publish time).
    pub fn write<T: RosMessage>(
        &mut self,
        topic: &str,
        time: Time,
        message: &T,
    ) -> Result<(), BagError> {
        self.write_latched(topic, time, message, false)
    }

    /// As [`BagWriter::write`]; `latched` topics (`/tf_static`) are offered transient-local.
    pub fn write_latched<T: RosMessage>(
        &mut self,
        topic: &str,
        time: Time,
        message: &T,
        latched: bool,
    ) -> Result<(), BagError> {
        let channel = self.channel::<T>(topic, latched)?;
        let bytes = encode(message)?;
        let ns = time.ns().max(0) as u64;
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: ns,
            publish_time: ns,
        };
        self.mcap.write_to_known_channel(&header, &bytes).map_err(|e| self.mcap_err(e))?;
        if let Some(t) = self.topics.get_mut(topic) {
            t.count += 1;
        }
        self.first_ns = Some(self.first_ns.map_or(ns, |f| f.min(ns)));
        self.last_ns = self.last_ns.max(ns);
        self.messages += 1;
        Ok(())
    }

    /// Closes the MCAP file and writes `metadata.yaml`.
    pub fn finish(mut self) -> Result<BagSummary, BagError> {
        self.mcap.finish().map_err(|e| self.mcap_err(e))?;
        let start = self.first_ns.unwrap_or(0);
        let duration = self.last_ns.saturating_sub(start);
        let file_name =
            self.file.file_name().map_or(String::new(), |n| n.to_string_lossy().to_string());
        let mut y = String::new();
        y.push_str("rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n");
        y.push_str(&format!("  duration:\n    nanoseconds: {duration}\n"));
        y.push_str(&format!("  starting_time:\n    nanoseconds_since_epoch: {start}\n"));
        y.push_str(&format!("  message_count: {}\n  topics_with_message_count:\n", self.messages));
        for (name, t) in &self.topics {
            y.push_str(&format!(
                "    - topic_metadata:\n        name: {name}\n        type: {}\n        serialization_format: cdr\n        offered_qos_profiles:\n{}        type_description_hash: \"\"\n      message_count: {}\n",
                t.ros_type,
                indent(t.qos, 10),
                t.count
            ));
        }
        y.push_str("  compression_format: \"\"\n  compression_mode: \"\"\n");
        y.push_str(&format!("  relative_file_paths:\n    - {file_name}\n"));
        y.push_str(&format!(
            "  files:\n    - path: {file_name}\n      starting_time:\n        nanoseconds_since_epoch: {start}\n      duration:\n        nanoseconds: {duration}\n      message_count: {}\n",
            self.messages
        ));
        y.push_str("  custom_data: ~\n  ros_distro: kilted\n");
        let meta = self.dir.join("metadata.yaml");
        std::fs::write(&meta, y).map_err(|source| BagError::Io { path: meta, source })?;
        Ok(BagSummary {
            path: self.dir.clone(),
            topics: self.topics.iter().map(|(k, t)| (k.clone(), t.count)).collect(),
            messages: self.messages,
            files: 0,
            cut: 0,
        })
    }
}

fn indent(text: &str, by: usize) -> String {
    text.lines().map(|l| format!("{}{l}\n", " ".repeat(by))).collect()
}

fn stamped(stamp: Time, frame: &str, v: f64, w: f64) -> TwistStamped {
    TwistStamped {
        header: Header { stamp, frame_id: frame.into() },
        twist: Twist {
            linear: Vector3 { x: v, ..Default::default() },
            angular: Vector3 { z: w, ..Default::default() },
        },
    }
}

/// Every episode of the dataset folders `dirs` into the new rosbag2 folder `out`. Stamps are the
/// recording's: CLOCK_MONOTONIC of the robot (or simulated time), not wall time. A file cut short
/// goes in up to its cut, counted in [`BagSummary::cut`].
pub fn export_dataset(dirs: &[PathBuf], out: &Path) -> Result<BagSummary, BagError> {
    let mut bag = BagWriter::create(out)?;
    let (mut files, mut cut) = (0, 0);
    let mut first: Option<Time> = None;
    for dir in dirs {
        for file in episode_files(dir)? {
            let path = dir.join(&file);
            let bytes = std::fs::read(&path)
                .map_err(|source| BagError::Io { path: path.clone(), source })?;
            files += 1;
            for msg in EpisodeMessages::new(&bytes) {
                let msg = match msg {
                    Ok(m) => m,
                    Err(_) => {
                        cut += 1;
                        break;
                    }
                };
                let frame_err =
                    |why: String| BagError::Frame { path: path.clone(), seq: msg.seq, why };
                let stamp = Time::from_ns(msg.log_time_ns as i128);
                first.get_or_insert(stamp);
                match &*msg.topic {
                    IMAGE_TOPIC | DEPTH_TOPIC => {
                        let raw = decode_raw_image(&msg.data).map_err(|e| frame_err(e.0))?;
                        let image = Image {
                            header: Header { stamp, frame_id: frames::CAMERA_OPTICAL.into() },
                            height: raw.height,
                            width: raw.width,
                            encoding: raw.encoding.into(),
                            is_bigendian: 0,
                            step: raw.step,
                            data: raw.data.to_vec(),
                        };
                        let topic = if &*msg.topic == IMAGE_TOPIC {
                            "/camera/image_raw"
                        } else {
                            "/camera/depth"
                        };
                        bag.write(topic, stamp, &image)?;
                    }
                    SAMPLE_TOPIC => {
                        let r: SampleRecord = serde_json::from_slice(&msg.data)
                            .map_err(|e| frame_err(format!("sample record: {e}")))?;
                        let (vs, ws) =
                            (normalised::V_SCALE_MPS as f64, normalised::OMEGA_SCALE_RADPS as f64);
                        let label = stamped(
                            stamp,
                            frames::BASE_LINK,
                            r.label[0] as f64 * vs,
                            r.label[1] as f64 * ws,
                        );
                        bag.write("/ms3l/label", stamp, &label)?;
                        let exec = stamped(
                            stamp,
                            frames::BASE_LINK,
                            r.executed[0] as f64 * vs,
                            r.executed[1] as f64 * ws,
                        );
                        bag.write("/cmd_vel_executed", stamp, &exec)?;
                        for (i, frame) in
                            [frames::SONAR_LEFT, frames::SONAR_RIGHT].iter().enumerate()
                        {
                            let range = Range {
                                header: Header { stamp, frame_id: (*frame).into() },
                                radiation_type: Range::ULTRASOUND,
                                field_of_view: ms3l_schemas::limits::sonar::CONE_RAD,
                                min_range: ms3l_schemas::limits::sonar::MIN_RANGE_M,
                                max_range: ms3l_schemas::limits::sonar::MAX_RANGE_M,
                                range: r.sonar_m[i].unwrap_or(f32::INFINITY),
                                variance: 0.0,
                            };
                            let topic = if i == 0 { "/sonar/left" } else { "/sonar/right" };
                            bag.write(topic, stamp, &range)?;
                        }
                        let text = RosString { data: String::from_utf8_lossy(&msg.data).into() };
                        bag.write("/ms3l/sample", stamp, &text)?;
                    }
                    _ => {}
                }
            }
        }
    }
    // At the recording's first stamp, so the bag starts where its data does.
    let at = first.unwrap_or_default();
    bag.write_latched("/tf_static", at, &frames::Mounts::default().statics(at), true)?;
    Ok(BagSummary { files, cut, ..bag.finish()? })
}

/// A full log (a file or a folder of them, as `ms3l-recorder --full` writes) into the new rosbag2
/// folder `out`, as the bridge would have published it: images, depth (`32FC1`), sonars,
/// odometry with `/tf`, the executed command, `/clock` from simulated time. Stamps follow `rule`.
pub fn export_full_log(path: &Path, out: &Path, rule: TimeRule) -> Result<BagSummary, BagError> {
    let reader = FullLogReader::open(path)?;
    let files = reader.files().len();
    let mut bag = BagWriter::create(out)?;
    let mut first = None;
    for sample in reader {
        let sample: LoggedSample = sample?;
        let Some(header) = sample.header() else { continue };
        let stamp = rule.stamp(&header);
        first.get_or_insert(stamp);
        match (sample.kind, sample.topic.as_str()) {
            (SampleKind::Image, topic @ ("camera/left" | "camera/depth")) => {
                let Some((h, px)) = sample.image() else { continue };
                let image = convert::image(&rule, &h, px, 1).map_err(|e| BagError::Frame {
                    path: path.into(),
                    seq: 0,
                    why: e.0,
                })?;
                let (t, info) = if topic == "camera/left" {
                    ("/camera/image_raw", "/camera/camera_info")
                } else {
                    ("/camera/depth/image_raw", "/camera/depth/camera_info")
                };
                bag.write(info, stamp, &convert::camera_info(&image))?;
                bag.write(t, stamp, &image)?;
                if let Some(sim) = header.sim_time_ns()
                    && topic == "camera/left"
                {
                    bag.write("/clock", stamp, &convert::clock(sim))?;
                }
            }
            (SampleKind::Message, "ultrasonic/ranges") => {
                if let Some((h, r)) = sample.message::<UltrasonicRanges>() {
                    let [l, r] = convert::ranges(&rule, &h, &r);
                    bag.write("/sonar/left", stamp, &l)?;
                    bag.write("/sonar/right", stamp, &r)?;
                }
            }
            (SampleKind::Message, "base/state") => {
                if let Some((h, s)) = sample.message::<BaseState>() {
                    bag.write("/odom", stamp, &convert::odometry(&rule, &h, &s))?;
                    let tf = TFMessage { transforms: vec![frames::odom_to_base(stamp, &s)] };
                    bag.write("/tf", stamp, &tf)?;
                }
            }
            (SampleKind::Message, "base/cmd") => {
                if let Some((_, c)) = sample.message::<BaseCmd>() {
                    bag.write("/cmd_vel_executed", stamp, &convert::executed(&c))?;
                }
            }
            _ => {}
        }
    }
    let at = first.unwrap_or_default();
    bag.write_latched("/tf_static", at, &frames::Mounts::default().statics(at), true)?;
    Ok(BagSummary { files, ..bag.finish()? })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bag_has_its_metadata_and_refuses_an_existing_folder() {
        let dir = std::env::temp_dir().join(format!("ms3l-bag-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut bag = BagWriter::create(&dir).unwrap();
        let t = Time { sec: 1, nanosec: 0 };
        bag.write("/flag", t, &Bool { data: true }).unwrap();
        bag.write("/flag", Time { sec: 2, nanosec: 0 }, &Bool { data: false }).unwrap();
        let s = bag.finish().unwrap();
        assert_eq!(s.messages, 2);
        assert_eq!(s.topics["/flag"], 2);
        let meta = std::fs::read_to_string(dir.join("metadata.yaml")).unwrap();
        assert!(meta.contains("nanoseconds: 1000000000"), "{meta}");
        assert!(meta.contains("type: std_msgs/msg/Bool"), "{meta}");
        let name = dir.file_name().unwrap().to_string_lossy().to_string();
        assert!(dir.join(format!("{name}_0.mcap")).is_file());
        assert!(matches!(BagWriter::create(&dir), Err(BagError::Exists(_))));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
