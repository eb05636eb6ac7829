//! The speed governor on the policy's command, applied where the command leaves the policy: by
//! the simulator's step (`[drone] speed_limit`) and by the drone bridge to each policy reply
//! (`speed_limit`), so that a policy trained with it flies the same in both.

/// The speed governor: a limit on the horizontal speed that the policy's acceleration command
/// may reach. The command `a` is held for one decision of `dt` seconds.
/// When the speed it would reach, `|v + a dt|`, exceeds the limit, the command is replaced by the
/// one that reaches the same direction at the limit: `a' = (v_lim - v) / dt` with
/// `v_lim = (v + a dt) limit / |v + a dt|`. So the drone may still turn and brake freely at the
/// limit, and it brakes back to the limit when it is above it. Each axis of `a'` is then clamped
/// to `±a_max`, as every command is.
///
/// The governed command (m/s^2) for the command `accel` (m/s^2) at the horizontal velocity
/// `velocity` (m/s), held for `dt` seconds, with the speed `limit` (m/s) and the per-axis bound
/// `a_max` (m/s^2). A `limit` that is not positive and finite turns the governor off (the
/// command is only clamped), a non-finite velocity leaves the command to the clamp, and a
/// non-finite axis of the command is 0.
pub fn govern_speed(accel: [f32; 2], velocity: [f32; 2], limit: f32, dt: f32, a_max: f32) -> [f32; 2] {
    let clamp = |a: [f32; 2]| [a[0].clamp(-a_max, a_max), a[1].clamp(-a_max, a_max)];
    // A non-finite axis commands nothing on that axis (as the simulator clips an action).
    let accel = accel.map(|a| if a.is_finite() { a } else { 0.0 });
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
        // A non-finite command axis commands nothing there, governed or not.
        assert_eq!(govern_speed([f32::NAN, 2.0], [1.0, 0.0], 3.0, 0.05, 6.0), [0.0, 2.0]);
        assert_eq!(govern_speed([f32::INFINITY, 2.0], [1.0, 0.0], 0.0, 0.05, 6.0), [0.0, 2.0]);
    }
}
