//! Frame conversions between dynav's ENU world frame W (DESIGN §3: x east, y north, z up) and
//! PX4's local NED frame (x north, y east, z down).

/// An ENU vector in NED: `(n, e, d) = (y, x, -z)`.
pub fn enu_to_ned(v: [f32; 3]) -> [f32; 3] {
    [v[1], v[0], -v[2]]
}

/// A NED vector in ENU: `(x, y, z) = (e, n, -d)`.
pub fn ned_to_enu(v: [f32; 3]) -> [f32; 3] {
    [v[1], v[0], -v[2]]
}

/// A yaw angle (radians, ENU: counter-clockwise from east) as a NED heading (clockwise from
/// north): `psi_ned = pi/2 - psi_enu`, wrapped to (-pi, pi].
pub fn yaw_enu_to_ned(yaw: f32) -> f32 {
    wrap(std::f32::consts::FRAC_PI_2 - yaw)
}

/// Wraps an angle to (-pi, pi].
pub fn wrap(a: f32) -> f32 {
    let tau = std::f32::consts::TAU;
    let mut a = a % tau;
    if a <= -std::f32::consts::PI {
        a += tau;
    } else if a > std::f32::consts::PI {
        a -= tau;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn enu_and_ned_by_hand() {
        // 1 m/s^2 east, 2 north, 3 up -> NED (north 2, east 1, down -3).
        assert_eq!(enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0]);
        assert_eq!(ned_to_enu(enu_to_ned([1.0, 2.0, 3.0])), [1.0, 2.0, 3.0]);
        // Facing east (ENU yaw 0) is NED heading 90 deg; facing north is heading 0.
        assert!((yaw_enu_to_ned(0.0) - std::f32::consts::FRAC_PI_2).abs() < 1e-6);
        assert!(yaw_enu_to_ned(std::f32::consts::FRAC_PI_2).abs() < 1e-6);
        assert!((wrap(3.5 * std::f32::consts::PI) + 0.5 * std::f32::consts::PI).abs() < 1e-5);
    }
}
