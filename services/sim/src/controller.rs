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

/// The speed governor (`[drone] speed_limit`): a limit on the horizontal speed that the policy's
/// acceleration command may reach. The command `a` is held for one decision of `dt` seconds.
/// When the speed it would reach, `|v + a dt|`, exceeds the limit, the command is replaced by the
/// one that reaches the same direction at the limit: `a' = (v_lim - v) / dt` with
/// `v_lim = (v + a dt) limit / |v + a dt|`. So the drone may still turn and brake freely at the
/// limit, and it brakes back to the limit when it is above it. Each axis of `a'` is then clamped
/// to `±a_max`, as every command is. The simulator applies it. The drone bridge does not yet,
/// so it is an evaluation lever, not a flight feature.
///
/// The governed command (m/s^2) for the command `accel` (m/s^2) at the horizontal velocity
/// `velocity` (m/s), held for `dt` seconds, with the speed `limit` (m/s) and the per-axis bound
/// `a_max` (m/s^2). A `limit` that is not positive and finite turns the governor off (the
/// command is only clamped), and a non-finite velocity leaves the command to the clamp.
pub fn govern_speed(accel: [f32; 2], velocity: [f32; 2], limit: f32, dt: f32, a_max: f32) -> [f32; 2] {
    let clamp = |a: [f32; 2]| [a[0].clamp(-a_max, a_max), a[1].clamp(-a_max, a_max)];
    let on = limit.is_finite() && limit > 0.0 && dt.is_finite() && dt > 0.0;
    if !on || !velocity.iter().all(|v| v.is_finite()) {
        return clamp(accel);
    }
    let next = [velocity[0] + accel[0] * dt, velocity[1] + accel[1] * dt];
    let speed = (next[0] * next[0] + next[1] * next[1]).sqrt();
    if speed <= limit {
        return clamp(accel);
    }
    let s = limit / speed;
    clamp([(next[0] * s - velocity[0]) / dt, (next[1] * s - velocity[1]) / dt])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn below_the_limit_the_command_passes() {
        assert_eq!(govern_speed([6.0, 0.0], [1.0, 0.0], 3.0, 0.05, 6.0), [6.0, 0.0]);
        // Off: only clamped.
        assert_eq!(govern_speed([9.0, -9.0], [5.0, 0.0], 0.0, 0.05, 6.0), [6.0, -6.0]);
    }

    #[test]
    fn at_the_limit_it_keeps_the_speed_and_lets_the_drone_turn_and_brake() {
        // Flying east at 3 m/s and pushing on: no more acceleration along the velocity.
        let a = govern_speed([6.0, 0.0], [3.0, 0.0], 3.0, 0.05, 6.0);
        assert!(a[0].abs() < 1e-5 && a[1].abs() < 1e-6, "{a:?}");
        // Pushing north instead: v + a dt = (3, 0.3), |.| = 3.01496; scaled back to 3 m/s:
        // (2.98507, 0.29851), so a' = (-0.29851, 5.97015) m/s^2.
        let a = govern_speed([0.0, 6.0], [3.0, 0.0], 3.0, 0.05, 6.0);
        assert!((a[0] + 0.298_51).abs() < 1e-3 && (a[1] - 5.970_15).abs() < 1e-3, "{a:?}");
        // Braking is never limited.
        assert_eq!(govern_speed([-6.0, 0.0], [3.0, 0.0], 3.0, 0.05, 6.0), [-6.0, 0.0]);
    }

    #[test]
    fn above_the_limit_it_brakes_back_within_a_max() {
        // At 5 m/s with a 3 m/s limit, the governed command aims at 3 m/s in one decision,
        // (3 - 5) / 0.05 = -40 m/s^2, clamped to -6.
        assert_eq!(govern_speed([0.0, 0.0], [5.0, 0.0], 3.0, 0.05, 6.0), [-6.0, 0.0]);
        // Just above: exactly back to the limit.
        let a = govern_speed([0.0, 0.0], [3.1, 0.0], 3.0, 0.05, 6.0);
        assert!((a[0] + 2.0).abs() < 1e-4 && a[1] == 0.0, "{a:?}");
        // A non-finite velocity leaves the command to the clamp.
        assert_eq!(govern_speed([7.0, 0.0], [f32::NAN, 0.0], 3.0, 0.05, 6.0), [6.0, 0.0]);
    }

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
