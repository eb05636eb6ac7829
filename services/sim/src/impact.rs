//! How a dynamic obstacle met the drone: the geometry of the collision step, and its summary
//! over a set of episodes (`dynav eval` prints it; issue 10's breakdown of the dynamic hits).
//!
//! A hit is *closed by the drone* when the drone flew towards the obstacle faster than the
//! obstacle moved towards the drone (both along the line between their centres). Where the
//! obstacle was is read against the drone's direction of flight: ahead (within 45 degrees of it),
//! behind (more than 135 degrees off) or beside; a drone slower than [`HOVERING_SPEED`] has no
//! direction of flight and counts as hovering.

use crate::world::World;
use serde::Serialize;

/// Below this speed (m/s) the drone counts as hovering at an impact.
pub const HOVERING_SPEED: f32 = 0.5;

/// The drone and the dynamic obstacle it hit, on the physics step of the collision (world
/// frame, horizontal plane).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Impact {
    /// The drone's velocity, m/s.
    pub drone_velocity: [f32; 2],
    /// The obstacle's velocity, m/s.
    pub obstacle_velocity: [f32; 2],
    /// Unit vector from the drone towards the obstacle's centre (`[1, 0]` if they coincide).
    pub bearing: [f32; 2],
}

/// Where the obstacle was against the drone's direction of flight.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImpactSide {
    /// Within 45 degrees of the direction of flight.
    Ahead,
    /// Between 45 and 135 degrees off it.
    Beside,
    /// More than 135 degrees off it.
    Behind,
    /// The drone was slower than [`HOVERING_SPEED`].
    Hovering,
}

fn dot(a: [f32; 2], b: [f32; 2]) -> f32 {
    a[0] * b[0] + a[1] * b[1]
}

impl Impact {
    /// The impact with the dynamic obstacle whose surface is nearest to the drone at `p` (flight
    /// height `z`), flying at `drone_velocity`; `None` in a world without dynamic obstacles.
    pub fn nearest(world: &World, p: [f32; 2], z: f32, drone_velocity: [f32; 2]) -> Option<Self> {
        let gap = |o: &crate::world::DynamicObstacle| {
            let (dx, dy, dz) = (o.pos[0] - p[0], o.pos[1] - p[1], o.z - z);
            (dx * dx + dy * dy + dz * dz).sqrt() - o.radius
        };
        let o = world.dynamics.iter().min_by(|a, b| gap(a).total_cmp(&gap(b)))?;
        let (dx, dy) = (o.pos[0] - p[0], o.pos[1] - p[1]);
        let d = (dx * dx + dy * dy).sqrt();
        let bearing = if d > 1e-6 { [dx / d, dy / d] } else { [1.0, 0.0] };
        Some(Self { drone_velocity, obstacle_velocity: o.vel, bearing })
    }

    /// How fast the drone flew towards the obstacle, m/s (negative: away from it).
    pub fn drone_approach(&self) -> f32 {
        dot(self.drone_velocity, self.bearing)
    }

    /// How fast the obstacle moved towards the drone, m/s (negative: away from it).
    pub fn obstacle_approach(&self) -> f32 {
        -dot(self.obstacle_velocity, self.bearing)
    }

    /// The speed at which the gap closed: the sum of both approaches, m/s.
    pub fn closing_speed(&self) -> f32 {
        self.drone_approach() + self.obstacle_approach()
    }

    /// The drone's speed, m/s.
    pub fn drone_speed(&self) -> f32 {
        dot(self.drone_velocity, self.drone_velocity).sqrt()
    }

    /// The drone closed the gap faster than the obstacle did.
    pub fn closed_by_drone(&self) -> bool {
        self.drone_approach() > self.obstacle_approach()
    }

    /// Where the obstacle was against the drone's direction of flight.
    pub fn side(&self) -> ImpactSide {
        let speed = self.drone_speed();
        if speed < HOVERING_SPEED {
            return ImpactSide::Hovering;
        }
        let cos = self.drone_approach() / speed;
        let cos45 = std::f32::consts::FRAC_1_SQRT_2;
        if cos > cos45 {
            ImpactSide::Ahead
        } else if cos < -cos45 {
            ImpactSide::Behind
        } else {
            ImpactSide::Beside
        }
    }
}

/// The dynamic hits of a set of episodes: shares of them (0..1) and means over them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct DynamicHits {
    /// Dynamic hits with their geometry.
    pub count: usize,
    /// Share closed by the drone ([`Impact::closed_by_drone`]).
    pub closed_by_drone: f64,
    /// Share with the obstacle ahead of the drone's direction of flight.
    pub ahead: f64,
    /// Share with the obstacle beside it.
    pub beside: f64,
    /// Share with the obstacle behind it.
    pub behind: f64,
    /// Share with the drone hovering (slower than [`HOVERING_SPEED`]).
    pub hovering: f64,
    /// Mean closing speed, m/s.
    pub closing_speed: f64,
    /// Mean of the drone's approach, m/s.
    pub drone_approach: f64,
    /// Mean of the obstacle's approach, m/s.
    pub obstacle_approach: f64,
    /// Mean drone speed, m/s.
    pub drone_speed: f64,
}

impl DynamicHits {
    /// The summary of these impacts (all zero for none).
    pub fn of<'a>(impacts: impl IntoIterator<Item = &'a Impact>) -> Self {
        let mut h = Self::default();
        for i in impacts {
            h.count += 1;
            h.closed_by_drone += f64::from(u8::from(i.closed_by_drone()));
            match i.side() {
                ImpactSide::Ahead => h.ahead += 1.0,
                ImpactSide::Beside => h.beside += 1.0,
                ImpactSide::Behind => h.behind += 1.0,
                ImpactSide::Hovering => h.hovering += 1.0,
            }
            h.closing_speed += f64::from(i.closing_speed());
            h.drone_approach += f64::from(i.drone_approach());
            h.obstacle_approach += f64::from(i.obstacle_approach());
            h.drone_speed += f64::from(i.drone_speed());
        }
        if h.count > 0 {
            let n = h.count as f64;
            for x in [
                &mut h.closed_by_drone,
                &mut h.ahead,
                &mut h.beside,
                &mut h.behind,
                &mut h.hovering,
                &mut h.closing_speed,
                &mut h.drone_approach,
                &mut h.obstacle_approach,
                &mut h.drone_speed,
            ] {
                *x /= n;
            }
        }
        h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn impact(v: [f32; 2], o: [f32; 2], b: [f32; 2]) -> Impact {
        Impact { drone_velocity: v, obstacle_velocity: o, bearing: b }
    }

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-6, "{a} != {b}");
    }

    #[test]
    fn a_head_on_hit_splits_its_closing_speed_between_the_two() {
        // The drone flies east at 3 m/s into an obstacle 1 m east moving west at 1 m/s.
        let i = impact([3.0, 0.0], [-1.0, 0.0], [1.0, 0.0]);
        assert_eq!((i.drone_approach(), i.obstacle_approach(), i.closing_speed()), (3.0, 1.0, 4.0));
        assert!(i.closed_by_drone());
        assert_eq!(i.side(), ImpactSide::Ahead);
    }

    #[test]
    fn an_obstacle_from_behind_or_the_side_closes_the_gap_itself() {
        // Flying north at 2 m/s, hit from the south by an obstacle at 4 m/s: behind.
        let i = impact([0.0, 2.0], [0.0, 4.0], [0.0, -1.0]);
        assert_eq!((i.drone_approach(), i.obstacle_approach()), (-2.0, 4.0));
        assert!(!i.closed_by_drone());
        assert_eq!(i.side(), ImpactSide::Behind);
        // Flying east at 3 m/s, hit from the north by an obstacle moving south at 2 m/s: beside,
        // and the drone's own motion does not approach it at all.
        let i = impact([3.0, 0.0], [0.0, -2.0], [0.0, 1.0]);
        assert_eq!((i.drone_approach(), i.obstacle_approach()), (0.0, 2.0));
        assert_eq!(i.side(), ImpactSide::Beside);
        // 44 and 46 degrees off the direction of flight.
        let at = |deg: f32| impact([1.0, 0.0], [0.0, 0.0], [deg.to_radians().cos(), deg.to_radians().sin()]).side();
        assert_eq!(
            (at(44.0), at(46.0), at(134.0), at(136.0)),
            (ImpactSide::Ahead, ImpactSide::Beside, ImpactSide::Beside, ImpactSide::Behind)
        );
    }

    #[test]
    fn a_drone_slower_than_half_a_metre_per_second_is_hovering() {
        assert_eq!(impact([0.3, 0.3], [1.0, 0.0], [-1.0, 0.0]).side(), ImpactSide::Hovering);
        assert_eq!(impact([0.5, 0.0], [1.0, 0.0], [-1.0, 0.0]).side(), ImpactSide::Behind);
    }

    #[test]
    fn the_summary_takes_shares_and_means_over_the_hits() {
        let hits = [
            impact([3.0, 0.0], [-1.0, 0.0], [1.0, 0.0]), // ahead, by the drone, closing 4
            impact([0.0, 2.0], [0.0, 4.0], [0.0, -1.0]), // behind, by the obstacle, closing 2
            impact([0.0, 0.0], [2.0, 0.0], [-1.0, 0.0]), // hovering, by the obstacle, closing 2
            impact([3.0, 0.0], [0.0, -2.0], [0.0, 1.0]), // beside, by the obstacle, closing 2
        ];
        let h = DynamicHits::of(&hits);
        assert_eq!(h.count, 4);
        close(h.closed_by_drone, 0.25);
        close(h.ahead, 0.25);
        close(h.beside, 0.25);
        close(h.behind, 0.25);
        close(h.hovering, 0.25);
        close(h.closing_speed, 2.5);
        close(h.drone_approach, (3.0 - 2.0 + 0.0 + 0.0) / 4.0);
        close(h.obstacle_approach, (1.0 + 4.0 + 2.0 + 2.0) / 4.0);
        close(h.drone_speed, (3.0 + 2.0 + 0.0 + 3.0) / 4.0);
        assert_eq!(DynamicHits::of(&[]), DynamicHits::default());
    }
}
