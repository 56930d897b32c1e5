//! ms3l on ROS 2, without ROS: the standard messages as serde types that serialise to the same CDR
//! bytes as rclpy or rclcpp, the conversions from ms3l's topics (images, depth, sonars, odometry,
//! the robot's frames, the executed command, a diagnostic status), the `/cmd_vel` gate that turns
//! an external ROS 2 command into a tele-op command with the gamepad's safety, the rule that maps
//! ms3l's CLOCK_MONOTONIC stamps to ROS time, and the rosbag2 MCAP export of recordings.
//!
//! The bridge process (`ms3l-ros2`) puts these on DDS; nothing here opens a socket, so every
//! conversion is tested without a network.

pub mod bag;
pub mod cdr;
pub mod convert;
pub mod frames;
pub mod gate;
pub mod msg;
pub mod time;
