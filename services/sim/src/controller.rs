//! The built-in straight-to-goal controller: flies at a cruise speed straight at the goal and
//! brakes to stop on it. It ignores obstacles; it is the naive baseline and the default pilot of
//! `dynav sim` when no policy is named.

/// Velocity-tracking goal seeker working on the observation (`state`, `command`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoalSeeker {
    /// Cruise speed, m/s.
    pub cruise_speed: f32,
    /// Deceleration planned for stopping at the goal, m/s^2.
    pub braking: f32,
    /// Velocity-error gain, 1/s.
    pub gain: f32,
}

impl Default for GoalSeeker {
    fn default() -> Self {
        Self { cruise_speed: 3.0, braking: 2.0, gain: 2.0 }
    }
}

impl GoalSeeker {
    /// Action in [-1, 1]^2 (acceleration / `a_max`) from the state `[v_x, v_y, ..]` and the
    /// command `goal - position`.
    pub fn act(&self, state: &[f32], command: &[f32], a_max: f32) -> [f32; 2] {
        let (vx, vy) = (state[0], state[1]);
        let (gx, gy) = (command[0], command[1]);
        let g = (gx * gx + gy * gy).sqrt();
        let speed = self.cruise_speed.min((2.0 * self.braking * g).sqrt());
        let (dx, dy) = if g > 1e-6 { (gx / g, gy / g) } else { (0.0, 0.0) };
        let a = track_velocity([dx * speed, dy * speed], [vx, vy], self.gain, a_max);
        [a[0] / a_max, a[1] / a_max]
    }
}

/// The velocity-tracking law of the hand-written pilots: `gain (u - v)`, its norm clipped to
/// `a_max` (m/s^2).
pub fn track_velocity(u: [f32; 2], v: [f32; 2], gain: f32, a_max: f32) -> [f32; 2] {
    let a = [gain * (u[0] - v[0]), gain * (u[1] - v[1])];
    let n = (a[0] * a[0] + a[1] * a[1]).sqrt();
    if n > a_max {
        [a[0] * a_max / n, a[1] * a_max / n]
    } else {
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accelerates_towards_the_goal_and_brakes_near_it() {
        let c = GoalSeeker::default();
        let a = c.act(&[0.0, 0.0, 0.0, 0.0], &[10.0, 0.0], 6.0);
        assert!((a[0] - 1.0).abs() < 1e-6 && a[1].abs() < 1e-6, "{a:?}"); // 2*3 = 6 = a_max
                                                                          // At cruise speed far away: no acceleration.
        let a = c.act(&[3.0, 0.0, 0.0, 0.0], &[10.0, 0.0], 6.0);
        assert!(a[0].abs() < 1e-6);
        // Close to the goal at speed: brake.
        let a = c.act(&[3.0, 0.0, 0.0, 0.0], &[0.5, 0.0], 6.0);
        assert!(a[0] < -0.5);
        // On the goal at rest: nothing.
        assert_eq!(c.act(&[0.0; 4], &[0.0, 0.0], 6.0), [0.0, 0.0]);
    }
}
