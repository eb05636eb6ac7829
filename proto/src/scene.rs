//! What viewers draw and plot of an agent, the same for a simulated agent and a real drone: the
//! parts of its 3-D scene (`dynav/agent/{id}/scene`, a `visualization_msgs/MarkerArray` that
//! Foxglove's and RViz's 3-D views draw) that every agent has — the drone, its velocity and its
//! goal — and its flight state (`dynav/agent/{id}/flight`, `dynav_msgs/FlightState`).
//!
//! The simulator adds its obstacles to the scene (`dynav_sim::scene`); the drone bridge, which
//! knows no obstacles, publishes these parts alone (the point cloud shows what it sees). A scene
//! replaces the previous one whole: it starts with [`Marker::delete_all`].
//!
//! Namespaces (with the marker id, the identity of a shape across scenes): `walls`, `static`,
//! `dynamic`, `dynamic_velocity`, `drone`, `drone_velocity`, `goal`.

use crate::msg::dynav_msgs::FlightState;
use crate::msg::geometry_msgs::{Point, Vector3};
use crate::msg::std_msgs::{ColorRGBA, Header};
use crate::msg::visualization_msgs::Marker;

/// Colour of the static obstacles.
pub const STATIC_COLOR: ColorRGBA = ColorRGBA::new(0.55, 0.55, 0.58, 0.9);
/// Colour of the dynamic obstacles.
pub const DYNAMIC_COLOR: ColorRGBA = ColorRGBA::new(1.0, 0.55, 0.1, 0.9);
/// Colour of the drone.
pub const DRONE_COLOR: ColorRGBA = ColorRGBA::new(0.15, 0.45, 1.0, 1.0);
/// Colour of the goal.
pub const GOAL_COLOR: ColorRGBA = ColorRGBA::new(0.1, 0.8, 0.3, 0.6);
/// Colour of the arena's walls.
pub const WALL_COLOR: ColorRGBA = ColorRGBA::new(0.3, 0.3, 0.3, 1.0);
/// Colour of the velocity arrows.
pub const VELOCITY_COLOR: ColorRGBA = ColorRGBA::new(1.0, 1.0, 1.0, 0.8);

/// Radius a real drone is drawn with, m: the paper's 240 mm frame (the simulator draws its
/// configured collision radius).
pub const DRONE_RADIUS: f32 = 0.12;
/// Radius of the goal disc drawn for a real drone, m (the simulator draws its reach radius,
/// 0.5 m by default).
pub const GOAL_RADIUS: f32 = 0.5;

/// Length of a velocity arrow per m/s of speed, seconds: the arrow ends where the body will be
/// after this long at its current velocity.
pub const ARROW_SECONDS: f64 = 0.5;

/// A point from f32 coordinates.
pub fn point(p: [f32; 3]) -> Point {
    Point::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
}

/// A horizontal velocity arrow from `from`, [`ARROW_SECONDS`] long.
pub fn velocity_arrow(header: &Header, ns: &str, id: i32, from: Point, vel: [f32; 2]) -> Marker {
    let to = Point::new(from.x + f64::from(vel[0]) * ARROW_SECONDS, from.y + f64::from(vel[1]) * ARROW_SECONDS, from.z);
    Marker {
        points: vec![from, to],
        // Shaft diameter, head diameter, head length.
        ..Marker::shape(header, ns, id, Marker::ARROW, Point::default(), Vector3::new(0.04, 0.1, 0.1), VELOCITY_COLOR)
    }
}

/// The drone (a sphere of its collision `radius` at `position`) and its velocity arrow.
pub fn drone(header: &Header, position: [f32; 3], velocity: [f32; 2], radius: f32) -> [Marker; 2] {
    let at = point(position);
    let d = f64::from(2.0 * radius);
    [
        Marker::shape(header, "drone", 0, Marker::SPHERE, at, Vector3::new(d, d, d), DRONE_COLOR),
        velocity_arrow(header, "drone_velocity", 0, at, velocity),
    ]
}

/// The goal: a flat disc of the reach radius at height `z`.
pub fn goal(header: &Header, goal: [f32; 2], z: f32, reach_radius: f32) -> Marker {
    let d = f64::from(2.0 * reach_radius);
    Marker::shape(
        header,
        "goal",
        0,
        Marker::CYLINDER,
        point([goal[0], goal[1], z]),
        Vector3::new(d, d, 0.05),
        GOAL_COLOR,
    )
}

/// What a flight state is computed from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Flight {
    /// Drone position, m (world frame).
    pub position: [f32; 3],
    /// Horizontal velocity, m/s.
    pub velocity: [f32; 2],
    /// Horizontal acceleration command applied, m/s^2.
    pub accel_cmd: [f32; 2],
    /// Nearest return the map counts, m ([`crate::encoder::EncoderConfig::nearest_return`]).
    pub nearest_return: f32,
    /// True clearance, m; NaN where not known.
    pub clearance: f32,
    /// The goal, if any.
    pub goal: Option<[f32; 2]>,
}

impl Flight {
    /// The flight state of agent `agent_id` (speeds and the command as magnitudes, the goal as
    /// a horizontal distance, NaN without a goal).
    pub fn state(&self, header: Header, agent_id: u32) -> FlightState {
        let p = self.position;
        FlightState {
            header,
            agent_id,
            speed: self.velocity[0].hypot(self.velocity[1]),
            accel_cmd: self.accel_cmd[0].hypot(self.accel_cmd[1]),
            nearest_return: self.nearest_return,
            clearance: self.clearance,
            goal_distance: self.goal.map_or(f32::NAN, |g| (g[0] - p[0]).hypot(g[1] - p[1])),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_arrow_ends_where_the_body_is_half_a_second_later() {
        let h = Header::new(1, "world");
        let a = velocity_arrow(&h, "v", 2, Point::new(1.0, 2.0, 1.5), [4.0, -2.0]);
        assert_eq!(a.kind, Marker::ARROW);
        assert_eq!(a.points, vec![Point::new(1.0, 2.0, 1.5), Point::new(3.0, 1.0, 1.5)]);
    }

    #[test]
    fn the_drone_is_a_sphere_of_its_collision_diameter_and_the_goal_a_disc_of_the_reach_diameter() {
        let h = Header::new(1, "world");
        let [body, vel] = drone(&h, [1.0, -1.0, 1.5], [0.0, 2.0], 0.12);
        assert_eq!((body.ns.as_str(), body.kind, body.action), ("drone", Marker::SPHERE, Marker::ADD));
        assert!((body.scale.x - 0.24).abs() < 1e-7 && body.scale.x == body.scale.z);
        assert_eq!(body.pose.position, Point::new(1.0, -1.0, 1.5));
        assert_eq!(vel.points[1], Point::new(1.0, 0.0, 1.5));
        let g = goal(&h, [10.0, 5.0], 1.5, 0.5);
        assert_eq!((g.kind, g.scale.x, g.pose.position), (Marker::CYLINDER, 1.0, Point::new(10.0, 5.0, 1.5)));
    }

    #[test]
    fn flight_state_by_hand() {
        let mut flight = Flight {
            position: [1.0, 1.0, 1.5],
            velocity: [3.0, 4.0],
            accel_cmd: [-6.0, 8.0],
            nearest_return: 2.5,
            clearance: f32::NAN,
            goal: Some([4.0, 5.0]),
        };
        let f = flight.state(Header::new(5, "world"), 4);
        assert_eq!((f.agent_id, f.speed, f.accel_cmd, f.nearest_return, f.goal_distance), (4, 5.0, 10.0, 2.5, 5.0));
        assert!(f.clearance.is_nan());
        flight.goal = None;
        assert!(flight.state(Header::new(5, "world"), 4).goal_distance.is_nan());
    }
}
