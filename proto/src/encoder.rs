//! Lidar obstacle-map encoder (DESIGN §4, paper Sec. III-B, eq. (1)-(3)).
//!
//! A lidar sub-scan `P_k` arrives in the body frame B (FLU). It is rotated into the horizontal frame
//! H (the world's ENU axes, centred on the drone) with the full SO(3) attitude `R_k` of the same
//! instant. A sliding window keeps the last `j` sub-scans. For every point `p` of the window the
//! azimuth `theta = atan2(p_y, p_x)` in `[0, 2*pi)` picks one of `n` equal sectors; sector `s`
//! (0-based here) covers `[2*pi*s/n, 2*pi*(s+1)/n)`, so a point exactly on a boundary belongs to the
//! sector that starts there. A point counts when `||p|| < d_max` and its height relative to the drone
//! lies in `[-h, h]` (the paper's `z in [z_q - h, z_q + h]`, with H centred on the drone). Then
//! `D_s = min ||p|| / d_max` over the counted points of sector `s`, or `1` when there are none, and
//! `O(k) = [D_0 .. D_{n-1}]`. The map `M(k)` holds the last `m` vectors, newest first, as an
//! `n x m` row-major f32 image: `map[s * m + age]`, row = sector, column = age. Columns older than
//! the first sub-scan are `1` (free).
//!
//! Without motion compensation (the paper's method) every sub-scan stays where it was measured,
//! relative to the drone at that instant. With [`EncoderConfig::motion_compensation`] on, points of
//! older sub-scans in the window are translated by the odometry (`position_i - position_k`) so they
//! stay aligned with the world while the drone moves.
//!
//! This is the one implementation of the encoder: the simulator and the drone bridge both use it.

use crate::ProtoError;
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Parameters of the obstacle-map encoder. Defaults are the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EncoderConfig {
    /// Number of azimuth sectors `n` (rows of the map).
    pub sectors: usize,
    /// Number of history frames `m` (columns of the map), newest first.
    pub history: usize,
    /// Sliding-window length `j` in sub-scans (2 = one full 100 ms Mid-360 pattern at 20 Hz).
    pub window: usize,
    /// Range normalisation and cut-off `d_max` in metres.
    pub d_max: f32,
    /// Half height `h` of the flight band in metres.
    pub z_half_band: f32,
    /// Translate older sub-scans of the window by the odometry.
    pub motion_compensation: bool,
}

impl Default for EncoderConfig {
    fn default() -> Self {
        Self { sectors: 36, history: 36, window: 2, d_max: 10.0, z_half_band: 1.0, motion_compensation: false }
    }
}

impl EncoderConfig {
    /// Checks that the parameters describe a usable encoder.
    pub fn validate(&self) -> Result<(), ProtoError> {
        let bad = |what: String| Err(ProtoError::InvalidConfig(what));
        if self.sectors < 3 || self.sectors > 4096 {
            return bad(format!("encoder.sectors must be in 3..=4096, got {}", self.sectors));
        }
        if self.history == 0 || self.history > 4096 {
            return bad(format!("encoder.history must be in 1..=4096, got {}", self.history));
        }
        if self.window == 0 || self.window > 64 {
            return bad(format!("encoder.window must be in 1..=64, got {}", self.window));
        }
        if !(self.d_max.is_finite() && self.d_max > 0.0) {
            return bad(format!("encoder.d_max must be a positive finite number, got {}", self.d_max));
        }
        if !(self.z_half_band.is_finite() && self.z_half_band >= 0.0) {
            return bad(format!("encoder.z_half_band must be a non-negative finite number, got {}", self.z_half_band));
        }
        Ok(())
    }

    /// Canonical text of every parameter that changes what the network sees. Two encoders with the
    /// same text produce the same maps from the same scans.
    pub fn spec_string(&self) -> String {
        format!(
            "dynav-encoder/v1 sectors={} history={} window={} d_max={:?} z_half_band={:?} motion_compensation={}",
            self.sectors, self.history, self.window, self.d_max, self.z_half_band, self.motion_compensation
        )
    }

    /// Number of f32 values in one map (`sectors * history`).
    pub fn map_len(&self) -> usize {
        self.sectors * self.history
    }

    /// Horizontal distance in metres to the nearest return that the newest column of `map` (a
    /// map of this encoder) counts: `d_max * min_s D_s(k)`, `d_max` when it counts none.
    pub fn nearest_return(&self, map: &[f32]) -> f32 {
        map.iter().step_by(self.history.max(1)).take(self.sectors).fold(1.0f32, |m, &d| m.min(d)) * self.d_max
    }
}

/// One sub-scan kept in the window, already rotated into H.
#[derive(Debug, Clone, Default)]
struct WindowScan {
    /// Points in H relative to the drone at capture time (kept only with motion compensation).
    points: Vec<[f32; 3]>,
    /// Drone position in W at capture time.
    position: Vector3<f32>,
    /// Per-sector minimum range of this sub-scan alone (used without motion compensation).
    sector_min: Vec<f32>,
}

/// The stateful encoder: sliding window of sub-scans plus the map history.
#[derive(Debug, Clone)]
pub struct ObstacleEncoder {
    config: EncoderConfig,
    /// Unit vectors of the sector boundaries: `boundaries[s] = (cos, sin)(2*pi*s/n)`.
    boundaries: Vec<[f32; 2]>,
    /// When `n` is a multiple of 4: the boundaries strictly inside the first quadrant, for the
    /// division-free sector lookup (a direction is rotated into [0, 90 deg) and the boundaries it
    /// is not clockwise of are counted).
    quarter: Option<Vec<[f32; 2]>>,
    window: VecDeque<WindowScan>,
    spare: Vec<WindowScan>,
    /// Current distance vector `O(k)`, normalised.
    current: Vec<f32>,
    /// `n x m` map, row-major, newest column first.
    map: Vec<f32>,
    frames: u64,
    /// Scratch: indices of the points that pass the range and band tests.
    kept: Vec<u32>,
}

impl ObstacleEncoder {
    /// Creates an encoder with an empty window and a free (all ones) map.
    pub fn new(config: EncoderConfig) -> Result<Self, ProtoError> {
        config.validate()?;
        let n = config.sectors;
        let boundaries = (0..n)
            .map(|s| {
                let a = std::f64::consts::TAU * s as f64 / n as f64;
                [a.cos() as f32, a.sin() as f32]
            })
            .collect();
        let quarter = (n.is_multiple_of(4) && n / 4 <= 64).then(|| {
            (1..n / 4)
                .map(|b| {
                    let a = std::f64::consts::TAU * b as f64 / n as f64;
                    [a.cos() as f32, a.sin() as f32]
                })
                .collect()
        });
        Ok(Self {
            boundaries,
            quarter,
            window: VecDeque::with_capacity(config.window + 1),
            spare: Vec::new(),
            current: vec![1.0; n],
            map: vec![1.0; config.map_len()],
            frames: 0,
            kept: Vec::new(),
            config,
        })
    }

    /// The configuration this encoder runs with.
    pub fn config(&self) -> &EncoderConfig {
        &self.config
    }

    /// Forgets every sub-scan and frees the map (start of an episode).
    pub fn reset(&mut self) {
        while let Some(scan) = self.window.pop_front() {
            self.spare.push(scan);
        }
        self.current.fill(1.0);
        self.map.fill(1.0);
        self.frames = 0;
    }

    /// Number of sub-scans pushed since the last reset.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Adds sub-scan `k`: `points_body` in B, `attitude` the body-to-world rotation at capture time,
    /// `position` the drone position in W (used only by motion compensation). Updates `O(k)` and
    /// shifts it into the map; returns `O(k)`.
    pub fn push(
        &mut self,
        points_body: &[[f32; 3]],
        attitude: &UnitQuaternion<f32>,
        position: &Vector3<f32>,
    ) -> &[f32] {
        let n = self.config.sectors;
        let mut scan = self.spare.pop().unwrap_or_default();
        scan.position = *position;
        scan.sector_min.clear();
        scan.sector_min.resize(n, f32::INFINITY);
        scan.points.clear();

        let rot = attitude.to_rotation_matrix();
        let r = rot.matrix();
        let (r00, r01, r02) = (r[(0, 0)], r[(0, 1)], r[(0, 2)]);
        let (r10, r11, r12) = (r[(1, 0)], r[(1, 1)], r[(1, 2)]);
        let (r20, r21, r22) = (r[(2, 0)], r[(2, 1)], r[(2, 2)]);
        let h = self.config.z_half_band;
        let d_max2 = self.config.d_max * self.config.d_max;
        let keep_points = self.config.motion_compensation;

        if keep_points {
            // Older scans may move into range or into the band once translated: keep every
            // finite point, rotated, and filter when the window is evaluated.
            for p in points_body {
                let [x, y, z] = *p;
                if (x * x + y * y + z * z).is_finite() {
                    scan.points.push([
                        r00 * x + r01 * y + r02 * z,
                        r10 * x + r11 * y + r12 * z,
                        r20 * x + r21 * y + r22 * z,
                    ]);
                }
            }
        }
        const LANES: usize = 8;
        // Pass 1: indices of the points in range and in the band, eight points at a time so the
        // arithmetic vectorises; the norm is rotation invariant, so only the height needs the
        // rotation here.
        let mut kept = std::mem::take(&mut self.kept);
        kept.clear();
        let test = |p: &[f32; 3]| {
            let [x, y, z] = *p;
            let d2 = x * x + y * y + z * z;
            let zh = r20 * x + r21 * y + r22 * z;
            (d2 < d_max2) & (zh.abs() <= h)
        };
        let chunks = points_body.chunks_exact(LANES);
        let tail = chunks.remainder();
        for (c, chunk) in chunks.enumerate() {
            // Structure-of-arrays copy of the chunk, so the tests below vectorise.
            let flat = chunk.as_flattened();
            let (mut x, mut y, mut z) = ([0f32; LANES], [0f32; LANES], [0f32; LANES]);
            for j in 0..LANES {
                x[j] = flat[3 * j];
                y[j] = flat[3 * j + 1];
                z[j] = flat[3 * j + 2];
            }
            let mut keep = [0u32; LANES];
            for j in 0..LANES {
                let d2 = x[j] * x[j] + y[j] * y[j] + z[j] * z[j];
                let zh = r20 * x[j] + r21 * y[j] + r22 * z[j];
                keep[j] = ((d2 < d_max2) & (zh.abs() <= h)) as u32;
            }
            let mut mask = 0u32;
            for (j, k) in keep.iter().enumerate() {
                mask |= k << j;
            }
            while mask != 0 {
                kept.push((c * LANES) as u32 + mask.trailing_zeros());
                mask &= mask - 1;
            }
        }
        let base = points_body.len() - tail.len();
        for (j, p) in tail.iter().enumerate() {
            if test(p) {
                kept.push((base + j) as u32);
            }
        }
        // Pass 2: sector and squared-range minimum of the kept points (one square root per
        // sector at the end, not one per point).
        for &i in &kept {
            let [x, y, z] = points_body[i as usize];
            let xh = r00 * x + r01 * y + r02 * z;
            let yh = r10 * x + r11 * y + r12 * z;
            let s = self.sector_of(xh, yh);
            let m = &mut scan.sector_min[s];
            *m = m.min(x * x + y * y + z * z);
        }
        self.kept = kept;
        for m in &mut scan.sector_min {
            *m = m.sqrt();
        }

        self.window.push_back(scan);
        while self.window.len() > self.config.window {
            if let Some(old) = self.window.pop_front() {
                self.spare.push(old);
            }
        }
        self.evaluate_window();
        self.shift_history();
        self.frames += 1;
        &self.current
    }

    /// `O(k)` of the last push (all ones before the first).
    pub fn current(&self) -> &[f32] {
        &self.current
    }

    /// The map `M(k)`: `sectors x history` row-major, `map[s * history + age]`, newest first.
    pub fn map(&self) -> &[f32] {
        &self.map
    }

    /// Sector index of a horizontal direction, exactly per the half-open sector intervals.
    #[inline]
    pub fn sector_of(&self, x: f32, y: f32) -> usize {
        if let Some(q) = &self.quarter {
            return Self::sector_by_quadrant(q, x, y);
        }
        let n = self.config.sectors;
        let theta = fast_atan2(y, x);
        let theta = if theta < 0.0 { theta + std::f32::consts::TAU } else { theta };
        let t = theta * (n as f32 / std::f32::consts::TAU);
        let mut s = t as usize;
        // Clear of a boundary by more than the approximation error: done.
        let f = t - s as f32;
        if s < n && f > 1e-3 && f < 1.0 - 1e-3 {
            return s;
        }
        if s >= n {
            s = n - 1;
        }
        // The approximation is within 1e-4 rad; settle boundary cases with exact half-plane tests:
        // p is in sector s iff it is not clockwise of boundary s and clockwise of boundary s+1.
        for _ in 0..2 {
            let [c0, s0] = self.boundaries[s];
            if c0 * y - s0 * x < 0.0 && !(x == 0.0 && y == 0.0) {
                s = (s + n - 1) % n;
                continue;
            }
            let [c1, s1] = self.boundaries[(s + 1) % n];
            if c1 * y - s1 * x >= 0.0 && !(x == 0.0 && y == 0.0) {
                s = (s + 1) % n;
                continue;
            }
            break;
        }
        s
    }

    /// Exact, division-free sector lookup for `n = 4 m`: rotate the direction by a multiple of 90
    /// degrees into [0, 90) (rotations keep the half-open intervals), then count the quadrant's
    /// inner boundaries it is not clockwise of.
    #[inline]
    fn sector_by_quadrant(inner: &[[f32; 2]], x: f32, y: f32) -> usize {
        let upper = y > 0.0 || (y == 0.0 && x > 0.0); // theta in [0, 180)
        let (q, xr, yr) = match (upper, x > 0.0, x < 0.0) {
            (true, true, _) => (0, x, y),
            (true, false, _) => (1, y, -x),
            (false, _, true) => (2, -x, -y),
            (false, _, false) => (3, -y, x),
        };
        let mut j = 0;
        for [c, s] in inner {
            j += (c * yr - s * xr >= 0.0) as usize;
        }
        let sector = q * (inner.len() + 1) + j;
        if x == 0.0 && y == 0.0 {
            0
        } else {
            sector
        }
    }

    fn evaluate_window(&mut self) {
        let n = self.config.sectors;
        let inv = 1.0 / self.config.d_max;
        if !self.config.motion_compensation {
            self.current.fill(f32::INFINITY);
            for scan in &self.window {
                for (c, &m) in self.current.iter_mut().zip(&scan.sector_min) {
                    if m < *c {
                        *c = m;
                    }
                }
            }
        } else {
            let h = self.config.z_half_band;
            let d_max2 = self.config.d_max * self.config.d_max;
            let newest = self.window.back().map(|s| s.position).unwrap_or_default();
            let mut current = std::mem::take(&mut self.current);
            current.fill(f32::INFINITY);
            let last = self.window.len().saturating_sub(1);
            for (i, scan) in self.window.iter().enumerate() {
                if i == last {
                    // The newest scan needs no translation: its minima are already known.
                    for (c, &m) in current.iter_mut().zip(&scan.sector_min) {
                        if m < *c {
                            *c = m;
                        }
                    }
                    continue;
                }
                let off = scan.position - newest;
                for p in &scan.points {
                    let (x, y, z) = (p[0] + off.x, p[1] + off.y, p[2] + off.z);
                    let d2 = x * x + y * y + z * z;
                    if !(d2 < d_max2 && z >= -h && z <= h) {
                        continue;
                    }
                    let s = self.sector_of(x, y);
                    let d = d2.sqrt();
                    if d < current[s] {
                        current[s] = d;
                    }
                }
            }
            self.current = current;
        }
        debug_assert_eq!(self.current.len(), n);
        for c in &mut self.current {
            *c = if c.is_finite() { (*c * inv).min(1.0) } else { 1.0 };
        }
    }

    fn shift_history(&mut self) {
        let m = self.config.history;
        for (s, row) in self.map.chunks_exact_mut(m).enumerate() {
            row.copy_within(0..m - 1, 1);
            row[0] = self.current[s];
        }
    }
}

/// atan2 with a maximum error of about 1e-5 rad (a polynomial on [0, 1] after octant
/// reduction). Exactness at sector boundaries is restored by [`ObstacleEncoder::sector_of`].
#[inline]
fn fast_atan2(y: f32, x: f32) -> f32 {
    // Branch-free apart from the (rare, predictable) origin test: lidar azimuths are random as
    // far as a branch predictor is concerned.
    let ax = x.abs();
    let ay = y.abs();
    let mn = ax.min(ay);
    let mx = ax.max(ay);
    if mx == 0.0 {
        return 0.0;
    }
    let a = mn / mx;
    let s = a * a;
    // Odd polynomial fit of atan on [0, 1], max error about 1e-5 rad.
    let r = a
        * (0.999_977_26
            + s * (-0.332_623_47 + s * (0.193_543_46 + s * (-0.116_432_87 + s * (0.052_653_32 + s * -0.011_721_2)))));
    let r = if ay > ax { std::f32::consts::FRAC_PI_2 - r } else { r };
    let r = if x < 0.0 { std::f32::consts::PI - r } else { r };
    r.copysign(y)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const DEG: f32 = std::f32::consts::PI / 180.0;

    fn level() -> UnitQuaternion<f32> {
        UnitQuaternion::identity()
    }

    fn at(r: f32, az_deg: f32, z: f32) -> [f32; 3] {
        let a = az_deg * DEG;
        [r * a.cos(), r * a.sin(), z]
    }

    fn enc() -> ObstacleEncoder {
        ObstacleEncoder::new(EncoderConfig::default()).unwrap()
    }

    #[test]
    fn nearest_return_reads_the_newest_column_only() {
        // 3 sectors x 2 ages, d_max 10: newest column (age 0) is 0.8, 0.35, 1.0 -> 3.5 m; the
        // older column's 0.1 does not count.
        let cfg = EncoderConfig { sectors: 3, history: 2, d_max: 10.0, ..EncoderConfig::default() };
        let map = [0.8, 0.1, 0.35, 1.0, 1.0, 1.0];
        assert!((cfg.nearest_return(&map) - 3.5).abs() < 1e-6);
        assert_eq!(cfg.nearest_return(&[1.0; 6]), 10.0);
        let mut e = enc();
        e.push(&[at(4.2, 10.0, 0.0), at(7.0, 200.0, 0.3)], &level(), &Vector3::zeros());
        assert!((e.config().nearest_return(e.map()) - 4.2).abs() < 1e-4);
    }

    #[test]
    fn fast_atan2_is_accurate_everywhere() {
        let mut worst = 0.0f64;
        for i in 0..100_000 {
            let a = i as f64 / 100_000.0 * std::f64::consts::TAU;
            let (y, x) = (a.sin() as f32 * 3.7, a.cos() as f32 * 3.7);
            let e = (fast_atan2(y, x) as f64 - (y as f64).atan2(x as f64)).abs();
            worst = worst.max(e);
        }
        assert!(worst < 1e-4, "worst atan2 error {worst}");
    }

    #[test]
    fn empty_scan_is_all_free() {
        let mut e = enc();
        let o = e.push(&[], &level(), &Vector3::zeros()).to_vec();
        assert!(o.iter().all(|&d| d == 1.0));
        assert!(e.map().iter().all(|&d| d == 1.0));
    }

    #[test]
    fn single_point_sets_its_sector_only() {
        let mut e = enc();
        // 5 m at azimuth 15 deg -> sector 1 (10..20 deg), D = 0.5.
        let o = e.push(&[at(5.0, 15.0, 0.0)], &level(), &Vector3::zeros()).to_vec();
        for (s, &d) in o.iter().enumerate() {
            if s == 1 {
                assert!((d - 0.5).abs() < 1e-6, "{d}");
            } else {
                assert_eq!(d, 1.0, "sector {s}");
            }
        }
    }

    #[test]
    fn points_on_each_side_of_a_sector_boundary() {
        let e = enc();
        // Boundary between sector 2 and 3 is at 30 deg.
        let just_below = at(4.0, 30.0 - 0.01, 0.0);
        let just_above = at(4.0, 30.0 + 0.01, 0.0);
        assert_eq!(e.sector_of(just_below[0], just_below[1]), 2);
        assert_eq!(e.sector_of(just_above[0], just_above[1]), 3);
        // Exactly on the axes: 0 deg -> sector 0, 90 deg -> 9, 180 -> 18, 270 -> 27.
        assert_eq!(e.sector_of(1.0, 0.0), 0);
        assert_eq!(e.sector_of(0.0, 1.0), 9);
        assert_eq!(e.sector_of(-1.0, 0.0), 18);
        assert_eq!(e.sector_of(0.0, -1.0), 27);
        // Just below 360 deg wraps into the last sector; negative y, tiny angle.
        assert_eq!(e.sector_of(1.0, -1e-6), 35);
        // 45 deg exactly: boundary 40..50 -> sector 4.
        assert_eq!(e.sector_of(1.0, 1.0), 4);
        // Every boundary direction itself belongs to the sector starting there. Boundaries are
        // the f32 vectors of the first quadrant, rotated exactly by multiples of 90 degrees
        // (so the quadrant axes are exact).
        for s in 0..36 {
            let (q, b) = (s / 9, s % 9);
            let a = std::f64::consts::TAU * b as f64 / 36.0;
            let (bx, by) = if b == 0 { (1.0f32, 0.0f32) } else { (a.cos() as f32, a.sin() as f32) };
            let (x, y) = match q {
                0 => (bx, by),
                1 => (-by, bx),
                2 => (-bx, -by),
                _ => (by, -bx),
            };
            assert_eq!(e.sector_of(x, y), s, "boundary {s}");
            // And a hair clockwise of it is the sector before.
            let (cx, cy) = (x + 1e-4 * y, y - 1e-4 * x);
            assert_eq!(e.sector_of(cx, cy), (s + 35) % 36, "clockwise of boundary {s}");
        }
    }

    #[test]
    fn quadrant_lookup_agrees_with_the_general_one() {
        let fast = enc();
        assert!(fast.quarter.is_some());
        let mut general = enc();
        general.quarter = None;
        let mut state = 12345u64;
        for i in 0..200_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let a = (state >> 11) as f64 / (1u64 << 53) as f64 * std::f64::consts::TAU;
            let r = 0.01 + (i % 97) as f64 * 0.3;
            let (x, y) = ((a.cos() * r) as f32, (a.sin() * r) as f32);
            assert_eq!(fast.sector_of(x, y), general.sector_of(x, y), "({x}, {y})");
        }
        for (x, y) in [(1.0, 0.0), (-1.0, 0.0), (1.0, -0.0), (0.0, 0.0)] {
            assert_eq!(fast.sector_of(x, y), general.sector_of(x, y), "({x}, {y})");
        }
        // A sector count that is no multiple of 4 takes the general path.
        let odd = ObstacleEncoder::new(EncoderConfig { sectors: 30, ..Default::default() }).unwrap();
        assert!(odd.quarter.is_none());
        assert_eq!(odd.sector_of(1.0, -1e-6), 29);
        assert_eq!(odd.sector_of(-1.0, -1e-6), 15);
    }

    #[test]
    fn z_band_edges_are_inclusive() {
        let mut e = enc();
        let pts = [
            at(2.0, 5.0, 1.0),    // sector 0, on the upper edge: counted
            at(3.0, 15.0, -1.0),  // sector 1, on the lower edge: counted
            at(2.0, 25.0, 1.001), // sector 2, above: ignored
            at(2.0, 35.0, -1.01), // sector 3, below: ignored
        ];
        let o = e.push(&pts, &level(), &Vector3::zeros()).to_vec();
        let n0 = (2.0f32 * 2.0 + 1.0).sqrt() / 10.0;
        let n1 = (3.0f32 * 3.0 + 1.0).sqrt() / 10.0;
        assert!((o[0] - n0).abs() < 1e-6, "{}", o[0]);
        assert!((o[1] - n1).abs() < 1e-6, "{}", o[1]);
        assert_eq!(o[2], 1.0);
        assert_eq!(o[3], 1.0);
    }

    #[test]
    fn d_max_is_exclusive() {
        let mut e = enc();
        let pts = [at(10.0, 5.0, 0.0), at(9.999, 15.0, 0.0), at(25.0, 25.0, 0.0)];
        let o = e.push(&pts, &level(), &Vector3::zeros()).to_vec();
        assert_eq!(o[0], 1.0, "exactly d_max is not counted");
        assert!((o[1] - 0.9999).abs() < 1e-5);
        assert_eq!(o[2], 1.0);
    }

    #[test]
    fn minimum_over_points_of_a_sector() {
        let mut e = enc();
        let pts = [at(8.0, 101.0, 0.2), at(3.0, 109.0, -0.5), at(6.0, 105.0, 0.0)];
        let o = e.push(&pts, &level(), &Vector3::zeros()).to_vec();
        let want = (9.0f32 + 0.25).sqrt() / 10.0;
        assert!((o[10] - want).abs() < 1e-6);
    }

    #[test]
    fn window_drops_the_oldest_sub_scan() {
        let mut e = enc(); // window j = 2
        let z = Vector3::zeros();
        e.push(&[at(2.0, 5.0, 0.0)], &level(), &z); // k=0: sector 0 at 0.2
        let o1 = e.push(&[at(6.0, 5.0, 0.0)], &level(), &z).to_vec(); // k=1: window {0,1}
        assert!((o1[0] - 0.2).abs() < 1e-6, "scan 0 still in window");
        let o2 = e.push(&[], &level(), &z).to_vec(); // k=2: window {1,2}
        assert!((o2[0] - 0.6).abs() < 1e-6, "scan 0 dropped: {}", o2[0]);
        let o3 = e.push(&[], &level(), &z).to_vec(); // k=3: window {2,3}
        assert_eq!(o3[0], 1.0);
    }

    #[test]
    fn history_shifts_newest_first() {
        let cfg = EncoderConfig { window: 1, ..Default::default() };
        let mut e = ObstacleEncoder::new(cfg).unwrap();
        let z = Vector3::zeros();
        e.push(&[at(1.0, 5.0, 0.0)], &level(), &z);
        e.push(&[at(2.0, 5.0, 0.0)], &level(), &z);
        e.push(&[at(3.0, 5.0, 0.0)], &level(), &z);
        let m = e.map();
        // Row 0 (sector 0): newest 0.3, then 0.2, then 0.1, then free.
        assert!((m[0] - 0.3).abs() < 1e-6);
        assert!((m[1] - 0.2).abs() < 1e-6);
        assert!((m[2] - 0.1).abs() < 1e-6);
        assert!(m[3..36].iter().all(|&d| d == 1.0));
        // Row 1 untouched.
        assert!(m[36..72].iter().all(|&d| d == 1.0));
        // After 33 more empty frames (36 in all) the first reading sits in the oldest column ...
        for _ in 0..33 {
            e.push(&[], &level(), &z);
        }
        assert!((e.map()[35] - 0.1).abs() < 1e-6, "oldest column holds the first of the last 36");
        // ... one more and it has left the map; three more and the row is free again.
        e.push(&[], &level(), &z);
        assert!((e.map()[35] - 0.2).abs() < 1e-6);
        e.push(&[], &level(), &z);
        e.push(&[], &level(), &z);
        assert!(e.map()[0..36].iter().all(|&d| d == 1.0));
        e.reset();
        assert!(e.map().iter().all(|&d| d == 1.0));
        assert_eq!(e.frames(), 0);
    }

    #[test]
    fn tilted_cloud_gives_the_level_map() {
        // A ring of points around the drone in H, some near the band edges, some out of it.
        let mut world_pts = Vec::new();
        for i in 0..720 {
            let az = i as f32 * 0.5 + 0.25;
            let r = 2.0 + (i % 17) as f32 * 0.4;
            // Heights straddle the band (+-1 m) but keep clear of its edges, where rounding decides.
            let z = -1.45 + (i % 29) as f32 * 0.1;
            world_pts.push(at(r, az, z));
        }
        let mut level_enc = enc();
        let want = level_enc.push(&world_pts, &level(), &Vector3::zeros()).to_vec();
        assert!(want.iter().any(|&d| d < 1.0));
        for (roll, pitch, yaw) in [(20.0f32, 0.0f32, 0.0f32), (0.0, -25.0, 0.0), (15.0, 10.0, 73.0), (0.0, 0.0, 180.0)]
        {
            let q = UnitQuaternion::from_euler_angles(roll * DEG, pitch * DEG, yaw * DEG);
            // What the lidar measures in B: p_B = R^T p_H.
            let body: Vec<[f32; 3]> = world_pts
                .iter()
                .map(|p| {
                    let v = q.inverse_transform_vector(&Vector3::new(p[0], p[1], p[2]));
                    [v.x, v.y, v.z]
                })
                .collect();
            let mut tilted = enc();
            let got = tilted.push(&body, &q, &Vector3::zeros()).to_vec();
            for s in 0..36 {
                assert!(
                    (got[s] - want[s]).abs() < 1e-5,
                    "rpy {roll},{pitch},{yaw} sector {s}: {} vs {}",
                    got[s],
                    want[s]
                );
            }
        }
    }

    #[test]
    fn motion_compensation_translates_older_scans() {
        let z = Vector3::zeros();
        // A static wall point 5 m east of the origin, seen from x=0 at k=0. At k=1 the drone is at
        // x=2 and sees nothing (say, occluded). With compensation the old point is 3 m ahead.
        let cfg = EncoderConfig { motion_compensation: true, ..Default::default() };
        let mut on = ObstacleEncoder::new(cfg).unwrap();
        on.push(&[[5.0, 0.0, 0.0]], &level(), &z);
        let o = on.push(&[], &level(), &Vector3::new(2.0, 0.0, 0.0)).to_vec();
        assert!((o[0] - 0.3).abs() < 1e-6, "{}", o[0]);
        // Translation can also move a point across a sector boundary and out of the z band.
        let cfg = EncoderConfig { motion_compensation: true, ..Default::default() };
        let mut on = ObstacleEncoder::new(cfg).unwrap();
        on.push(&[[4.0, 0.5, 0.0], [3.0, -3.0, 0.9]], &level(), &z);
        let o = on.push(&[], &level(), &Vector3::new(0.0, 1.0, -0.2)).to_vec();
        // (4, -0.5, 0.2) -> sector 35 at sqrt(16.29); (3,-4,1.1) leaves the band.
        assert!((o[35] - 16.29f32.sqrt() / 10.0).abs() < 1e-6, "{}", o[35]);
        assert_eq!(o[0], 1.0);
        assert!(o.iter().enumerate().all(|(s, &d)| s == 35 || d == 1.0));
        // Without compensation the old point stays where it was measured.
        let mut off = enc();
        off.push(&[[5.0, 0.0, 0.0]], &level(), &z);
        let o = off.push(&[], &level(), &Vector3::new(2.0, 0.0, 0.0)).to_vec();
        assert!((o[0] - 0.5).abs() < 1e-6);
    }

    #[test]
    fn invalid_configs_are_refused() {
        for cfg in [
            EncoderConfig { sectors: 0, ..Default::default() },
            EncoderConfig { history: 0, ..Default::default() },
            EncoderConfig { window: 0, ..Default::default() },
            EncoderConfig { d_max: f32::NAN, ..Default::default() },
            EncoderConfig { d_max: -1.0, ..Default::default() },
            EncoderConfig { z_half_band: -0.1, ..Default::default() },
        ] {
            assert!(ObstacleEncoder::new(cfg).is_err());
        }
    }

    #[test]
    fn non_finite_points_are_ignored() {
        let mut e = enc();
        let o = e
            .push(&[[f32::NAN, 0.0, 0.0], [f32::INFINITY, 1.0, 0.0], [1.0, f32::NAN, 0.0]], &level(), &Vector3::zeros())
            .to_vec();
        assert!(o.iter().all(|&d| d == 1.0));
    }
}
