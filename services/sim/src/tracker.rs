//! Point-cloud perception for the FAPP-like baseline (issue 12): the lidar sub-scan's points in
//! the flight band are clustered, clusters are tracked with constant-velocity Kalman filters, and
//! tracks that move are the dynamic obstacles. Everything here works on the horizontal plane of
//! the world frame H.

/// A constant-velocity Kalman filter in the plane: state `[x, y, vx, vy]`, measurement
/// `[x, y]`. Process noise is white acceleration of spectral density `q` (m²/s³) per axis; the
/// measurement noise is `r` (m²) per axis. The two axes are independent, so the filter is two
/// 2-state filters sharing their gains: `p` holds the per-axis covariance `[[pxx, pxv], [pxv, pvv]]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kalman {
    /// Position, m.
    pub pos: [f32; 2],
    /// Velocity, m/s.
    pub vel: [f32; 2],
    /// Per-axis covariance `[pxx, pxv, pvv]`.
    pub p: [f32; 3],
    /// Process noise spectral density, m²/s³.
    pub q: f32,
    /// Measurement noise variance, m².
    pub r: f32,
}

impl Kalman {
    /// A filter at `pos`, at rest with velocity variance `v0` (m²/s²).
    pub fn new(pos: [f32; 2], q: f32, r: f32, v0: f32) -> Self {
        Self { pos, vel: [0.0, 0.0], p: [r, 0.0, v0], q, r }
    }

    /// Predicts `dt` seconds ahead: x += v dt, P = F P F' + Q with the white-acceleration Q
    /// `q [[dt³/3, dt²/2], [dt²/2, dt]]`.
    pub fn predict(&mut self, dt: f32) {
        for (pos, vel) in self.pos.iter_mut().zip(self.vel) {
            *pos += vel * dt;
        }
        let [xx, xv, vv] = self.p;
        let q = self.q;
        self.p =
            [xx + 2.0 * dt * xv + dt * dt * vv + q * dt * dt * dt / 3.0, xv + dt * vv + q * dt * dt / 2.0, vv + q * dt];
    }

    /// Updates with a position measurement `z`: K = P H' / (H P H' + r), H = [1, 0].
    pub fn update(&mut self, z: [f32; 2]) {
        let [xx, xv, vv] = self.p;
        let s = xx + self.r;
        let (kx, kv) = (xx / s, xv / s);
        for ((pos, vel), z) in self.pos.iter_mut().zip(&mut self.vel).zip(z) {
            let innovation = z - *pos;
            *pos += kx * innovation;
            *vel += kv * innovation;
        }
        // P = (I - K H) P.
        self.p = [(1.0 - kx) * xx, (1.0 - kx) * xv, vv - kv * xv];
    }
}

/// A group of nearby points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cluster {
    /// Mean of its points.
    pub centroid: [f32; 2],
    /// Largest distance of a point from the centroid, m.
    pub radius: f32,
    /// Points in it.
    pub points: usize,
}

/// Single-linkage clustering: points closer than `eps` to any point of a cluster join it.
/// Quadratic in the points, which is fine for one sub-scan (a few hundred points).
pub fn cluster(points: &[[f32; 2]], eps: f32) -> Vec<Cluster> {
    cluster_labels(points, eps).0
}

/// [`cluster`], with each point's cluster index.
pub fn cluster_labels(points: &[[f32; 2]], eps: f32) -> (Vec<Cluster>, Vec<usize>) {
    let n = points.len();
    let mut label = vec![usize::MAX; n];
    let mut clusters = Vec::new();
    let eps2 = eps * eps;
    for seed in 0..n {
        if label[seed] != usize::MAX {
            continue;
        }
        let id = clusters.len();
        label[seed] = id;
        let mut members = vec![seed];
        let mut k = 0;
        while k < members.len() {
            let p = points[members[k]];
            for (j, q) in points.iter().enumerate() {
                if label[j] == usize::MAX && (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) <= eps2 {
                    label[j] = id;
                    members.push(j);
                }
            }
            k += 1;
        }
        let m = members.len() as f32;
        let c = members.iter().fold([0.0f32; 2], |a, &i| [a[0] + points[i][0] / m, a[1] + points[i][1] / m]);
        let radius = members
            .iter()
            .map(|&i| ((points[i][0] - c[0]).powi(2) + (points[i][1] - c[1]).powi(2)).sqrt())
            .fold(0.0, f32::max);
        clusters.push(Cluster { centroid: c, radius, points: members.len() });
    }
    (clusters, label)
}

/// One tracked cluster.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Track {
    /// Its id, unique within its tracker.
    pub id: u64,
    /// Its filter.
    pub filter: Kalman,
    /// Its latest cluster radius, m.
    pub radius: f32,
    /// Updates received.
    pub hits: u32,
    /// Predictions since the last update.
    pub misses: u32,
}

/// Tracks clusters over sub-scans: predict every track, associate each cluster with the nearest
/// predicted track within `gate_m` (greedily, nearest pairs first), update, start tracks for the
/// rest, and drop tracks missed `max_misses` times in a row.
#[derive(Debug, Clone, PartialEq)]
pub struct Tracker {
    /// The tracks.
    pub tracks: Vec<Track>,
    /// Association gate, m.
    pub gate_m: f32,
    /// Misses before a track is dropped.
    pub max_misses: u32,
    /// Filter process noise, m²/s³.
    pub q: f32,
    /// Filter measurement noise, m².
    pub r: f32,
    /// Initial velocity variance, m²/s².
    pub v0: f32,
    /// The next track's id.
    pub next_id: u64,
}

impl Default for Tracker {
    fn default() -> Self {
        Self { tracks: Vec::new(), gate_m: 1.0, max_misses: 3, q: 4.0, r: 0.01, v0: 4.0, next_id: 0 }
    }
}

impl Tracker {
    /// Forgets every track.
    pub fn clear(&mut self) {
        self.tracks.clear();
    }

    /// One sub-scan's clusters, `dt` seconds after the last; returns the id of the track each
    /// cluster now belongs to.
    pub fn step(&mut self, clusters: &[Cluster], dt: f32) -> Vec<u64> {
        for t in &mut self.tracks {
            t.filter.predict(dt);
        }
        let mut pairs: Vec<(f32, usize, usize)> = Vec::new();
        for (ti, t) in self.tracks.iter().enumerate() {
            for (ci, c) in clusters.iter().enumerate() {
                let d = ((t.filter.pos[0] - c.centroid[0]).powi(2) + (t.filter.pos[1] - c.centroid[1]).powi(2)).sqrt();
                if d <= self.gate_m {
                    pairs.push((d, ti, ci));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (mut track_used, mut cluster_used) = (vec![false; self.tracks.len()], vec![false; clusters.len()]);
        let mut ids = vec![0; clusters.len()];
        for (_, ti, ci) in pairs {
            if track_used[ti] || cluster_used[ci] {
                continue;
            }
            track_used[ti] = true;
            cluster_used[ci] = true;
            let t = &mut self.tracks[ti];
            ids[ci] = t.id;
            t.filter.update(clusters[ci].centroid);
            t.radius = clusters[ci].radius;
            t.hits += 1;
            t.misses = 0;
        }
        for (t, used) in self.tracks.iter_mut().zip(&track_used) {
            if !used {
                t.misses += 1;
            }
        }
        let max_misses = self.max_misses;
        self.tracks.retain(|t| t.misses < max_misses);
        for (ci, (c, used)) in clusters.iter().zip(cluster_used).enumerate() {
            if !used {
                ids[ci] = self.next_id;
                self.tracks.push(Track {
                    id: self.next_id,
                    filter: Kalman::new(c.centroid, self.q, self.r, self.v0),
                    radius: c.radius,
                    hits: 1,
                    misses: 0,
                });
                self.next_id += 1;
            }
        }
        ids
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f32, b: f32) {
        assert!((a - b).abs() < 1e-5, "{a} vs {b}");
    }

    /// By hand, one axis, q = 1, r = 1, P0 = [[1, 0], [0, 1]], dt = 1:
    /// predict: Pxx = 1 + 0 + 1 + 1/3 = 7/3, Pxv = 0 + 1 + 1/2 = 3/2, Pvv = 1 + 1 = 2.
    /// update with z = 1 from x = 0 (v = 0): S = 10/3, Kx = 7/10, Kv = 9/20;
    /// x = 0.7, v = 0.45; Pxx = 3/10 * 7/3 = 0.7, Pxv = 3/10 * 3/2 = 0.45, Pvv = 2 - 9/20 * 3/2 = 1.325.
    #[test]
    fn kalman_predict_and_update_by_hand() {
        let mut f = Kalman { pos: [0.0, 0.0], vel: [0.0, 0.0], p: [1.0, 0.0, 1.0], q: 1.0, r: 1.0 };
        f.predict(1.0);
        close(f.p[0], 7.0 / 3.0);
        close(f.p[1], 1.5);
        close(f.p[2], 2.0);
        f.update([1.0, -1.0]);
        close(f.pos[0], 0.7);
        close(f.vel[0], 0.45);
        close(f.pos[1], -0.7);
        close(f.vel[1], -0.45);
        close(f.p[0], 0.7);
        close(f.p[1], 0.45);
        close(f.p[2], 1.325);
    }

    #[test]
    fn kalman_learns_a_constant_velocity() {
        let mut f = Kalman::new([0.0, 0.0], 0.5, 0.01, 4.0);
        for k in 1..=40 {
            f.predict(0.05);
            let t = k as f32 * 0.05;
            f.update([2.0 * t, -t]);
        }
        assert!((f.vel[0] - 2.0).abs() < 0.05 && (f.vel[1] + 1.0).abs() < 0.05, "{:?}", f.vel);
    }

    #[test]
    fn clusters_are_split_by_gaps_wider_than_eps() {
        let pts = [[0.0, 0.0], [0.3, 0.0], [0.6, 0.0], [3.0, 3.0], [3.0, 3.2], [10.0, 0.0]];
        let c = cluster(&pts, 0.4);
        assert_eq!(c.len(), 3);
        assert_eq!(c[0].points, 3);
        close(c[0].centroid[0], 0.3);
        close(c[0].radius, 0.3);
        assert_eq!(c[1].points, 2);
        close(c[1].centroid[1], 3.1);
        assert_eq!((c[2].points, c[2].radius), (1, 0.0));
        assert!(cluster(&[], 0.4).is_empty());
    }

    #[test]
    fn the_tracker_follows_a_mover_and_drops_what_vanishes() {
        let mut tr = Tracker::default();
        let c = |x: f32, y: f32| Cluster { centroid: [x, y], radius: 0.2, points: 5 };
        for k in 0..30 {
            let t = k as f32 * 0.05;
            // A mover at 3 m/s east and a still post; the post vanishes after step 20.
            let mut cs = vec![c(-5.0 + 3.0 * t, 1.0)];
            if k < 20 {
                cs.push(c(4.0, -2.0));
            }
            let ids = tr.step(&cs, 0.05);
            assert_eq!(ids[0], 0, "the mover keeps its track");
        }
        assert_eq!(tr.tracks.len(), 1, "{:?}", tr.tracks);
        let m = tr.tracks[0];
        assert_eq!(m.hits, 30);
        assert!((m.filter.vel[0] - 3.0).abs() < 0.2 && m.filter.vel[1].abs() < 0.2, "{:?}", m.filter);
    }
}
