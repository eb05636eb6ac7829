//! What viewers draw and plot of a simulated agent: its 3-D scene (`dynav/agent/{id}/scene`) and
//! its flight state (`dynav/agent/{id}/flight`). The parts every agent has (drone, velocity,
//! goal, the flight state's formulas) are `dynav_proto::scene`'s, shared with the drone bridge;
//! the simulator adds what only it knows: the walls, the obstacles and the true clearance.
//!
//! A scene replaces the previous one whole: it starts with a `DELETEALL` marker, so obstacles of
//! an ended episode do not linger. Everything is in the world frame ([`WORLD_FRAME`]), sized as
//! the simulator models it (the collision radius of the drone, the obstacles' real shapes).

use crate::env::Env;
use crate::service::WORLD_FRAME;
use crate::world::StaticShape;
use dynav_proto::msg::dynav_msgs::FlightState;
use dynav_proto::msg::geometry_msgs::{Point, Quaternion, Vector3};
use dynav_proto::msg::std_msgs::Header;
use dynav_proto::msg::visualization_msgs::{Marker, MarkerArray};
use dynav_proto::scene::{self as parts, DYNAMIC_COLOR, STATIC_COLOR, WALL_COLOR};

/// The scene of `env` at `stamp_ns`: walls, static obstacles (boxes and cylinders), dynamic
/// obstacles (balls) with their velocity arrows, the drone (a sphere of its collision radius)
/// with its velocity arrow, and the goal (a disc of the reach radius at flight height).
pub fn scene(env: &Env, stamp_ns: u64) -> MarkerArray {
    let h = Header::new(stamp_ns, WORLD_FRAME);
    let world = env.world();
    let cfg = env.config();
    let mut markers = Vec::with_capacity(4 + world.statics.len() + 2 * world.dynamics.len());
    markers.push(Marker::delete_all(&h));

    let half = f64::from(world.half);
    let corners = [(-half, -half), (half, -half), (half, half), (-half, half), (-half, -half)];
    markers.push(Marker {
        points: corners.iter().map(|&(x, y)| Point::new(x, y, 0.0)).collect(),
        ..Marker::shape(&h, "walls", 0, Marker::LINE_STRIP, Point::default(), Vector3::new(0.05, 0.0, 0.0), WALL_COLOR)
    });

    for (i, s) in world.statics.iter().enumerate() {
        let centre = Point::new(f64::from(s.center[0]), f64::from(s.center[1]), f64::from(s.height) * 0.5);
        let (kind, sx, sy) = match s.shape {
            StaticShape::Box { hx, hy } => (Marker::CUBE, 2.0 * hx, 2.0 * hy),
            StaticShape::Cylinder { r } => (Marker::CYLINDER, 2.0 * r, 2.0 * r),
        };
        let mut m = Marker::shape(
            &h,
            "static",
            i as i32,
            kind,
            centre,
            Vector3::new(f64::from(sx), f64::from(sy), f64::from(s.height)),
            STATIC_COLOR,
        );
        let half_yaw = f64::from(s.yaw) * 0.5;
        m.pose.orientation = Quaternion::new(0.0, 0.0, half_yaw.sin(), half_yaw.cos());
        markers.push(m);
    }

    for (i, d) in world.dynamics.iter().enumerate() {
        let centre = Point::new(f64::from(d.pos[0]), f64::from(d.pos[1]), f64::from(d.z));
        let size = f64::from(2.0 * d.radius);
        markers.push(Marker::shape(
            &h,
            "dynamic",
            i as i32,
            Marker::SPHERE,
            centre,
            Vector3::new(size, size, size),
            DYNAMIC_COLOR,
        ));
        markers.push(parts::velocity_arrow(&h, "dynamic_velocity", i as i32, centre, d.vel));
    }

    let q = env.drone();
    markers.extend(parts::drone(&h, q.pos, [q.vel[0], q.vel[1]], cfg.drone.radius));
    markers.push(parts::goal(&h, env.goal(), q.pos[2], cfg.goal.reach_radius));
    MarkerArray { markers }
}

/// The flight state of `env` (agent `agent_id`) at `stamp_ns`, after the step that applied
/// `accel_cmd` (m/s^2, world frame).
pub fn flight_state(env: &Env, agent_id: u32, accel_cmd: [f32; 2], stamp_ns: u64) -> FlightState {
    let q = env.drone();
    parts::Flight {
        position: q.pos,
        velocity: [q.vel[0], q.vel[1]],
        accel_cmd,
        nearest_return: env.config().encoder.nearest_return(env.map()),
        clearance: env.clearance(),
        goal: Some(env.goal()),
    }
    .state(Header::new(stamp_ns, WORLD_FRAME), agent_id)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::config::SimConfig;
    use crate::scenario::Scenario;
    use dynav_proto::msg::RosMessage;
    use std::sync::Arc;

    fn env() -> Env {
        Env::new(Arc::new(SimConfig::default()), Scenario::Benchmark(1), 11).unwrap()
    }

    #[test]
    fn the_scene_draws_every_obstacle_the_drone_and_the_goal_after_clearing_the_last_one() {
        let e = env();
        let s = scene(&e, 5_000_000_000);
        let w = e.world();
        let count = |ns: &str| s.markers.iter().filter(|m| m.ns == ns).count();
        assert_eq!(s.markers[0].action, Marker::DELETEALL);
        assert_eq!(count("static"), w.statics.len());
        assert_eq!(count("dynamic"), w.dynamics.len());
        assert_eq!(count("dynamic_velocity"), w.dynamics.len());
        assert_eq!((count("drone"), count("goal"), count("walls")), (1, 1, 1));
        assert!(s.markers.iter().all(|m| m.header.frame_id == WORLD_FRAME && m.header.stamp_ns() == 5_000_000_000));
        // Sizes are the simulator's: a ball's diameter, the drone's collision diameter.
        let ball = s.markers.iter().find(|m| m.ns == "dynamic" && m.id == 0).unwrap();
        assert!((ball.scale.x - 2.0 * f64::from(w.dynamics[0].radius)).abs() < 1e-6);
        assert_eq!(ball.pose.position.x, f64::from(w.dynamics[0].pos[0]));
        let drone = s.markers.iter().find(|m| m.ns == "drone").unwrap();
        assert!((drone.scale.x - 0.24).abs() < 1e-6);
        // Statics stand on the ground: centre at half their height.
        let st = s.markers.iter().find(|m| m.ns == "static" && m.id == 0).unwrap();
        assert!((st.pose.position.z - f64::from(w.statics[0].height) * 0.5).abs() < 1e-6);
        // Unit orientations everywhere.
        for m in &s.markers {
            let o = &m.pose.orientation;
            assert!(((o.x * o.x + o.y * o.y + o.z * o.z + o.w * o.w) - 1.0).abs() < 1e-9, "{} {}", m.ns, m.id);
        }
        let back = MarkerArray::from_cdr(&s.to_cdr().unwrap()).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn a_box_turned_by_yaw_gets_the_half_angle_quaternion_about_z() {
        let e = env();
        let s = scene(&e, 0);
        for (i, o) in e.world().statics.iter().enumerate() {
            let m = s.markers.iter().find(|m| m.ns == "static" && m.id == i as i32).unwrap();
            let yaw = 2.0 * m.pose.orientation.z.atan2(m.pose.orientation.w);
            let d = (yaw - f64::from(o.yaw)).rem_euclid(std::f64::consts::TAU);
            assert!(d < 1e-5 || (std::f64::consts::TAU - d) < 1e-5, "static {i}: {yaw} vs {}", o.yaw);
        }
    }

    #[test]
    fn the_flight_state_is_the_simulators_speed_command_clearance_and_goal_distance() {
        let mut e = env();
        for _ in 0..10 {
            e.step([0.5, 0.0]);
        }
        let f = flight_state(&e, 3, [3.0, 4.0], 7);
        let q = e.drone();
        assert_eq!(f.agent_id, 3);
        assert!((f.speed - q.vel[0].hypot(q.vel[1])).abs() < 1e-6 && f.speed > 0.0);
        assert!((f.accel_cmd - 5.0).abs() < 1e-6);
        assert!((f.clearance - e.clearance()).abs() < 1e-6);
        assert!(f.nearest_return > 0.0 && f.nearest_return <= e.config().encoder.d_max);
        let g = e.goal();
        assert!((f.goal_distance - (g[0] - q.pos[0]).hypot(g[1] - q.pos[1])).abs() < 1e-5);
    }
}
