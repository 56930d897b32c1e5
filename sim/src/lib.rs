//! ms3l-sim: the robot without the robot. Scenes from TOML, a ZED-like stereo renderer, the two
//! sonars, Create 2 kinematics with bumpers and odometry, pedestrians and an expert tele-operator.
//! No tch here, so the simulator builds and tests fast. `snapshot` draws what the robot sees and
//! where it is as PNG files (`ms3l sim snapshot`); the simulation benchmark is in ms3l-bench.

pub mod base;
pub mod depth;
pub mod expert;
pub mod geometry;
pub mod operator;
pub mod pedestrians;
pub mod render;
pub mod rng;
pub mod route;
pub mod scene;
pub mod snapshot;
pub mod sonar;
pub mod world;

pub use base::Twist;
pub use depth::DepthMode;
pub use operator::OperatorModel;
pub use scene::{Direction, Scene};
pub use world::{Metrics, Sim, SimConfig, SimError};
