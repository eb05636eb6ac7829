//! dynav-bridge: the drone side of dynav (DESIGN §1, §10). It takes the lidar point cloud and the
//! odometry from ROS 2 (through zenoh-bridge-ros2dds or rmw_zenoh), builds the observation with
//! the one obstacle-map encoder of `dynav-proto`, asks the policy server's `act` queryable at the
//! control rate, and streams PX4 acceleration setpoints over MAVLink, with a failsafe that brakes
//! to hover on late policy replies, stale sensors, the geofence or the speed limit.
//!
//! * [`ros`]: the two ROS 2 key layouts on Zenoh.
//! * [`failsafe`]: the failsafe state machine and the altitude hold (no I/O).
//!
//! MAVLink framing and the PX4 messages (`dynav_proto::mav`, shared with the simulator's virtual
//! drone) and the ENU/NED conversions (`dynav_proto::frames`) are in the proto crate.
//! * [`config`]: the bridge's TOML config.
//! * [`bridge`]: the service: [`bridge::start`] and the running [`bridge::Bridge`]; its jobs (sensors,
//!   policy loop, setpoint loop, MAVLink receive) are private submodules sharing one state.

pub mod bridge;
pub mod config;
pub mod failsafe;
pub mod ros;
